"""Control rules: who drives on each step, and which steps are recorded.

A control rule answers two questions per step: is the expert in control (its action is applied),
and is the step recorded into D_j with the expert's label. The methods differ only here:

* :class:`AlwaysExpert` (behaviour cloning): the expert drives every step; all steps recorded.
* :class:`BetaMixture` (DAgger): with probability phi_i the expert's action is executed, else the
  novice's (phi from a schedule over rollouts); every visited state is labelled by the expert.
* :class:`ThresholdGate` (HG-DAgger): the expert takes over on a step iff any
  ``|novice_k - expert_k| > thresholds_k`` (one threshold per action dimension, e.g. the paper's
  0.1 rad steering and 1.0 m/s speed for racing), compared with what the expert actually
  commands; control returns as soon as all are within threshold. Only expert-controlled steps
  are recorded. :func:`resolve_gate_thresholds` gives a task's default thresholds.
* :class:`CallableGate`: a human (or any function) decides; only its takeovers are recorded.
* :class:`InterventionGate` (IWR, Mandlekar et al. 2020): another rule decides who drives (e.g.
  the threshold gate), and *every* step is recorded: the expert's steps (interventions) with the
  expert's label, the novice's own steps with the novice's own action as their label.

Which label a recorded step gets is :meth:`ControlRule.label` (the expert's, except in
:class:`InterventionGate`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "ControlRule", "AlwaysExpert", "BetaMixture", "ThresholdGate", "CallableGate",
    "InterventionGate",
    "Schedule", "LinearSchedule", "ConstantSchedule", "ExponentialSchedule",
    "GATE_RANGE_FRACTION", "resolve_gate_thresholds",
]

# without thresholds from the method or the task: this fraction of each action dimension's range
GATE_RANGE_FRACTION = 0.05


def resolve_gate_thresholds(task: Any, thresholds: Sequence[float] | None = None, *,
                            required: bool = True, where: str = "MethodConfig.gate_thresholds"
                            ) -> tuple[float, ...] | None:
    """The HG-DAgger gate's thresholds ``(act_dim,)`` for ``task``, in its action units.

    In order: ``thresholds`` if given; else the task's ``gate_thresholds`` if it declares them;
    else :data:`GATE_RANGE_FRACTION` (5%) of each dimension's range ``action_high - action_low``
    if the task declares finite bounds; else ``ValueError`` naming ``where`` (or ``None`` when
    not ``required``, e.g. for a method without a gate). Only the declarations are read
    (``act_dim``, ``gate_thresholds``, ``action_low``, ``action_high``), so a task class will do.
    A length other than ``act_dim`` or a negative or NaN threshold is a ``ValueError`` naming
    ``where``; ``inf`` switches a dimension's test off.
    """
    act_dim = int(task.act_dim)
    name = type(task).__name__ if not isinstance(task, type) else task.__name__
    source = where
    if thresholds is None and getattr(task, "gate_thresholds", None) is not None:
        thresholds, source = task.gate_thresholds, f"{name}.gate_thresholds"
    if thresholds is None:
        low, high = getattr(task, "action_low", None), getattr(task, "action_high", None)
        if low is None or high is None:
            if not required:
                return None
            raise ValueError(f"{where}: not given, and {name} declares neither gate_thresholds "
                             "nor action bounds (action_low, action_high) to size them from; "
                             f"give {act_dim} thresholds, one per action dimension")
        lo = np.asarray(low, np.float64).reshape(-1)
        hi = np.asarray(high, np.float64).reshape(-1)
        if lo.size != act_dim or hi.size != act_dim or not (
                np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
            if not required:  # a method without a gate does not need them
                return None
            raise ValueError(f"{where}: {name}'s action bounds must be {act_dim} finite values "
                             f"each with action_high > action_low, got {lo.tolist()} .. "
                             f"{hi.tolist()}")
        return tuple(float(x) for x in GATE_RANGE_FRACTION * (hi - lo))
    out = tuple(float(x) for x in np.asarray(thresholds, np.float64).reshape(-1))
    if len(out) != act_dim:
        raise ValueError(f"{source}: {len(out)} thresholds for a {act_dim}-dimensional action "
                         f"({list(out)}); give one per action dimension")
    if any(math.isnan(x) or x < 0 for x in out):
        raise ValueError(f"{source}: thresholds must be >= 0 (inf switches a dimension off), "
                         f"got {list(out)}")
    return out


class ControlRule:
    """Base class. ``needs_novice`` False lets the loop skip novice inference."""

    needs_novice: bool = True

    def begin_rollout(self, rollout_index: int) -> None:
        """Called before each rollout with its 0-based index in the run."""

    def expert_in_control(self, obs: np.ndarray, novice_action: np.ndarray | None,
                          expert_action: np.ndarray, rng: np.random.Generator) -> bool:
        raise NotImplementedError

    def record(self, expert_in_control: bool) -> bool:
        """Whether the step is added to D_j (with the label :meth:`label` gives)."""
        return expert_in_control

    def label(self, expert_in_control: bool, expert_action: np.ndarray,
              novice_action: np.ndarray | None) -> np.ndarray:
        """The action label a recorded step gets, ``(act_dim,)``: the expert's command."""
        return expert_action


class AlwaysExpert(ControlRule):
    """Behaviour cloning: the expert drives whole rollouts and every step is recorded."""

    needs_novice = False

    def expert_in_control(self, obs, novice_action, expert_action, rng) -> bool:  # noqa: D102
        return True

    def record(self, expert_in_control: bool) -> bool:
        return True


# ------------------------------------------------------------------ schedules for DAgger's phi
class Schedule:
    """phi as a function of the 0-based rollout index."""

    def __call__(self, i: int) -> float:
        raise NotImplementedError


@dataclass
class ConstantSchedule(Schedule):
    phi: float = 0.5

    def __call__(self, i: int) -> float:
        return float(self.phi)


@dataclass
class LinearSchedule(Schedule):
    """phi decays linearly from ``start`` to ``end`` over ``num_rollouts``, then stays at ``end``."""

    start: float = 1.0
    end: float = 0.0
    num_rollouts: int = 1000

    def __call__(self, i: int) -> float:
        frac = min(1.0, max(0.0, i / max(1, self.num_rollouts - 1)))
        return float(self.start + (self.end - self.start) * frac)


@dataclass
class ExponentialSchedule(Schedule):
    """phi_i = start * decay**i (Ross et al.'s p**i)."""

    start: float = 1.0
    decay: float = 0.99

    def __call__(self, i: int) -> float:
        return float(self.start * self.decay**i)


class BetaMixture(ControlRule):
    """DAgger: each step executes the expert's action with probability phi_i (per-step mixture).

    All visited states are recorded with the expert's label, whoever drove.
    """

    def __init__(self, schedule: Schedule) -> None:
        self.schedule = schedule
        self.phi = schedule(0)

    @property
    def needs_novice(self) -> bool:  # type: ignore[override]
        return self.phi < 1.0

    def begin_rollout(self, rollout_index: int) -> None:
        self.phi = self.schedule(rollout_index)

    def expert_in_control(self, obs, novice_action, expert_action, rng) -> bool:  # noqa: D102
        return bool(rng.random() < self.phi)

    def record(self, expert_in_control: bool) -> bool:
        return True


class ThresholdGate(ControlRule):
    """HG-DAgger's gate: takeover iff any ``|novice_k - expert_k| > thresholds[k]``.

    ``thresholds`` has one entry per action dimension, in the task's action order and units
    (e.g. ``(0.1, 1.0)`` for a steering angle in rad and a speed in m/s; a task's default:
    :func:`resolve_gate_thresholds`). The test is evaluated afresh on every step, so control
    returns to the novice as soon as all differences are within threshold. A non-finite novice
    action (NaN or inf) always means takeover.
    """

    def __init__(self, thresholds: Sequence[float]) -> None:
        self.thresholds = np.asarray(thresholds, dtype=np.float64)

    def expert_in_control(self, obs, novice_action, expert_action, rng) -> bool:  # noqa: D102
        diff = np.abs(np.asarray(novice_action, np.float64) - np.asarray(expert_action, np.float64))
        # ``not <=`` rather than ``>``: a NaN/inf novice action hands control to the expert
        return bool(np.any(~(diff <= self.thresholds)))


class CallableGate(ControlRule):
    """Any callable ``fn(obs, novice_action, expert_action) -> bool`` (e.g. a human's button)."""

    def __init__(self, fn: Callable[[np.ndarray, np.ndarray, np.ndarray], bool]) -> None:
        self.fn = fn

    def expert_in_control(self, obs, novice_action, expert_action, rng) -> bool:  # noqa: D102
        return bool(self.fn(obs, novice_action, expert_action))


class InterventionGate(ControlRule):
    """IWR's data rule (Mandlekar et al. 2020): ``rule`` decides who drives; every step is recorded.

    An intervention step (the expert in control) is labelled with the expert's command; a step
    the novice drove keeps the novice's own command as its label, since the supervisor let it
    stand. ``MethodConfig.sample_weights = "intervention"`` then balances the two kinds in
    training (:func:`megadagger.il.trainer.intervention_weights`).
    """

    def __init__(self, rule: ControlRule) -> None:
        self.rule = rule

    @property
    def needs_novice(self) -> bool:  # type: ignore[override]
        return True

    def begin_rollout(self, rollout_index: int) -> None:
        self.rule.begin_rollout(rollout_index)

    def expert_in_control(self, obs, novice_action, expert_action, rng) -> bool:  # noqa: D102
        return self.rule.expert_in_control(obs, novice_action, expert_action, rng)

    def record(self, expert_in_control: bool) -> bool:
        return True

    def label(self, expert_in_control: bool, expert_action: np.ndarray,
              novice_action: np.ndarray | None) -> np.ndarray:
        if expert_in_control or novice_action is None:
            return expert_action
        return np.asarray(novice_action, np.float32)
