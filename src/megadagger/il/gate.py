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
* :class:`NoveltyGate` (robot-gated: EnsembleDAgger, Menda et al. 2019; ThriftyDAgger, Hoque et
  al. 2021): the *novice* asks for help when its ensemble disagrees (novelty above a threshold
  set from a target query rate, :func:`novelty_threshold`), or when the last safety score was
  low (risk); every step is recorded, and the novice's own steps are trained on or only logged.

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
    "InterventionGate", "NoveltyGate", "novelty_threshold",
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

    def trains_on(self, expert_in_control: bool) -> bool:
        """Whether a recorded step enters the training view; False: it is logged with status
        ``NOT_LABELLED`` (the robot-gated :class:`NoveltyGate`'s own steps)."""
        return True

    def observe(self, safety: float) -> None:
        """Called after every step with the safety score sigma of the transition just made."""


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


def novelty_threshold(novelty: np.ndarray, rate: float) -> float:
    """ThriftyDAgger's threshold from a target query rate (Hoque et al. 2021): the ``(1 - rate)``
    quantile of ``novelty`` ``(N,)`` (the novice's novelty over the states it visited), so that a
    fraction ``rate`` of those states lies strictly above it.

    Uses the "higher" empirical quantile (an observed value, no interpolation): with ``N``
    distinct values exactly ``floor(rate * N)`` of them exceed it. ``rate`` in ``(0, 1)``; an
    empty sample gives ``0.0`` (every positive novelty asks for help). Non-finite values are a
    ``ValueError``.
    """
    x = np.asarray(novelty, np.float64).reshape(-1)
    if not 0.0 < float(rate) < 1.0:
        raise ValueError(f"novelty_threshold: rate must be in (0, 1), got {rate!r}")
    if x.size == 0:
        return 0.0
    if not np.all(np.isfinite(x)):
        raise ValueError("novelty_threshold: novelty values must be finite")
    xs = np.sort(x)
    # the smallest observed value with at most floor(rate * N) values above it
    k = x.size - int(math.floor(float(rate) * x.size)) - 1
    return float(xs[max(k, 0)])


class NoveltyGate(ControlRule):
    """Robot-gated control: the novice asks the expert for help.

    ``novelty(obs) -> float``: the novice's novelty at ``obs`` (its ensemble's disagreement,
    :meth:`megadagger.il.ensemble.EnsemblePolicy.novelty`); ``threshold`` (tau_n, same units)
    is set by the training loop after each update (:func:`novelty_threshold`). While the novice
    drives, it hands control to the expert (a query) on a step iff

    * ``novelty(obs) > tau_n`` (EnsembleDAgger's and ThriftyDAgger's novelty test), or
    * ``risk_sigma`` is not None and the safety score sigma of the last transition is below it
      (the risk test: ThriftyDAgger's risk, here read from the task's own safety score; no test
      on a rollout's first step, where no sigma is known yet), or
    * ``discrepancy`` and any ``|novice_k - expert_k| > thresholds[k]`` (EnsembleDAgger's
      safety test: the novice acts only where it is close to the expert).

    While the expert drives, control returns to the novice only when the novelty and risk tests
    pass *and* the novice's command agrees with the expert's within ``thresholds`` (ThriftyDAgger's
    switch-back; with ``discrepancy`` this is the negation of the query test, so EnsembleDAgger's
    rule has no memory). A non-finite novice action or novelty always means the expert drives.

    Every step is recorded with the expert's label; ``train_on_novice_steps`` False (ThriftyDAgger)
    logs the novice's own steps as ``NOT_LABELLED`` (never trained on, but their states set
    tau_n), True (EnsembleDAgger: the expert labels every visited state) trains on them.
    """

    def __init__(self, novelty: Callable[[np.ndarray], float], thresholds: Sequence[float], *,
                 discrepancy: bool = False, risk_sigma: float | None = None,
                 train_on_novice_steps: bool = False, threshold: float = 0.0) -> None:
        self.novelty = novelty
        self.thresholds = np.asarray(thresholds, dtype=np.float64)
        self.discrepancy = bool(discrepancy)
        self.risk_sigma = None if risk_sigma is None else float(risk_sigma)
        self.train_on_novice_steps = bool(train_on_novice_steps)
        self.threshold = float(threshold)
        self._expert_driving = False
        self._last_sigma = math.nan

    def begin_rollout(self, rollout_index: int) -> None:
        self._expert_driving = False
        self._last_sigma = math.nan

    def observe(self, safety: float) -> None:
        self._last_sigma = float(safety)

    def risky(self) -> bool:
        """The risk test: the last transition's sigma is below ``risk_sigma`` (False without one)."""
        return self.risk_sigma is not None and bool(self._last_sigma < self.risk_sigma)

    def expert_in_control(self, obs, novice_action, expert_action, rng) -> bool:  # noqa: D102
        nov = float(self.novelty(obs))
        novel = not nov <= self.threshold  # NaN novelty: the expert drives
        diff = np.abs(np.asarray(novice_action, np.float64) - np.asarray(expert_action, np.float64))
        agree = bool(np.all(diff <= self.thresholds))
        if not np.all(np.isfinite(np.asarray(novice_action, np.float64))):
            self._expert_driving = True
        elif self._expert_driving:
            self._expert_driving = novel or self.risky() or not agree
        else:
            self._expert_driving = novel or self.risky() or (self.discrepancy and not agree)
        return self._expert_driving

    def record(self, expert_in_control: bool) -> bool:
        return True

    def trains_on(self, expert_in_control: bool) -> bool:
        return expert_in_control or self.train_on_novice_steps
