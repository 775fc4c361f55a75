"""One test per rule of docs/learning.md: the score omega, ties, NaN, the filter's boundaries,
the control rules and their schedules, the expert schedule and the training cadence.

Every expected value is computed by hand in the comments from the documented rule, never copied
from the code's output.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from megadagger.il import (
    METHODS,
    AlwaysExpert,
    BetaMixture,
    CallableGate,
    ConstantSchedule,
    ExponentialSchedule,
    LinearSchedule,
    Relabel,
    SafetyFilter,
    Status,
    ThresholdGate,
    beta_cut,
    collect_rollout,
    expert_for_rollout,
    random_truncation,
    resolve_conflicts,
    run_training,
)
from megadagger.il.conflict import unit_rows
from megadagger.il.methods import control_rule as _control_rule

from .rules_tasks import FixedNovice, ScriptedTask

K, U, B = Status.KEPT, Status.FILTERED_UNSAFE, Status.FILTERED_BETA
OC, R = Status.FILTERED_OUTCOME, Status.TRUNCATED_RANDOM
RNG = np.random.default_rng


# ------------------------------------------------------------------------------ resolver: omega
def one_group(new, old, **kw):
    """One new sample n0 = (1, 0) and stored samples o_k = (1, 0.01 k): all in n0's group
    (cos(n0, o_k) = 1/sqrt(1 + 1e-4 k^2) > 0.999 for k < 4). ``new``/``old``: (sigma, progress)
    pairs. Labels: n0 -> 100, o_k -> k, so the winner is read off the new label."""
    m, n = len(new), len(old)
    assert m == 1
    new_obs = np.array([[1.0, 0.0]], np.float32)
    old_obs = np.array([[1.0, 0.01 * k] for k in range(n)], np.float32)
    new_a = np.array([[100.0, 0.0]], np.float32)
    old_a = np.array([[float(k), 0.0] for k in range(n)], np.float32)
    ns, np_ = (np.array([v[i] for v in new], np.float32) for i in (0, 1))
    os_, op = (np.array([v[i] for v in old], np.float32) for i in (0, 1))
    return resolve_conflicts(new_obs, ns, np_, new_a, old_obs, os_, op, old_a, **kw)


def winner_label(res) -> float:
    return float(res.new_actions[0, 0])


# n0, o0, o1 with sigma rising and progress falling: sigma 0, 0.6, 1; progress 1, 0.9, 0.
OPPOSITE_NEW = [(0.0, 1.0)]
OPPOSITE_OLD = [(0.6, 0.9), (1.0, 0.0)]


def test_omega_progress_term_on_its_own():
    # minmax(sigma) = 0, 0.6, 1; minmax(progress) = (1-0)/1, 0.9, 0 = 1, 0.9, 0
    # omega = 1.0, 1.5, 1.0 -> o0 (label 0) wins although o1 has the highest sigma.
    # (A progress term computed from sigma would give omega = 0, 1.2, 2 and pick o1.)
    res = one_group(OPPOSITE_NEW, OPPOSITE_OLD)
    assert winner_label(res) == 0.0
    assert res.report.new_omega[0] == pytest.approx(1.0)
    assert res.report.group_best_omega[0] == pytest.approx(1.5)
    assert res.old_actions[:, 0].tolist() == [0.0, 0.0]  # o1 takes the winner's label too


@pytest.mark.parametrize("weights, winner, best", [
    ((1.0, 0.0), 1.0, 1.0),     # sigma only: 0, 0.6, 1 -> o1
    ((0.0, 1.0), 100.0, 1.0),   # progress only: 1, 0.9, 0 -> n0 (label 100)
    ((3.0, 1.0), 1.0, 3.0),     # 0+1, 1.8+0.9=2.7, 3+0=3 -> o1 (swapped weights: 3, 3.3, 1 -> o0)
    ((2.0, 1.0), 0.0, 2.1),     # 0+1, 1.2+0.9=2.1, 2+0=2 -> o0
])
def test_omega_weights(weights, winner, best):
    res = one_group(OPPOSITE_NEW, OPPOSITE_OLD, weights=weights)
    assert winner_label(res) == winner
    assert res.report.group_best_omega[0] == pytest.approx(best, abs=1e-6)


def test_minmax_is_taken_within_each_group():
    # group A: n0=(1,0) with o0=(1,0.01); group B: n1=(0,1) with o1=(0.01,1), o2=(0.02,1)
    # sigma A: n0 0, o0 1; sigma B: n1 100.5, o1 100, o2 101 (progress all 0: term 0)
    # within B: n1 -> (100.5-100)/(101-100) = 0.5 (a global min-max would give 100.5/101)
    new_obs = np.array([[1, 0], [0, 1]], np.float32)
    old_obs = np.array([[1, 0.01], [0.01, 1], [0.02, 1]], np.float32)
    res = resolve_conflicts(new_obs, np.array([0, 100.5]), np.zeros(2), np.array([[7, 0], [8, 0]]),
                            old_obs, np.array([1, 100, 101]), np.zeros(3),
                            np.array([[0, 0], [1, 0], [2, 0]]))
    assert res.report.new_group.tolist() == [0, 1]
    assert res.report.new_omega.tolist() == pytest.approx([0.0, 0.5])
    assert res.new_actions[:, 0].tolist() == [0, 2]  # A: o0 wins; B: o2 (omega 1) wins


def test_signed_sigma_is_used():
    # n0 sigma -2, o0 sigma -0.5, equal progress: minmax(signed) n0 0, o0 1 -> o0 wins.
    # With |sigma| n0 would score 1 and win.
    res = one_group([(-2.0, 3.0)], [(-0.5, 3.0)])
    assert winner_label(res) == 0.0 and res.report.new_omega[0] == 0.0


def test_zero_range_term_is_zero_for_all_members():
    # sigma all 0.3 -> that term is 0 (not 0/0 = NaN); progress 2, 0, 1 -> 1, 0, 0.5
    res = one_group([(0.3, 2.0)], [(0.3, 0.0), (0.3, 1.0)])
    assert res.report.new_omega[0] == 1.0 and winner_label(res) == 100.0
    assert res.report.group_best_omega[0] == 1.0


def test_nan_scores_count_as_the_group_minimum():
    # n0 sigma NaN, o0 sigma 1, o1 sigma 3 -> sigma terms 0 (NaN = minimum), 0, 1
    # progress 1, 0, 0.5 -> 1, 0, 0.5;  omega = 1, 0, 1.5 -> o1 (label 1) wins
    res = one_group([(math.nan, 1.0)], [(1.0, 0.0), (3.0, 0.5)])
    assert res.report.new_omega[0] == pytest.approx(1.0)
    assert winner_label(res) == 1.0
    # NaN progress too: n0 (sigma 5, progress NaN) vs o0 (sigma 0, progress 4), o1 (sigma 1, 2):
    # sigma terms 1, 0, 0.2; progress terms 0 (NaN), (4-2)/2 = 1, 0 -> omega 1, 1, 0.2
    # tie n0/o0 -> the stored sample o0 wins
    res = one_group([(5.0, math.nan)], [(0.0, 4.0), (1.0, 2.0)])
    assert res.report.new_omega[0] == pytest.approx(1.0)
    assert winner_label(res) == 0.0
    assert np.isfinite(res.report.group_best_omega).all()


def test_ties_go_to_stored_then_lowest_index():
    # all equal: omega 0, 0, 0 -> stored before new, lowest index: o0
    res = one_group([(1.0, 1.0)], [(1.0, 1.0), (1.0, 1.0)])
    assert winner_label(res) == 0.0 and res.old_actions[:, 0].tolist() == [0.0, 0.0]
    # n0 and o1 tie at the top (omega 1), o0 below: o1 wins although n0 has the lower index
    res = one_group([(1.0, 0.0)], [(0.0, 0.0), (1.0, 0.0)])
    assert winner_label(res) == 1.0
    # o1 and o2 tie at the top: the lower index o1 wins
    res = one_group([(0.0, 0.0)], [(0.0, 0.0), (1.0, 0.0), (1.0, 0.0)])
    assert winner_label(res) == 1.0 and res.old_actions[:, 0].tolist() == [1.0, 1.0, 1.0]


def test_keep_on_full_tie_only_for_full_ties():
    full = one_group([(1.0, 1.0)], [(1.0, 1.0)], keep_on_full_tie=True)
    assert winner_label(full) == 100.0 and full.old_actions[0, 0] == 0.0
    assert full.report.new_replaced.size == 0 and full.report.old_replaced.size == 0
    part = one_group([(1.0, 1.0)], [(2.0, 1.0)], keep_on_full_tie=True)  # omega 0 vs 1
    assert winner_label(part) == 0.0
    # only the loser is reported replaced, not the winner
    assert part.report.new_replaced.tolist() == [0] and part.report.old_replaced.size == 0


def test_similarity_is_strictly_above_epsilon():
    # cos((1,0), (0,1)) = 0: with epsilon 0 the pair is not similar (0 > 0 is false)
    obs_n, obs_o = np.array([[1, 0]], np.float32), np.array([[0, 1], [1, 0]], np.float32)
    res = resolve_conflicts(obs_n, [5.0], [5.0], [[100, 0]], obs_o, [0.0, 0.0], [0.0, 0.0],
                            [[0, 0], [1, 0]], epsilon=0.0)
    # only o1 (cos 1) joins; n0 has the higher omega and keeps 100; o0 keeps its label
    assert res.report.group_size.tolist() == [2] and res.report.num_old_members == 1
    assert res.old_actions[:, 0].tolist() == [0, 100]
    # a zero-norm stored row is never similar (its cosine is taken as 0)
    res = resolve_conflicts(obs_n, [0.0], [0.0], [[100, 0]], np.zeros((1, 2), np.float32), [9.0],
                            [9.0], [[0, 0]], epsilon=0.0)
    assert res.report.num_groups == 0 and res.new_actions[0, 0] == 100


# ------------------------------------------------------------------------------ the data filter
def test_filter_threshold_boundaries():
    paper = SafetyFilter()  # threshold 0
    assert paper.threshold == 0.0 and paper.beta == 70
    assert not paper.is_unsafe(0.0)  # exactly at the threshold: not unsafe (sigma < 0 is)
    assert paper.is_unsafe(-1e-9) and not paper.is_unsafe(1e-9)
    assert not paper.is_unsafe(math.nan)  # NaN is never unsafe
    authors = SafetyFilter(threshold=-0.1)
    assert not authors.is_unsafe(-0.1) and not authors.is_unsafe(-0.05)
    assert authors.is_unsafe(-0.1000001)


def run_sigmas(sigmas, flt, novice=None, control=None):
    task = ScriptedTask(len(sigmas), sigma=lambda e, t: sigmas[t])
    return collect_rollout(task, novice, 0, control or AlwaysExpert(), seed=0, rng=RNG(0),
                           safety_filter=flt)


@pytest.mark.parametrize("sigmas, beta, statuses, steps", [
    # unsafe at the very first step: only that sample, dropped as UNSAFE; the rollout stops
    ([-1, 1, 1, 1], 70, [U], 1),
    # unsafe at step 2 with beta 70 > 2 recorded before it: everything goes
    ([1, 1, -1, 1, 1], 70, [B, B, U], 3),
    # beta 2 at step 3: one sample survives at the start
    ([1, 1, 1, -1, 1], 2, [K, B, B, U], 4),
    # beta 0: only the unsafe sample itself
    ([1, 1, 1, -1, 1], 0, [K, K, K, U], 4),
    # sigma exactly 0 is not unsafe: nothing happens
    ([1, 0, 0, 1], 2, [K, K, K, K], 4),
])
def test_filter_cut_at_the_start_and_boundaries(sigmas, beta, statuses, steps):
    ro = run_sigmas(sigmas, SafetyFilter(beta=beta))
    assert ro.status.tolist() == statuses
    assert ro.meta["num_steps"] == steps  # terminated at once on the unsafe step
    assert ro.meta["outcome"] == ("filtered_unsafe" if U in statuses else "end")


def test_beta_counts_recorded_samples_not_steps():
    # Gate: the novice disagrees on odd steps only, so steps 1, 3, 5, 7 are recorded.
    # sigma < 0 at step 7; beta 2 -> the two recorded samples before it (steps 3, 5) are cut,
    # not steps 5, 6 (which would leave step 3 kept).
    sigmas = [1, 1, 1, 1, 1, 1, 1, -1, 1, 1]
    nov = FixedNovice(lambda o: [10.0 if np.argmax(o) % 2 == 0 else 99.0, 0.0])
    ro = run_sigmas(sigmas, SafetyFilter(beta=2), novice=nov, control=ThresholdGate((0.1, 1.0)))
    assert ro.step.tolist() == [1, 3, 5, 7]
    assert ro.status.tolist() == [K, B, B, U]


def test_filter_checks_only_recorded_steps_unless_told():
    # sigma < 0 on step 2, a novice step (not recorded): Algorithm 1 checks only expert steps
    sigmas = [1, 1, -1, 1, 1, 1]
    nov = FixedNovice(lambda o: [10.0 if np.argmax(o) == 2 else 99.0, 0.0])
    gate = ThresholdGate((0.1, 1.0))
    ro = run_sigmas(sigmas, SafetyFilter(beta=1), novice=nov, control=gate)
    assert ro.step.tolist() == [0, 1, 3, 4, 5] and (ro.status == K).all()
    assert ro.meta["unsafe_step"] is None and ro.meta["outcome"] == "end"
    # check_all_steps: stops at step 2; the unsafe step is not recorded, so the cut starts at
    # the end: the last beta = 1 recorded sample (step 1) is FILTERED_BETA, none is UNSAFE
    ro = run_sigmas(sigmas, SafetyFilter(beta=1, check_all_steps=True), novice=nov, control=gate)
    assert ro.step.tolist() == [0, 1] and ro.status.tolist() == [K, B]
    assert ro.meta["unsafe_step"] == 2 and ro.meta["num_steps"] == 3


def test_outcome_cut():
    flt = SafetyFilter(beta=2, truncate_on_outcomes=("end",))
    assert run_sigmas([1, 1, 1, 1], flt).status.tolist() == [K, K, OC, OC]
    other = SafetyFilter(beta=2, truncate_on_outcomes=("collision_wall",))
    assert run_sigmas([1, 1, 1, 1], other).status.tolist() == [K, K, K, K]


def test_beta_cut_function():
    # statuses are int8 (RolloutData.status, the dataset's status column)
    assert beta_cut(5, 2, True).dtype == np.int8
    assert random_truncation(5, 2, RNG(0)).dtype == np.int8
    # the docstring's example, and the cut longer than the rollout
    assert beta_cut(5, 2, True).tolist() == [K, K, B, B, U]
    assert beta_cut(5, 2, False).tolist() == [K, K, K, B, B]
    assert beta_cut(1, 70, True).tolist() == [U]
    assert beta_cut(2, 70, False).tolist() == [B, B]


def test_random_truncation_is_uniform_and_exact():
    # keep 3 of 10, 4000 draws: each index kept with p = 0.3, count ~ Bin(4000, 0.3):
    # mean 1200, sd sqrt(4000*0.3*0.7) = 29 -> within 5 sd = 145
    rng = RNG(3)
    counts = np.zeros(10)
    for _ in range(4000):
        st = random_truncation(10, 3, rng)
        assert (st == K).sum() == 3 and (st == R).sum() == 7
        counts += st == K
    assert np.abs(counts - 1200).max() < 145
    assert (random_truncation(4, 9, rng) == K).all()  # more than recorded: all kept
    assert (random_truncation(4, -1, rng) == R).all()


def test_random_truncation_in_the_loop_keeps_the_filters_count():
    # 12 steps, sigma < 0 at step 6 (the rollout is NOT stopped by the shadow filter);
    # beta 2: the filter would keep 6 - 2 = 4 samples -> 4 of 12 kept at random
    sig = [1, 1, 1, 1, 1, 1, -1, 1, 1, 1, 1, 1]
    task = ScriptedTask(12, num_experts=1, sigma=lambda e, t: sig[t])
    cfg = METHODS["hg-dagger-random-trunc"].with_(filter_beta=2, updates_per_round=1,
                                                  hidden=(8,), control="expert")
    res = run_training(task, cfg, 3, seed=0)
    st = res.dataset.column("status")
    for r in range(3):
        mine = st[res.dataset.column("rollout_id") == r]
        assert mine.size == 12 and res.history[r]["filter_would_keep"] == 4
        assert sorted(set(mine.tolist())) == [K, R] and (mine == K).sum() == 4
    # different rollouts keep different samples (a fixed cut would keep the same)
    picks = [tuple(np.flatnonzero(st[res.dataset.column("rollout_id") == r] == K)) for r in range(3)]
    assert len(set(picks)) > 1


# ------------------------------------------------------------------------------ control rules
def test_gate_thresholds_strict_per_dimension_and_absolute():
    g = ThresholdGate((0.25, 1.0))  # binary-exact thresholds
    e = np.array([1.0, 4.0])
    rng = RNG(0)

    def takeover(nov):
        return g.expert_in_control(None, np.array(nov), e, rng)

    assert not takeover([1.25, 4.0])    # |d steer| = 0.25 exactly: within
    assert not takeover([1.0, 5.0])     # |d speed| = 1.0 exactly: within
    assert not takeover([0.75, 3.0])    # both exactly at threshold from below
    assert takeover([1.25 + 2**-20, 4.0])
    assert takeover([0.5, 4.0])         # steering 0.5 below the expert's: |d| counts
    assert takeover([1.0, 2.5])         # speed 1.5 below
    assert takeover([1.0, 5.5])
    # the methods leave the thresholds to the task; the racing task's are the paper's
    # (0.1 rad, 1.0 m/s), so every racing run gates with those
    from megadagger.il import config_for_task
    from megadagger.scenarios.task import RacingTask

    assert METHODS["hg-dagger"].gate_thresholds is None
    cfg = config_for_task(METHODS["mega-dagger"], RacingTask)
    assert cfg.gate_thresholds == (0.1, 1.0)
    assert _control_rule(cfg).thresholds.tolist() == [0.1, 1.0]


def test_gate_control_returns_to_the_novice_at_once():
    # novice disagrees on steps 2, 3 and 6 only; those steps are driven and recorded by the expert
    bad = {2, 3, 6}
    nov = FixedNovice(lambda o: [99.0 if np.argmax(o) in bad else 10.0, 0.0])
    task = ScriptedTask(8)
    ro = collect_rollout(task, nov, 0, ThresholdGate((0.1, 1.0)), seed=0, rng=RNG(0))
    assert ro.step.tolist() == [2, 3, 6] and ro.expert_in_control.all()
    applied = [a[0] for a in task.applied]
    assert applied == [10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0]  # expert's or novice's 10
    assert ro.meta["expert_steps"] == 3 and ro.meta["num_steps"] == 8


def test_bc_expert_drives_and_records_every_step_without_the_novice():
    rule = AlwaysExpert()
    assert rule.expert_in_control(None, np.zeros(2), np.ones(2), RNG(0)) is True
    assert rule.record(False) is True and not rule.needs_novice
    nov = FixedNovice(lambda o: [0.0, 0.0])
    task = ScriptedTask(5)
    ro = collect_rollout(task, nov, 0, AlwaysExpert(), seed=0, rng=RNG(0))
    assert nov.calls == 0 and len(ro) == 5 and ro.expert_in_control.all()
    assert [a[0] for a in task.applied] == [10.0] * 5


def test_dagger_records_every_visited_state_whoever_drives():
    # phi 0: the novice drives every step, yet all 6 steps are recorded with the expert's label
    nov = FixedNovice(lambda o: [-3.0, 0.0])
    task = ScriptedTask(6)
    mix = BetaMixture(ConstantSchedule(0.0))
    ro = collect_rollout(task, nov, 0, mix, seed=0, rng=RNG(0))
    assert len(ro) == 6 and not ro.expert_in_control.any()
    assert ro.action[:, 0].tolist() == [10.0] * 6 and [a[0] for a in task.applied] == [-3.0] * 6


def test_callable_gate_asks_the_function_and_records_its_takeovers():
    seen = []

    def human(obs, nov, exp):
        seen.append((int(np.argmax(obs)), float(nov[0]), float(exp[0])))
        return int(np.argmax(obs)) in (1, 4)  # presses the button on steps 1 and 4

    nov = FixedNovice(lambda o: [3.0, 0.0])
    task = ScriptedTask(6)
    ro = collect_rollout(task, nov, 0, CallableGate(human), seed=0, rng=RNG(0))
    assert seen == [(t, 3.0, 10.0) for t in range(6)]  # obs, novice and expert action, in order
    assert ro.step.tolist() == [1, 4] and ro.meta["expert_steps"] == 2
    assert [a[0] for a in task.applied] == [3.0, 10.0, 3.0, 3.0, 10.0, 3.0]


def test_mixture_starts_at_phi_0_before_any_rollout():
    mix = BetaMixture(LinearSchedule(1.0, 0.0, 3))  # phi 1, 0.5, 0
    assert mix.phi == 1.0 and not mix.needs_novice  # phi_0 = 1: no novice inference needed
    mix.begin_rollout(1)
    assert mix.phi == 0.5 and mix.needs_novice
    mix.begin_rollout(2)
    rng = RNG(0)
    assert not any(mix.expert_in_control(None, None, None, rng) for _ in range(200))  # phi 0


def test_schedules_hand_values():
    lin = LinearSchedule(1.0, 0.0, 1000)  # paper: 1 -> 0 over 1000 rollouts
    assert lin(0) == 1.0 and lin(999) == 0.0 and lin(5000) == 0.0
    assert lin(1) == pytest.approx(1 - 1 / 999) and lin(333) == pytest.approx(1 - 333 / 999)
    assert lin(-5) == 1.0
    assert LinearSchedule(0.8, 0.2, 4)(2) == pytest.approx(0.8 - 0.6 * 2 / 3)  # 0.4
    assert LinearSchedule(1.0, 0.0, 2)(1) == 0.0  # over 2 rollouts: 1, then 0
    assert LinearSchedule(1.0, 0.0, 1)(0) == 1.0 and LinearSchedule(1.0, 0.0, 1)(1) == 0.0
    assert ExponentialSchedule(1.0, 0.5)(3) == 0.125
    assert ExponentialSchedule(0.8, 0.9)(2) == pytest.approx(0.8 * 0.81)
    # DAgger's default is that linear 1 -> 0 over the run (here 1000 rollouts)
    mix = _control_rule(METHODS["dagger"].resolved(1000))
    assert isinstance(mix, BetaMixture)
    assert mix.schedule(0) == 1.0 and mix.schedule(999) == 0.0
    assert mix.schedule(500) == pytest.approx(1 - 500 / 999)


def test_dagger_mixture_falls_across_rollouts_inside_the_loop():
    # phi = 1, 0.75, 0.5, 0.25, 0 over 5 rollouts of 400 steps (mixture_rollouts = 5)
    # expert steps ~ Bin(400, phi): sd <= 10; allow 4 sd = 40 around 400*phi
    task = ScriptedTask(400)
    cfg = METHODS["dagger"].with_(mixture_rollouts=5, updates_per_round=1, hidden=(8,),
                                  train_every="rollout")
    res = run_training(task, cfg, 5, seed=0)
    exp_steps = [h["expert_steps"] for h in res.history]
    assert exp_steps[0] == 400 and exp_steps[-1] == 0
    for got, phi in zip(exp_steps[1:4], (0.75, 0.5, 0.25), strict=True):
        assert abs(got - 400 * phi) < 40, exp_steps
    assert all(h["num_recorded"] == h["num_steps"] == 400 for h in res.history)
    # the dataset's per-sample flag agrees with the per-rollout count
    eic = res.dataset.column("expert_in_control")
    rid = res.dataset.column("rollout_id")
    assert [int(eic[rid == r].sum()) for r in range(5)] == exp_steps


def test_mixture_draws_come_from_the_run_seed():
    task = ScriptedTask(100)
    cfg = METHODS["dagger"].with_(mixture_rollouts=3, updates_per_round=1, hidden=(8,))
    a = run_training(task, cfg, 3, seed=1).dataset.column("expert_in_control")
    b = run_training(task, cfg, 3, seed=1).dataset.column("expert_in_control")
    c = run_training(task, cfg, 3, seed=2).dataset.column("expert_in_control")
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_expert_schedules_all_three():
    cfg = METHODS["mega-dagger"]
    assert [expert_for_rollout(cfg, r, 5) for r in range(7)] == [0, 1, 2, 3, 4, 0, 1]
    blocks = cfg.with_(experts="blocks")  # authors: blocks of 210
    assert blocks.expert_block == 210
    assert [expert_for_rollout(blocks, r, 5) for r in (0, 209, 210, 419, 420, 1049, 1050)] == \
        [0, 0, 1, 1, 2, 4, 0]  # 1050 // 210 = 5 -> 5 % 5 = 0
    single = cfg.with_(experts="single", single_expert=3)
    assert {expert_for_rollout(single, r, 5) for r in range(12)} == {3}


@pytest.mark.parametrize("train_every, experts, trained", [
    ("iteration", "round_robin", [2, 5, 6]),  # every M = 3 rollouts, and the last one
    ("rollout", "round_robin", [0, 1, 2, 3, 4, 5, 6]),
    ("iteration", "single", [0, 1, 2, 3, 4, 5, 6]),  # a single-expert iteration is one rollout
])
def test_training_cadence(train_every, experts, trained):
    task = ScriptedTask(5, num_experts=3)
    cfg = METHODS["hg-dagger"].with_(train_every=train_every, experts=experts,
                                     updates_per_round=2, hidden=(8,), control="expert")
    res = run_training(task, cfg, 7, seed=0)
    got = [h["rollout"] for h in res.history if not math.isnan(h["loss"])]
    assert got == trained


# ------------------------------------------------------------------------------ resolver in the loop
def test_resolver_relabels_inside_the_loop_with_provenance():
    # Two experts see the same 4 states (e_0..e_3) in rollouts 0 (expert 0) and 1 (expert 1).
    # Expert 0: label 10, sigma 1, progress 1; expert 1: label 20, sigma 2, progress 1.
    # Rollout 1's samples group with rollout 0's at the same step (cos 1; other steps cos 0);
    # omega: expert 1's sample 1 (sigma term 1), expert 0's 0 -> expert 1's label 20 replaces
    # every rollout-0 label, recorded as CONFLICT, replaced_by = the rollout-1 row, at rollout 1.
    task = ScriptedTask(4, num_experts=2, label=lambda e, t: 10.0 * (e + 1),
                        sigma=lambda e, t: 1.0 + e)
    cfg = METHODS["mega-dagger"].with_(updates_per_round=1, hidden=(8,), control="expert")
    ds = run_training(task, cfg, 2, seed=0).dataset
    assert ds.column("rollout_id").tolist() == [0] * 4 + [1] * 4
    assert ds.column("action")[:, 0].tolist() == [20.0] * 8
    assert ds.column("original_action")[:, 0].tolist() == [10.0] * 4 + [20.0] * 4
    assert ds.column("relabel").tolist() == [Relabel.CONFLICT] * 4 + [Relabel.NONE] * 4
    assert ds.column("replaced_by").tolist() == [4, 5, 6, 7, -1, -1, -1, -1]
    assert ds.column("replaced_at")[:4].tolist() == [1] * 4
    # the relabelled samples keep their own scores (sigma 1), as documented
    assert ds.column("safety").tolist() == [1.0] * 4 + [2.0] * 4
    # the other direction: the new rollout loses when its sigma is lower
    task = ScriptedTask(4, num_experts=2, sigma=lambda e, t: 2.0 - e)
    ds = run_training(task, cfg, 2, seed=0).dataset
    assert ds.column("action")[:, 0].tolist() == [10.0] * 8
    assert ds.column("replaced_by").tolist() == [-1] * 4 + [0, 1, 2, 3]
    assert ds.column("relabel").tolist() == [Relabel.NONE] * 4 + [Relabel.CONFLICT] * 4


def test_resolver_only_against_the_training_view():
    # Rollout 0 (expert 0, sigma -1 at its last step) is cut entirely by the filter (beta 70):
    # nothing is KEPT, so rollout 1's samples have nothing to conflict with and keep label 20.
    task = ScriptedTask(4, num_experts=2, sigma=lambda e, t: -1.0 if (e == 0 and t == 3) else 1.0)
    cfg = METHODS["mega-dagger"].with_(updates_per_round=1, hidden=(8,), control="expert")
    ds = run_training(task, cfg, 2, seed=0).dataset
    assert ds.column("status").tolist() == [B, B, B, U, K, K, K, K]
    assert ds.column("action")[:, 0].tolist() == [10.0] * 4 + [20.0] * 4
    assert (ds.column("relabel") == Relabel.NONE).all()


@pytest.mark.parametrize("case", ["no_similar_pair", "disabled", "empty_store", "empty_new"])
def test_report_when_nothing_conflicts(case):
    # nothing groups: every new sample is in no group (-1) with omega NaN, nothing is replaced,
    # labels come back unchanged, and the summary says so
    new_obs = np.array([[1, 0], [1, 0.01]], np.float32)
    old_obs = np.array([[0, 1]], np.float32) if case != "disabled" else new_obs[:1]
    if case == "empty_store":
        old_obs = np.zeros((0, 2), np.float32)
    eps = 1.0 if case == "disabled" else 0.95
    n = old_obs.shape[0]
    if case == "empty_new":
        res = resolve_conflicts(np.zeros((0, 2)), [], [], np.zeros((0, 2)), old_obs, [0.0],
                                [0.0], [[9, 9]])
        assert res.report.new_group.shape == (0,) and res.report.num_groups == 0
        assert res.old_actions.tolist() == [[9, 9]] and res.new_actions.shape == (0, 2)
        return
    res = resolve_conflicts(new_obs, [1.0, 2.0], [1.0, 2.0], [[5, 0], [6, 0]], old_obs,
                            np.zeros(n), np.zeros(n), np.full((n, 2), 9.0), epsilon=eps)
    rep = res.report
    # labels come back as float32 copies whatever the input type (here int lists, float64)
    assert res.new_actions.dtype == np.float32 and res.old_actions.dtype == np.float32
    assert rep.new_group.tolist() == [-1, -1] and rep.new_group.dtype == np.int64
    assert np.isnan(rep.new_omega).all() and rep.new_omega.dtype == np.float32
    for arr in (rep.new_replaced, rep.new_winner_index, rep.old_replaced, rep.old_winner_index,
                rep.group_seed, rep.group_size, rep.group_winner_index):
        assert arr.shape == (0,) and arr.dtype == np.int64
    for arr in (rep.new_winner_is_new, rep.old_winner_is_new, rep.group_winner_is_new):
        assert arr.shape == (0,) and arr.dtype == bool
    assert rep.group_best_omega.shape == (0,) and rep.group_best_omega.dtype == np.float32
    assert rep.num_old_members == 0 and rep.num_groups == 0
    assert rep.summary() == {"groups": 0, "old_members": 0, "new_replaced": 0,
                             "old_replaced": 0, "mean_group_size": 0.0, "max_group_size": 0}
    assert res.new_actions[:, 0].tolist() == [5, 6] and (res.old_actions == 9).all()


def test_report_summary_counts():
    # the OPPOSITE case: one group {n0, o0, o1}, o0 wins: n0 and o1 replaced
    rep = one_group(OPPOSITE_NEW, OPPOSITE_OLD).report
    assert rep.summary() == {"groups": 1, "old_members": 2, "new_replaced": 1,
                             "old_replaced": 1, "mean_group_size": 3.0, "max_group_size": 3}
    assert rep.new_winner_index.tolist() == [0] and rep.new_winner_is_new.tolist() == [False]
    assert rep.old_replaced.tolist() == [1] and rep.old_winner_index.tolist() == [0]
    assert rep.group_winner_index.tolist() == [0] and rep.group_winner_is_new.tolist() == [False]
    assert rep.group_seed.tolist() == [0] and rep.group_size.tolist() == [3]
    assert rep.group_size.dtype == np.int64 and rep.group_best_omega.dtype == np.float32
    assert rep.group_seed.dtype == np.int64 and rep.group_winner_index.dtype == np.int64
    assert rep.new_omega.dtype == np.float32 and rep.new_group.dtype == np.int64


def test_ungrouped_new_samples_report_minus_one_and_nan():
    # n0 = (1, 0) groups with o0 = (1, 0.01); n1 = (0, 1) is similar to nothing
    res = resolve_conflicts(np.array([[1, 0], [0, 1]], np.float32), [0.0, 0.0], [0.0, 0.0],
                            [[1, 0], [2, 0]], np.array([[1, 0.01]], np.float32), [1.0], [0.0],
                            [[9, 0]])
    assert res.report.new_group.tolist() == [0, -1]
    assert res.report.new_omega[0] == 0.0 and np.isnan(res.report.new_omega[1])
    assert res.new_actions[:, 0].tolist() == [9, 2]


def test_epsilon_one_disables_even_for_identical_rows():
    # this float32 row's unit vector has a self-product of 1.0000001 > 1 after rounding:
    # epsilon >= 1 must disable the mechanism before any product is taken
    v = np.array([[0.3615950644016266, 1.3040000200271606, 0.9470809698104858,
                   -0.7037352323532104, -1.2654215097427368]], np.float32)
    res = resolve_conflicts(v, [1.0], [1.0], [[5, 0]], v, [0.0], [0.0], [[9, 0]], epsilon=1.0)
    assert res.report.num_groups == 0 and res.new_actions[0, 0] == 5


def test_cosine_uses_unit_rows_whatever_the_norm():
    # unit_rows divides by the norm: (3,4) -> (0.6,0.8); (0.3,0.4) -> (0.6,0.8); zero stays zero
    u = unit_rows(np.array([[3, 4], [0.3, 0.4], [0, 0]]))
    np.testing.assert_allclose(u, [[0.6, 0.8], [0.6, 0.8], [0, 0]], rtol=1e-6)
    # n0 = (3, 4); o0 = (40, 30): cos = 240/250 = 0.96 > 0.95 similar; o1 = (0, 0.5): cos 0.8 no
    res = resolve_conflicts(np.array([[3, 4]], np.float32), [0.0], [0.0], [[5, 0]],
                            np.array([[40, 30], [0, 0.5]], np.float32), [1.0, 1.0], [1.0, 1.0],
                            [[7, 0], [8, 0]])
    assert res.report.group_size.tolist() == [2] and res.report.num_old_members == 1
    assert res.new_actions[0, 0] == 7 and res.old_actions[:, 0].tolist() == [7, 8]


def test_labels_are_copies_and_blocks_do_not_change_results():
    # 6 stored rows in blocks of 2 (full blocks, the reused buffer) and of 4 (a partial last
    # block): the same groups and labels as one block; the caller's arrays are not modified
    new_obs = np.array([[1, 0], [0, 1]], np.float32)
    old_obs = np.array([[1, 0.01], [0.01, 1], [1, 0.02], [0.02, 1], [1, 0.03], [-1, 0]],
                       np.float32)
    new_a = np.array([[1, 0], [2, 0]], np.float32)
    old_a = np.arange(12, dtype=np.float32).reshape(6, 2)
    args = (new_obs, np.zeros(2), np.zeros(2), new_a, old_obs, np.arange(6.0), np.zeros(6), old_a)
    ref = resolve_conflicts(*args, block_size=100, screen_dim=0)
    # group of n0: {n0, o0, o2, o4}, sigma 0, 0, 2, 4 -> o4 (label row 4: [8, 9]) wins;
    # group of n1: {n1, o1, o3}, sigma 0, 1, 3 -> o3 ([6, 7]) wins; o5 = (-1, 0) in no group
    assert ref.new_actions.tolist() == [[8, 9], [6, 7]]
    assert ref.old_actions[:, 0].tolist() == [8, 6, 8, 6, 8, 10]
    assert ref.report.screened_rows == 0
    for bs in (2, 4):
        r = resolve_conflicts(*args, block_size=bs, screen_dim=0)
        np.testing.assert_array_equal(r.new_actions, ref.new_actions)
        np.testing.assert_array_equal(r.old_actions, ref.old_actions)
        assert r.report.screened_rows == 0
    assert new_a.tolist() == [[1, 0], [2, 0]] and old_a[:, 0].tolist() == [0, 2, 4, 6, 8, 10]


def _at(deg: float) -> list[float]:
    return [float(np.cos(np.radians(deg))), float(np.sin(np.radians(deg)))]


def test_a_seed_stays_in_its_own_group():
    # n_a at 0 deg, n_b at 20 deg; o1 at -12 deg, o2 at 11 deg; epsilon = cos 15 deg.
    # o2 is nearer n_b (9 deg) than n_a (11 deg) -> attached to n_b; o1 -> n_a (n_b is 32 deg
    # away). n_a is a seed (o1 attached), so it stays in its group although its most similar
    # stored sample is o2: groups {n_a, o1} and {n_b, o2}.
    # sigma: n_a 5, n_b 0, o1 0, o2 1 -> n_a's label (1) goes to o1; o2's label (22) to n_b.
    new_obs = np.array([_at(0), _at(20)], np.float32)
    old_obs = np.array([_at(-12), _at(11)], np.float32)
    res = resolve_conflicts(new_obs, [5.0, 0.0], [0.0, 0.0], [[1, 0], [2, 0]], old_obs,
                            [0.0, 1.0], [0.0, 0.0], [[11, 0], [22, 0]],
                            epsilon=float(np.cos(np.radians(15))))
    assert res.report.new_group.tolist() == [0, 1]
    assert res.new_actions[:, 0].tolist() == [1, 22] and res.old_actions[:, 0].tolist() == [1, 22]


@pytest.mark.parametrize("block_size", [16384, 1])
def test_an_orphan_joins_the_group_of_its_most_similar_stored_sample(block_size):
    # n0 at 0, n1 at 10, n2 at -10 deg; o0 at -8 (-> n2, 2 deg), o1 at 7 (-> n1, 3 deg),
    # o2 at -12 (-> n2, 2 deg; 12 deg from n0: not similar to it); epsilon = cos 9 deg.
    # n0 is similar to o0 (8 deg) and o1 (7 deg), both attached elsewhere: an orphan, joining
    # the group of o1 (its most similar, the middle one of the stored matches), i.e. n1's.
    new_obs = np.array([_at(0), _at(10), _at(-10)], np.float32)
    old_obs = np.array([_at(-8), _at(7), _at(-12)], np.float32)
    res = resolve_conflicts(new_obs, [9.0, 0.0, 0.0], [0.0] * 3, [[1, 0], [2, 0], [3, 0]],
                            old_obs, [0.0] * 3, [0.0] * 3, [[11, 0], [22, 0], [33, 0]],
                            epsilon=float(np.cos(np.radians(9))), block_size=block_size)
    assert res.report.new_group.tolist() == [1, 1, 2]
    # group of n1 {n1, o1, n0}: n0 (sigma 9) wins; group of n2 {n2, o0, o2}: tie -> stored o0
    assert res.new_actions[:, 0].tolist() == [1, 1, 11]
    assert res.old_actions[:, 0].tolist() == [11, 1, 11]
