"""Evaluation harness (paired start lists, rates, Wilson intervals), CBF scores and the task."""

from __future__ import annotations

import numpy as np
import pytest

from megadagger.scenarios import (
    CBFParams,
    ExpertController,
    barrier,
    cbf_condition,
    evaluate,
    make_expert,
    start_points,
    transition_safety,
    wilson_interval,
)
from megadagger.scenarios.task import RacingTask
from megadagger.tracks import load_track


@pytest.fixture(scope="module")
def track():
    return load_track("twin-straights")


def test_start_lists_are_paired_and_seeded(track):
    a = start_points(track, 50, seed=0)
    np.testing.assert_array_equal(a, start_points(track, 50, seed=0))
    assert not np.array_equal(a, start_points(track, 50, seed=1))
    np.testing.assert_array_equal(start_points(track, 20, seed=0), a[:20])  # prefix-stable
    assert a.min() >= 0 and a.max() < len(track.lane(0))
    # two different policies on the same arguments face the same starts
    r0 = evaluate(ExpertController(make_expert(track, 0.0)), track, n=6, seed=3)
    r1 = evaluate(ExpertController(make_expert(track, 0.5, seed=6313)), track, n=6, seed=3)
    np.testing.assert_array_equal(r0.start_index, r1.start_index)
    np.testing.assert_array_equal(r0.start_index, start_points(track, 6, 3))


def test_wilson_interval_hand_values():
    lo, hi = wilson_interval(50, 100)
    assert lo == pytest.approx(0.40383, abs=1e-5) and hi == pytest.approx(0.59617, abs=1e-5)
    lo, hi = wilson_interval(0, 100)
    assert lo == pytest.approx(0.0, abs=1e-12) and hi == pytest.approx(0.036994, abs=1e-6)
    lo, hi = wilson_interval(100, 100)
    assert lo == pytest.approx(1 - 0.036994, abs=1e-6) and hi == pytest.approx(1.0)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_evaluate_rates_counts_and_repeatability(track):
    ctl = ExpertController(make_expert(track, 0.5, seed=5392))
    r = evaluate(ctl, track, n=12, seed=0)
    r2 = evaluate(ExpertController(make_expert(track, 0.5, seed=5392)), track, n=12, seed=0)
    np.testing.assert_array_equal(r.outcomes, r2.outcomes)  # deterministic
    names = ("overtake", "collision_wall", "collision_opponent", "timeout")
    assert sum(r.counts[k] for k in names) == 12
    assert r.counts["collision"] == r.counts["collision_wall"] + r.counts["collision_opponent"]
    for k, v in r.counts.items():
        assert r.rates[k] == v / 12
        assert r.ci[k] == wilson_interval(v, 12)
    assert len(r.collision_kind) == r.counts["collision"] == len(r.collision_xy)
    j = r.to_json()
    for key in ("overtake_rate", "collision_rate", "collision_wall_rate",
                "collision_opponent_rate", "timeout_rate", "n"):
        assert key in j
    assert j["n"] == 12
    with pytest.raises(ValueError, match="n must be"):
        evaluate(ctl, track, n=0)


def test_perfect_expert_overtakes_on_twin_straights(track):
    # measured: 100/100 overtakes at seed 0 (docs/experts.md); a regression guard on 20
    r = evaluate(ExpertController(make_expert(track, 0.0)), track, n=20, seed=0)
    assert r.counts["overtake"] == 20
    assert 2.0 < r.mean_time_to_overtake_s < 4.0
    # P(U) = 1: every episode is undesired; the aggressive overtake with steering reversed once the
    # opponent is beside the car crashes in a large share of them (8 of 20 measured)
    r1 = evaluate(ExpertController(make_expert(track, 1.0)), track, n=20, seed=0)
    assert 5 <= r1.counts["collision"] <= 15


def test_undesired_episodes_are_the_drawn_ones(track):
    ex = make_expert(track, 0.5, seed=5392)
    r = evaluate(ExpertController(ex), track, n=30, seed=0)
    from megadagger.scenarios.evaluate import episode_ids

    und = ex.undesired_draws(episode_ids(30, 0))
    # on twin-straights every desired episode overtakes; the collisions are undesired episodes
    assert und.sum() == 13  # the P(U) draw for these 30 episode ids
    assert (r.outcomes[~und] == "overtake").all()
    crashed = np.isin(r.outcomes, ["collision_wall", "collision_opponent"])
    assert crashed.any() and und[crashed].all()


# ------------------------------------------------------------------------ CBF
def test_barrier_and_cbf_condition_hand_values():
    assert barrier(1.0, 0.42) == pytest.approx(1.0 - 0.1764)
    assert barrier(0.42, 0.42) == pytest.approx(0.0)
    # sigma = h_next - (1 - gamma) h_now, gamma = 0.9
    assert cbf_condition(0.8236, 0.5, 0.9) == pytest.approx(0.5 - 0.1 * 0.8236)
    p = CBFParams()
    # wall: 1.0 -> 0.9 m; opponent: 2.0 -> 0.7 m (alpha 0.65): the opponent term is smaller
    s = transition_safety(np.array([1.0]), np.array([0.9]), np.array([2.0]), np.array([0.7]), p)
    s_opp = (0.49 - 0.4225) - 0.1 * (4.0 - 0.4225)
    assert s[0] == pytest.approx(s_opp)
    with pytest.raises(ValueError, match="gamma"):
        CBFParams(gamma=0.0)


# ------------------------------------------------------------------------ task
def test_racing_task_expert_action_is_side_effect_free(track):
    task = RacingTask(track, p_undesired=0.5)
    assert task.num_experts == 5 and task.obs_dim == 108
    obs = task.reset(seed=7, expert=1)
    a1 = task.expert_action()
    a2 = task.expert_action()
    np.testing.assert_array_equal(a1, a2)
    res = task.step(np.array([0.0, 0.0]), expert_in_control=False)  # the novice drives
    assert res.obs.shape == obs.shape and not res.done
    # progress is the ego's speed after the step; the pose extra (declared) is the ego's
    ego = task.scenario.world.state[0, 0]
    assert task.extras == {"pose": (3,)} and set(res.extras) == {"pose"}
    assert res.progress == ego[3] and res.extras["pose"].tolist() == [ego[0], ego[1], ego[4]]
    # asking the expert (any number of times) changes nothing that follows
    def drive(extra_asks: int) -> list[np.ndarray]:
        task.reset(seed=7, expert=1)
        seen = []
        for _ in range(15):
            for _ in range(extra_asks):
                task.expert_action()
            r = task.step(task.expert_action(), expert_in_control=True)
            seen.append(np.r_[r.obs, r.safety, r.progress])
        return seen

    np.testing.assert_array_equal(drive(0), drive(3))
    # determinism given the seed
    o1 = task.reset(seed=7, expert=1)
    o2 = task.reset(seed=7, expert=1)
    np.testing.assert_array_equal(o1, o2)
    with pytest.raises(ValueError, match="expert must be"):
        task.reset(seed=0, expert=5)


def test_perfect_expert_on_the_papers_general1():
    from tests.conftest import shared_path

    tr = load_track(shared_path("tracks", "General1"))
    r = evaluate(ExpertController(make_expert(tr, 0.0)), tr, n=20, seed=0)
    # measured on the first 20 starts of seed 0: 17 overtakes, 2 wall, 1 opponent contact
    # (docs/experts.md: lane 1 close to the wall, lanes converging near s = 16 m)
    assert r.counts["overtake"] >= 15
    assert r.counts["timeout"] == 0
