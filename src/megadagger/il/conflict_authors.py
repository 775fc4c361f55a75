"""The conflict-resolution rule of the MEGA-DAgger authors' released code, as a named alternative
to the paper's rule (:mod:`megadagger.il.conflict`).

Sun et al.'s script (``multi_weak_experts_train.py``, ``conflict_check_scoring_and_resolution``;
docs/experiments.md cites the lines) differs from the paper's text in four ways, all reproduced
here:

1. **One new sample at a time, in step order, against the stored data D only.** The new samples
   are every expert-labelled step of the rollout, *before* the data filter cuts any: a label the
   filter later drops can still overwrite stored ones. The rollout's own samples never conflict
   with each other, and are never relabelled.
2. **Similar** means cosine > epsilon between the raw observations, as in the paper.
3. **The new sample wins only if it beats every similar stored sample**, under the script's
   score, whose min-max normalisation has an operator-precedence slip: a stored sample j scores
   ``w_p (p_j - min_p / R_p) + w_s (s_j - min_s / R_s)`` but the new one
   ``w_p p / R_p + w_s s / R_s``, with p the progress (speed), s the safety score sigma, min and
   R = max - min over the stored group and the new sample. Divisions by a zero range follow
   NumPy (inf, or NaN for 0/0, and a NaN score never wins).
4. **A win overwrites the stored samples' label and also their progress and safety** with the
   new sample's, so later comparisons (in this rollout and after) see the winner's values. Here
   a stored row's current values are those of the row named in its ``replaced_by`` (the dataset
   keeps the raw log unchanged).

Not reproduced: the script calls the rule twice per expert step, once per track-border check, the
second time with a border value computed from the first check's variables; here it runs once
per step with that step's sigma.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .conflict import unit_rows

__all__ = ["AuthorsResolution", "newest_beats_all"]


@dataclass
class AuthorsResolution:
    """What :func:`newest_beats_all` did to the stored samples.

    ``winner`` ``(n,)``: index into the new samples of the last one that overwrote stored row j,
    -1 where none did. ``actions``, ``progress``, ``safety``: the stored rows' values afterwards
    ``(n, A)``, ``(n,)``, ``(n,)``. ``wins``: new samples that overwrote at least one stored row;
    ``queries``: new samples with at least one similar stored row.
    """

    winner: np.ndarray
    actions: np.ndarray
    progress: np.ndarray
    safety: np.ndarray
    wins: int
    queries: int

    def summary(self) -> dict[str, int]:
        """Counts for the training log: ``old_replaced`` (stored rows relabelled), ``wins``,
        ``queries`` and ``new_replaced`` (always 0: the new samples keep their labels)."""
        return {"old_replaced": int((self.winner >= 0).sum()), "new_replaced": 0,
                "wins": self.wins, "queries": self.queries}


def _beats_all(p_old: np.ndarray, s_old: np.ndarray, p_new: float, s_new: float,
               w_safety: float, w_progress: float) -> bool:
    """The script's score comparison (module doc, item 3) for one new sample and its group."""
    p_all = np.append(p_old, p_new)
    s_all = np.append(s_old, s_new)
    p_min, s_min = p_all.min(), s_all.min()
    p_range, s_range = p_all.max() - p_min, s_all.max() - s_min
    with np.errstate(divide="ignore", invalid="ignore"):
        old = w_progress * (p_old - p_min / p_range) + w_safety * (s_old - s_min / s_range)
        new = w_progress * (p_new / p_range) + w_safety * (s_new / s_range)
    return bool(np.all(old < new))


def newest_beats_all(new_obs: np.ndarray, new_safety: np.ndarray, new_progress: np.ndarray,
                     new_actions: np.ndarray, old_obs: np.ndarray, old_safety: np.ndarray,
                     old_progress: np.ndarray, old_actions: np.ndarray, *, epsilon: float,
                     weights: tuple[float, float] = (1.0, 1.0),
                     block_size: int = 256) -> AuthorsResolution:
    """The authors' rule (module doc) for one rollout's new samples, in their order.

    Args:
        new_obs: ``(m, d)`` observations of the rollout's expert-labelled steps, in step order.
        new_safety, new_progress: ``(m,)`` sigma and progress. new_actions: ``(m, A)`` labels.
        old_obs: ``(n, d)`` the stored training rows. old_safety, old_progress: ``(n,)`` their
            *current* values (those of the sample whose label they hold). old_actions:
            ``(n, A)`` their current labels.
        epsilon: cosine threshold; >= 1 disables the rule (nothing is similar).
        weights: ``(w_safety, w_progress)``; the script's 0.5 / 0.5 compares as (1, 1) does.
        block_size: new samples whose similarities are computed in one product.

    Returns the stored rows' values afterwards; the inputs are not modified.
    """
    m, n = len(new_obs), len(old_obs)
    actions = np.array(old_actions, dtype=np.float32, copy=True).reshape(n, -1)
    progress = np.array(old_progress, dtype=np.float64, copy=True)
    safety = np.array(old_safety, dtype=np.float64, copy=True)
    winner = np.full(n, -1, dtype=np.int64)
    wins = queries = 0
    if m == 0 or n == 0 or epsilon >= 1.0:
        return AuthorsResolution(winner, actions, progress, safety, 0, 0)
    w_safety, w_progress = (float(w) for w in weights)
    old_u = unit_rows(old_obs)
    for start in range(0, m, block_size):
        new_u = unit_rows(new_obs[start:start + block_size])
        sims = new_u @ old_u.T  # (b, n) cosines; observations never change, labels do
        for k, row in enumerate(sims):
            group = np.flatnonzero(row > epsilon)
            if group.size == 0:
                continue
            i = start + k
            queries += 1
            p_i, s_i = float(new_progress[i]), float(new_safety[i])
            if _beats_all(progress[group], safety[group], p_i, s_i, w_safety, w_progress):
                actions[group] = new_actions[i]
                progress[group], safety[group] = p_i, s_i
                winner[group] = i
                wins += 1
    return AuthorsResolution(winner, actions, progress, safety, wins, queries)
