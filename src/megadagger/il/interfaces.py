"""The small interfaces between the learning core and a task.

The core (:mod:`megadagger.il`) never sees a simulator, a track or a reward. A task hands it, per
step, an observation, the supervising expert's action, a safety score ``sigma`` and a progress
score, through :class:`InteractiveTask`. Anything that implements these three methods (a
Gymnasium environment wrapped with its experts, the racing scenario, the toy corridor in
:mod:`megadagger.il.toy`) can be trained with every method in :mod:`megadagger.il.methods`.

Contract, in words:

* ``reset(seed, expert)`` starts an episode deterministically from ``seed`` with expert ``expert``
  (``0 <= expert < num_experts``) supervising; it resets that expert's per-episode state (e.g. a
  random "undesired behaviour" stream seeded from ``seed``). Returns the first observation.
* ``expert_action()`` is what the supervising expert would command *now*, in the same units and
  order as the actions the task accepts. It must have **no side effects**: the core may call it
  on every step, whether or not the expert drives.
* ``step(action, expert_in_control)`` applies ``action`` (chosen by whoever is in control),
  advances the world and the expert's internal state, and returns a :class:`StepResult`.

Optional: ``policy_metadata()`` returns policy card entries (JSON-able) describing what a novice
trained on the task takes and gives, e.g. ``{"observation": {...}}`` (the racing task: which LiDAR
beams form the observation). :func:`megadagger.il.run_training` writes them into the card
(``policy.json``) unread; deployment reads them back. Keys: ``"observation"``, ``"action"``.

Determinism: the same ``seed``, expert and sequence of actions must give the same episode. The
resumable training loop relies on it (episode seeds are derived from the run seed and the
rollout index, so no task state has to be checkpointed).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["StepResult", "InteractiveTask", "ActionPolicy", "policy_card_kwargs"]


@dataclass
class StepResult:
    """Outcome of one call to :meth:`InteractiveTask.step`.

    Attributes:
        obs: ``(obs_dim,)`` observation after the step.
        done: the episode ended (any terminal outcome or a time limit).
        outcome: task-defined label when ``done`` (e.g. ``"overtake"``, ``"collision_wall"``,
            ``"timeout"``); ``None`` while the episode runs.
        safety: safety score sigma_t of this transition (higher is safer, e.g. a discrete-time
            CBF condition ``h(x_{t+1}) - (1 - gamma) h(x_t)``); ``NaN`` if the task has none.
            The data filter compares it with its threshold; the conflict resolver uses it in omega.
        progress: progress score of this step (e.g. speed in m/s); used by the conflict resolver.
        info: anything else. ``info["pose"]`` (a ``(3,)`` array, e.g. x, y, yaw) is stored in the
            dataset when present.
    """

    obs: np.ndarray
    done: bool
    outcome: str | None = None
    safety: float = float("nan")
    progress: float = float("nan")
    info: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class InteractiveTask(Protocol):
    """A task with ``num_experts`` experts that can be queried at every step (see module doc)."""

    obs_dim: int
    act_dim: int
    num_experts: int

    def reset(self, seed: int, expert: int) -> np.ndarray:
        """Start an episode supervised by ``expert``; return the first ``(obs_dim,)`` observation."""
        ...

    def expert_action(self) -> np.ndarray:
        """Return the supervising expert's current command, ``(act_dim,)``; no side effects."""
        ...

    def step(self, action: np.ndarray, expert_in_control: bool) -> StepResult:
        """Apply ``action`` (``(act_dim,)``), advance world and expert, return the result."""
        ...


@runtime_checkable
class ActionPolicy(Protocol):
    """Anything that maps a batch of observations to actions (the novice, or a fixed controller)."""

    def predict(self, obs: np.ndarray) -> np.ndarray:
        """``(N, obs_dim)`` or ``(obs_dim,)`` float observations -> ``(N, act_dim)`` / ``(act_dim,)``."""
        ...


_CARD_ENTRIES = {"observation": "obs_spec", "action": "action_spec"}


def policy_card_kwargs(task: object) -> dict[str, Any]:
    """:class:`~megadagger.il.policy.MLPPolicy` keyword arguments (``obs_spec``, ``action_spec``)
    from a task's optional ``policy_metadata()`` (module doc); ``{}`` for a task without it.

    Raises:
        ValueError: ``policy_metadata()`` returned something other than a dict of the known
            entries, each a dict.
    """
    meta_fn = getattr(task, "policy_metadata", None)
    if meta_fn is None:
        return {}
    meta = meta_fn()
    name = type(task).__name__
    if not isinstance(meta, dict):
        raise ValueError(f"{name}.policy_metadata() must return a dict, got {type(meta).__name__}")
    out: dict[str, Any] = {}
    for key, value in meta.items():
        if key not in _CARD_ENTRIES:
            raise ValueError(f"{name}.policy_metadata(): unknown entry {key!r} (known: "
                             f"{', '.join(_CARD_ENTRIES)})")
        if not isinstance(value, dict):
            raise ValueError(f"{name}.policy_metadata()[{key!r}] must be a dict, got "
                             f"{type(value).__name__}")
        out[_CARD_ENTRIES[key]] = dict(value)
    return out
