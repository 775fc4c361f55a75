"""The authors' counting (``evaluate(counting="authors")``) against ours, on hand-made cases.

The authors' scripts: overtakes do not end an episode (an episode that overtook and then hit a wall
counts as an overtake *and* a wall collision), any contact ends the episode but only ego–wall
contacts count as collisions, and the collision rate is clipped to ``1 - overtake rate``.
"""

from __future__ import annotations

import numpy as np
import pytest

from megadagger.scenarios import ExpertController, OvertakingScenario, evaluate, make_expert
from megadagger.scenarios.evaluate import count_outcomes
from megadagger.scenarios.overtaking import (
    COLLISION_OPPONENT,
    COLLISION_WALL,
    OVERTAKE,
    RUNNING,
    TIMEOUT,
    ScenarioParams,
)
from megadagger.tracks import load_track

START = 20  # lane-0 waypoint on the first straight of twin-straights


@pytest.fixture(scope="module")
def track():
    return load_track("twin-straights")


def _scenario(track, end_on_overtake: bool) -> OvertakingScenario:
    sc = OvertakingScenario(track, 1, ScenarioParams(end_on_overtake=end_on_overtake), seed=0)
    sc.reset(np.array([START]))
    return sc


def _teleport_ego(sc: OvertakingScenario, track, ds: float) -> None:
    """Put the ego on lane 0, ``ds`` m along the lane from the opponent's spawn point."""
    p = track.start_pose(0, track.lane(0).s[START] + 2.0 + ds)
    poses = sc.world.state[:, :, [0, 1, 4]].copy()
    poses[0, 0] = p
    sc.world.reset(poses)


def test_overtake_then_wall_continues_under_authors_and_ends_under_ours(track) -> None:
    ours, theirs = _scenario(track, True), _scenario(track, False)
    for sc in (ours, theirs):
        _teleport_ego(sc, track, 3.0)  # 3 m ahead of the opponent: an overtake at step 1
    assert ours.step(np.zeros((1, 2))).outcome[0] == OVERTAKE and ours.end_step[0] == 1
    out = theirs.step(np.zeros((1, 2)))
    assert out.outcome[0] == RUNNING and theirs.overtake_step[0] == 1
    for _ in range(400):  # full left lock into the wall
        out = theirs.step(np.array([[0.4189, 3.0]]))
        if out.done[0]:
            break
    assert out.outcome[0] == COLLISION_WALL and theirs.overtake_step[0] == 1
    assert ours.overtake_step[0] == 1


def test_opponent_contact_ends_both_but_counts_only_in_ours(track) -> None:
    for end in (True, False):
        sc = _scenario(track, end)
        _teleport_ego(sc, track, -0.4)  # 0.4 m behind the opponent's centre: the bodies overlap
        assert sc.step(np.zeros((1, 2))).outcome[0] == COLLISION_OPPONENT
    outcome, overtaken = np.array([COLLISION_OPPONENT]), np.array([False])
    assert count_outcomes(outcome, overtaken, "ours")["collision"] == 1
    assert count_outcomes(outcome, overtaken, "authors")["collision"] == 0


def test_count_outcomes_by_hand() -> None:
    # 10 episodes: 4 overtook then hit a wall, 3 overtook and ran out of time, 2 hit a wall
    # without overtaking, 1 ended on contact with the opponent
    outcome = np.array([COLLISION_WALL] * 4 + [TIMEOUT] * 3 + [COLLISION_WALL] * 2 + [COLLISION_OPPONENT])
    overtaken = np.array([True] * 7 + [False] * 3)
    authors = count_outcomes(outcome, overtaken, "authors")
    assert authors["overtake"] == 7 and authors["collision_wall"] == 6  # raw: 0.7 + 0.6 > 1
    assert authors["collision"] == 3  # clipped to 10 - 7; the opponent contact never counts
    assert authors["collision_opponent"] == 1
    # without clipping at work: 2 overtakes, 3 wall hits, 5 contacts with the opponent
    outcome2 = np.array([OVERTAKE] * 2 + [COLLISION_WALL] * 3 + [COLLISION_OPPONENT] * 5)
    a2 = count_outcomes(outcome2, np.array([True] * 2 + [False] * 8), "authors")
    assert (a2["overtake"], a2["collision"]) == (2, 3)
    o2 = count_outcomes(outcome2, np.array([True] * 2 + [False] * 8), "ours")
    assert (o2["overtake"], o2["collision"]) == (2, 8)
    with pytest.raises(ValueError, match="counting"):
        count_outcomes(outcome2, outcome2 > 0, "theirs")


def test_evaluate_both_countings_on_the_same_episodes(track) -> None:
    ex = ExpertController(make_expert(track, 0.5, 5392))
    ours = evaluate(ex, track, 24, seed=3)
    theirs = evaluate(ex, track, 24, seed=3, counting="authors")
    # the episodes are identical up to the first overtake, so the same ones overtake
    np.testing.assert_array_equal(ours.overtaken, theirs.overtaken)
    assert theirs.rates["overtake"] == ours.rates["overtake"]
    n, o = 24, theirs.counts["overtake"]
    assert theirs.counts["collision"] == min(theirs.counts["collision_wall"], n - o)
    assert theirs.rates["overtake"] + theirs.rates["collision"] <= 1.0
    assert theirs.to_json()["counting"] == "authors" and ours.to_json()["counting"] == "ours"
    with pytest.raises(ValueError, match="end_on_overtake"):
        evaluate(ex, track, 24, seed=3, counting="authors", scenario=OvertakingScenario(track, 24))
