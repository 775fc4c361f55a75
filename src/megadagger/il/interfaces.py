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

Optional declarations (class or instance attributes; a task without them has none):

* ``extras``: per-sample fields the task gives on every step besides the core's, as
  ``{name: shape}`` (e.g. ``{"pose": (3,)}`` for a vehicle's x, y, yaw), stored ``float32``;
  ``{name: Extra(shape, dtype)}`` declares another dtype. Every :class:`StepResult` then carries
  exactly these names in ``extras`` with these shapes (:func:`check_step_extras`), the recorded
  samples keep them (:class:`~megadagger.il.collect.RolloutData`) and the dataset stores them as
  columns of their own (:class:`~megadagger.il.dataset.Dataset`). The core never reads them.
* ``gate_thresholds``: ``(act_dim,)`` the HG-DAgger gate's per-dimension takeover thresholds in
  the task's action units, used when the method leaves them open (``MethodConfig.gate_thresholds
  = None``; see :func:`megadagger.il.gate.resolve_gate_thresholds`).
* ``action_low`` / ``action_high``: ``(act_dim,)`` finite bounds of the actions the task accepts;
  without ``gate_thresholds`` the gate's default is a fixed fraction of each dimension's range.
* ``episode_flagged()``: after :meth:`InteractiveTask.reset`, whether the task knows the
  current episode's expert labels to be bad (ground truth a real expert would not give, e.g. an
  imperfect expert's undesired episode). Only the oracle ``MethodConfig.oracle_drop_flagged``
  reads it.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["StepResult", "InteractiveTask", "ActionPolicy", "Extra", "normalize_extras",
           "task_extras", "check_step_extras", "RESERVED_NAMES", "policy_card_kwargs"]

# the dataset's own columns: an extra may not take one of these names
RESERVED_NAMES = frozenset({
    "obs", "action", "original_action", "novice_action", "expert_id", "rollout_id", "step",
    "safety", "progress", "status", "relabel", "replaced_by", "replaced_at", "expert_in_control"})
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


@dataclass(frozen=True)
class Extra:
    """Declaration of one per-sample extra: ``shape`` of one sample's value and its ``dtype``.

    ``shape`` ``()`` is a scalar per sample; every entry must be a positive int. ``dtype``: a
    numpy float, int or bool dtype name (``"float32"`` unless declared). Rows that lack the
    value hold NaN (float dtypes only).
    """

    shape: tuple[int, ...]
    dtype: str = "float32"

    def to_json(self) -> dict[str, Any]:
        return {"shape": list(self.shape), "dtype": self.dtype}


def normalize_extras(decl: Mapping[str, Any] | None, where: str = "extras") -> dict[str, Extra]:
    """Check an extras declaration and return it as ``{name: Extra}`` (declaration order).

    Values may be shapes (``(3,)``, ``()``, or an int for a 1-D shape), :class:`Extra`, or their
    JSON form ``{"shape": [...], "dtype": ...}``. Raises ``ValueError`` naming ``where`` and the
    field for a bad name (not an identifier, or one of :data:`RESERVED_NAMES`), shape or dtype.
    """
    out: dict[str, Extra] = {}
    if decl is None:
        return out
    if not isinstance(decl, Mapping):
        raise ValueError(f"{where}: expected a mapping name -> per-sample shape, got "
                         f"{type(decl).__name__}")
    for name, spec in decl.items():
        if not isinstance(name, str) or not _NAME.match(name):
            raise ValueError(f"{where}: extra name {name!r} is not an identifier")
        if name in RESERVED_NAMES:
            raise ValueError(f"{where}[{name!r}]: the dataset already has a column {name!r}")
        dtype: Any = "float32"
        if isinstance(spec, Extra):
            shape, dtype = spec.shape, spec.dtype
        elif isinstance(spec, Mapping):
            shape, dtype = spec.get("shape"), spec.get("dtype") or "float32"
        else:
            shape = spec
        if isinstance(shape, int | np.integer) and not isinstance(shape, bool):
            shape = (int(shape),)
        if not isinstance(shape, tuple | list) or not all(
                isinstance(d, int | np.integer) and not isinstance(d, bool) and d > 0
                for d in shape):
            raise ValueError(f"{where}[{name!r}]: shape must be a tuple of positive ints, "
                             f"got {shape!r}")
        try:
            dt = np.dtype(dtype)
        except TypeError as e:
            raise ValueError(f"{where}[{name!r}]: unknown dtype {dtype!r}") from e
        if dt.kind not in "fiub":
            raise ValueError(f"{where}[{name!r}]: dtype must be a float, int or bool type, "
                             f"got {dt.name}")
        out[name] = Extra(tuple(int(d) for d in shape), dt.name)
    return out


def task_extras(task: Any) -> dict[str, Extra]:
    """The checked extras declaration of ``task`` (``{}`` if it declares none)."""
    return normalize_extras(getattr(task, "extras", None), f"{type(task).__name__}.extras")


def check_step_extras(extras: Mapping[str, Any] | None, declared: Mapping[str, Extra],
                      where: str = "StepResult.extras") -> dict[str, np.ndarray]:
    """The values of one step's ``extras`` cast to their declared dtype and checked.

    Raises ``ValueError`` naming the field if a declared extra is missing, an undeclared one is
    given, or a value's shape is not exactly the declared one (``(1, 3)`` for a ``(3,)`` extra
    is an error).
    """
    got = extras or {}
    if not got and not declared:
        return {}
    undeclared = sorted(set(got) - set(declared))
    if undeclared:
        raise ValueError(f"{where}: {', '.join(map(repr, undeclared))} not declared in the task's "
                         f"extras (declared: {sorted(declared) or 'none'})")
    out: dict[str, np.ndarray] = {}
    for name, spec in declared.items():
        if name not in got or got[name] is None:
            raise ValueError(f"{where}: missing {name!r} (the task declares extra {name!r} "
                             f"of shape {spec.shape})")
        v = np.asarray(got[name])
        if v.shape != spec.shape:
            raise ValueError(f"{where}[{name!r}]: shape {v.shape}, declared {spec.shape}")
        out[name] = v.astype(spec.dtype, copy=False)
    return out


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
        extras: the values of the task's declared extras after the step, one array per name in
            the declared shape (e.g. ``{"pose": (3,) array}``); empty for a task without extras.
            Stored with the recorded sample; the core never reads them.
        info: anything else (not stored).
    """

    obs: np.ndarray
    done: bool
    outcome: str | None = None
    safety: float = float("nan")
    progress: float = float("nan")
    info: dict[str, Any] = field(default_factory=dict)
    extras: dict[str, np.ndarray] = field(default_factory=dict)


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
