"""The data filter (safety score threshold + beta cut) and the paper's random-truncation control.

Paper: once sigma_t < 0 the rollout is terminated at once, and the beta previous steps are
truncated too (Table I: beta = 70). Decisions (docs/learning.md):

* the check runs on expert-controlled (recorded) steps, as in Algorithm 1 where the filter sits in
  the "expert takes control" branch; ``check_all_steps=True`` checks every step;
* the unsafe recorded sample itself is dropped (``FILTERED_UNSAFE``) and so are the ``beta``
  recorded samples before it (``FILTERED_BETA``); with fewer than beta recorded, all are dropped;
* beta counts recorded samples (the authors' code), not simulator steps;
* ``truncate_on_outcomes`` applies the same beta cut when the episode ends with one of the listed
  outcomes (the authors also cut after real collisions); empty by default (the paper);
* threshold defaults to 0 (the paper); the authors used -0.1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .dataset import Status

__all__ = ["SafetyFilter", "beta_cut", "random_truncation"]


@dataclass
class SafetyFilter:
    """Filter parameters. ``is_unsafe(sigma)`` is the termination test (NaN is never unsafe)."""

    threshold: float = 0.0
    beta: int = 70
    check_all_steps: bool = False
    truncate_on_outcomes: tuple[str, ...] = ()

    def is_unsafe(self, sigma: float) -> bool:
        return bool(sigma < self.threshold)  # NaN < x is False


def beta_cut(num_recorded: int, beta: int, unsafe_last: bool) -> np.ndarray:
    """Statuses ``(num_recorded,)`` after the cut at the end of a rollout of ``num_recorded`` samples.

    ``unsafe_last``: the last recorded sample is the unsafe one (dropped as FILTERED_UNSAFE);
    otherwise the cut starts at the end (the last ``beta`` are FILTERED_BETA).
    Example: 5 recorded, beta 2, unsafe_last -> [KEPT, KEPT, BETA, BETA, UNSAFE].
    """
    out = np.full(num_recorded, Status.KEPT, dtype=np.int8)
    end = num_recorded
    if unsafe_last and num_recorded > 0:
        out[-1] = Status.FILTERED_UNSAFE
        end -= 1
    out[max(0, end - beta):end] = Status.FILTERED_BETA
    return out


def random_truncation(num_recorded: int, keep: int, rng: np.random.Generator) -> np.ndarray:
    """Statuses keeping ``keep`` of ``num_recorded`` samples chosen uniformly without replacement."""
    out = np.full(num_recorded, Status.TRUNCATED_RANDOM, dtype=np.int8)
    keep = int(min(max(keep, 0), num_recorded))
    out[rng.choice(num_recorded, size=keep, replace=False)] = Status.KEPT
    return out
