"""Control rules: who drives on each step, and which steps are recorded.

A control rule answers two questions per step: is the expert in control (its action is applied),
and is the step recorded into D_j with the expert's label. The methods differ only here:

* :class:`AlwaysExpert` (behaviour cloning): the expert drives every step; all steps recorded.
* :class:`BetaMixture` (DAgger): with probability phi_i the expert's action is executed, else the
  novice's (phi from a schedule over rollouts); every visited state is labelled by the expert.
* :class:`ThresholdGate` (HG-DAgger): the expert takes over on a step iff any
  ``|novice_k - expert_k| > thresholds_k`` (paper: 0.1 rad steering, 1.0 m/s speed), compared with
  what the expert actually commands; control returns as soon as all are within threshold. Only
  expert-controlled steps are recorded.
* :class:`CallableGate`: a human (or any function) decides; only its takeovers are recorded.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = [
    "ControlRule", "AlwaysExpert", "BetaMixture", "ThresholdGate", "CallableGate",
    "Schedule", "LinearSchedule", "ConstantSchedule", "ExponentialSchedule",
]


class ControlRule:
    """Base class. ``needs_novice`` False lets the loop skip novice inference."""

    needs_novice: bool = True

    def begin_rollout(self, rollout_index: int) -> None:
        """Called before each rollout with its 0-based index in the run."""

    def expert_in_control(self, obs: np.ndarray, novice_action: np.ndarray | None,
                          expert_action: np.ndarray, rng: np.random.Generator) -> bool:
        raise NotImplementedError

    def record(self, expert_in_control: bool) -> bool:
        """Whether the step is added to D_j (with the expert's label)."""
        return expert_in_control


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
    (racing: ``(0.1, 1.0)`` for steering in rad and speed in m/s). The test is evaluated afresh on
    every step, so control returns to the novice as soon as all differences are within threshold.
    A non-finite novice action (NaN or inf) always means takeover.
    """

    def __init__(self, thresholds: tuple[float, ...] = (0.1, 1.0)) -> None:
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
