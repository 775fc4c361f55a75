"""The one rollout-collection loop shared by every method.

Per step: ask the expert what it would command (no side effects), ask the novice if the control
rule needs it, let the rule decide who drives, apply that action, record the step with the
rule's label (the expert's; the novice's own on its own steps under IWR's
:class:`~megadagger.il.gate.InterventionGate`) if the rule records it (with status ``NOT_LABELLED``
where the rule does not train on it, :meth:`~megadagger.il.gate.ControlRule.trains_on`), pass
the step's safety score to the rule (:meth:`~megadagger.il.gate.ControlRule.observe`), check
the data filter, stop on ``done`` or an unsafe step.
The recorded sample of step t is (o_t, expert label a_t, sigma_t of the transition t -> t+1,
progress of step t, the task's declared extras after the step, e.g. a pose). Every step's
``StepResult.extras`` is checked against the task's declaration (a missing, undeclared or
wrongly shaped extra is a ``ValueError`` naming it and the step).

Every rollout also counts the supervisor's effort (:func:`control_effort`, in ``meta``):
``expert_steps`` (steps the expert drove), ``takeovers`` (stretches of expert control begun,
one per rollout for behaviour cloning) and ``context_switches`` (changes of who is in control
from one step to the next). ``num_not_labelled`` counts the recorded samples the rule does not
train on (the novice's own steps under ThriftyDAgger), so that a log tells a filter's cut from
steps that were never labelled. It includes such samples that a cut then removed (their status is
the cut's), so it can exceed the number with status ``NOT_LABELLED``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .data_filter import SafetyFilter, beta_cut
from .dataset import Status
from .gate import ControlRule
from .interfaces import ActionPolicy, InteractiveTask, check_step_extras, task_extras

__all__ = ["EFFORT_KEYS", "RolloutData", "collect_rollout", "control_effort", "summarise_effort"]

#: the effort counts of every rollout's ``meta`` (:func:`control_effort`)
EFFORT_KEYS = ("expert_steps", "takeovers", "context_switches")


def control_effort(expert_in_control: Sequence[bool] | np.ndarray) -> dict[str, int]:
    """The supervisor's effort over one rollout's steps, in order (``(T,)`` bools, one per step
    run, recorded or not: True where the expert was in control).

    Returns ``expert_steps`` (number of True), ``takeovers`` (number of stretches of True: a
    step in control whose previous step was not, the first step counting when the expert starts
    in control) and ``context_switches`` (number of steps t >= 1 whose controller differs from
    step t-1's). An empty rollout is all zeros.
    """
    c = np.asarray(expert_in_control, bool).reshape(-1)
    if c.size == 0:
        return {"expert_steps": 0, "takeovers": 0, "context_switches": 0}
    changes = c[1:] != c[:-1]
    return {"expert_steps": int(c.sum()),
            "takeovers": int(c[0]) + int((changes & c[1:]).sum()),
            "context_switches": int(changes.sum())}


def summarise_effort(records: Iterable[dict[str, Any]]) -> dict[str, float | None]:
    """Means per rollout of :data:`EFFORT_KEYS` over ``records`` (one per rollout: the history
    records of :func:`~megadagger.il.loop.run_training`, or ``log.jsonl`` records), and
    ``rollouts``, their number. A count that any record lacks (an older log) is ``None``, so a
    mean is never taken over part of the rollouts; no records gives ``None`` for all."""
    recs = list(records)
    out: dict[str, float | None] = {"rollouts": float(len(recs))}
    for k in EFFORT_KEYS:
        vals = [r.get(k) for r in recs]
        out[k] = None if not recs or any(v is None for v in vals) else \
            float(sum(float(v) for v in vals) / len(vals))
    return out


@dataclass
class RolloutData:
    """The recorded samples of one rollout (k of them) and its metadata."""

    obs: np.ndarray  # (k, obs_dim) float32
    action: np.ndarray  # (k, act_dim) float32 labels (the expert's; IWR: the novice's on its own steps)
    safety: np.ndarray  # (k,) float32 sigma_t
    progress: np.ndarray  # (k,) float32
    step: np.ndarray  # (k,) int32 step index within the episode
    expert_in_control: np.ndarray  # (k,) bool
    status: np.ndarray  # (k,) int8 Status after the filter
    novice_action: np.ndarray | None = None  # (k, act_dim) float32, NaN where not asked
    meta: dict[str, Any] = field(default_factory=dict)
    extras: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (k, *shape), declared dtype

    def __len__(self) -> int:
        return int(self.obs.shape[0])


def collect_rollout(task: InteractiveTask, novice: ActionPolicy | None, expert: int,
                    control: ControlRule, *, seed: int, rng: np.random.Generator,
                    safety_filter: SafetyFilter | None = None,
                    shadow_filter: SafetyFilter | None = None,
                    max_steps: int = 100_000, gate_compares: str = "label") -> RolloutData:
    """Run one episode of ``task`` supervised by ``expert``; return what was recorded.

    Args:
        task: the task; ``task.reset(seed, expert)`` starts the episode.
        novice: the current novice (may be ``None`` when ``control.needs_novice`` is False).
        control: who drives and what is recorded (see :mod:`megadagger.il.gate`).
        rng: drives the control rule's randomness (DAgger's mixture).
        safety_filter: terminate on an unsafe step and cut beta recorded samples.
        shadow_filter: do not terminate, but compute ``meta["filter_would_keep"]``, the number
            of samples the filter would have kept (for the random-truncation control).
        gate_compares: ``"label"``: the control rule compares the novice with the expert's
            label; ``"intended"``: with ``task.expert_intended_action()`` (the label is still
            what is recorded and, when the expert drives, executed).
    """
    _check_gate_compares(task, gate_compares)
    declared = task_extras(task)
    obs = task.reset(int(seed), int(expert))
    rec_obs, rec_act, rec_sig, rec_prog, rec_step, rec_ctrl = [], [], [], [], [], []
    rec_extra: dict[str, list[np.ndarray]] = {name: [] for name in declared}
    rec_nov: list[np.ndarray] = []
    rec_train: list[bool] = []  # recorded and trained on (False: logged as NOT_LABELLED)
    outcome: str | None = None
    unsafe_step: int | None = None
    unsafe_recorded = False
    shadow_first_unsafe: int | None = None
    in_control: list[bool] = []  # per step run, recorded or not
    t = 0
    for t in range(max_steps):  # noqa: B007  (t is used after the loop)
        a_exp = np.asarray(task.expert_action(), np.float32)
        a_nov = novice.predict(obs) if (control.needs_novice and novice is not None) else None
        a_ref = a_exp if gate_compares == "label" or a_nov is None else np.asarray(
            task.expert_intended_action(), np.float32)
        in_ctrl = control.expert_in_control(obs, a_nov, a_ref, rng) if a_nov is not None \
            else True
        action = a_exp if in_ctrl else a_nov
        res = task.step(action, in_ctrl)
        extras = check_step_extras(res.extras, declared, f"step {t}: StepResult.extras")
        in_control.append(bool(in_ctrl))
        control.observe(float(res.safety))
        recorded = control.record(in_ctrl)
        if recorded:
            rec_obs.append(np.asarray(obs, np.float32))
            rec_act.append(np.asarray(control.label(in_ctrl, a_exp, a_nov), np.float32))
            rec_sig.append(res.safety)
            rec_prog.append(res.progress)
            for name, v in extras.items():
                rec_extra[name].append(v)
            rec_step.append(t)
            rec_ctrl.append(in_ctrl)
            rec_train.append(control.trains_on(in_ctrl))
            rec_nov.append(np.full_like(a_exp, np.nan) if a_nov is None else np.asarray(a_nov, np.float32))
        for flt, is_shadow in ((safety_filter, False), (shadow_filter, True)):
            if flt is None or not (recorded or flt.check_all_steps) or not flt.is_unsafe(
                    res.safety):
                continue
            if is_shadow:
                if shadow_first_unsafe is None:
                    shadow_first_unsafe = len(rec_obs) - (1 if recorded else 0)
            elif unsafe_step is None:
                unsafe_step, unsafe_recorded = t, recorded
        obs = res.obs
        if unsafe_step is not None:
            outcome = "filtered_unsafe" if not res.done else res.outcome
            break
        if res.done:
            outcome = res.outcome
            break
    k = len(rec_obs)
    status = _filter_status(k, safety_filter, unsafe_step, unsafe_recorded, outcome, rec_train)
    effort = control_effort(in_control)
    meta: dict[str, Any] = {
        "expert_id": int(expert), "seed": int(seed), "outcome": outcome,
        "num_steps": t + 1, "expert_steps": effort["expert_steps"], "num_recorded": k,
        "unsafe_step": unsafe_step, "num_kept": int((status == Status.KEPT).sum()),
        "takeovers": effort["takeovers"], "context_switches": effort["context_switches"],
        "num_not_labelled": int(k - sum(rec_train)),
    }
    if shadow_filter is not None:
        meta["filter_would_keep"] = _shadow_keep(k, shadow_filter, shadow_first_unsafe, outcome)
    od = getattr(task, "obs_dim", None) or (rec_obs[0].size if k else 0)
    ad = getattr(task, "act_dim", None) or (rec_act[0].size if k else 0)
    return RolloutData(
        obs=np.asarray(rec_obs, np.float32).reshape(k, od),
        action=np.asarray(rec_act, np.float32).reshape(k, ad),
        safety=np.asarray(rec_sig, np.float32),
        progress=np.asarray(rec_prog, np.float32),
        step=np.asarray(rec_step, np.int32),
        expert_in_control=np.asarray(rec_ctrl, bool),
        status=status,
        novice_action=np.asarray(rec_nov, np.float32).reshape(k, ad),
        meta=meta,
        extras={name: np.asarray(rec_extra[name], spec.dtype).reshape(k, *spec.shape)
                for name, spec in declared.items()},
    )


def _check_gate_compares(task: InteractiveTask, gate_compares: str) -> None:
    """ValueError unless ``gate_compares`` is ``"label"`` or ``"intended"`` (which needs a task
    with ``expert_intended_action()``)."""
    if gate_compares not in ("label", "intended"):
        raise ValueError(f"gate_compares must be 'label' or 'intended', got {gate_compares!r}")
    if gate_compares == "intended" and not callable(getattr(task, "expert_intended_action", None)):
        raise ValueError(f"gate_compares='intended' needs a task with expert_intended_action(); "
                         f"{type(task).__name__} has none")


def _filter_status(k: int, safety_filter: SafetyFilter | None, unsafe_step: int | None,
                   unsafe_recorded: bool, outcome: str | None, trained: list[bool]) -> np.ndarray:
    """The ``(k,)`` int8 :class:`Status` of the recorded samples after the safety filter: the last
    beta samples before an unsafe step (or before a truncating outcome) are cut, and a kept sample
    that is not trained on (``trained``, ``(k,)``) is NOT_LABELLED."""
    status = np.full(k, Status.KEPT, np.int8)
    if safety_filter is not None:
        if unsafe_step is not None:
            status = beta_cut(k, safety_filter.beta, unsafe_last=unsafe_recorded)
        elif outcome in safety_filter.truncate_on_outcomes:
            status = beta_cut(k, safety_filter.beta, unsafe_last=False)
            status[status == Status.FILTERED_BETA] = Status.FILTERED_OUTCOME
    status[(status == Status.KEPT) & ~np.asarray(trained, bool).reshape(k)] = Status.NOT_LABELLED
    return status


def _shadow_keep(k: int, shadow_filter: SafetyFilter, shadow_first_unsafe: int | None,
                 outcome: str | None) -> int:
    """How many of ``k`` recorded samples the shadow filter would have kept."""
    if shadow_first_unsafe is not None:
        return max(0, shadow_first_unsafe - shadow_filter.beta)
    if outcome in shadow_filter.truncate_on_outcomes:  # the filter's outcome cut, as above
        return max(0, k - shadow_filter.beta)
    return k
