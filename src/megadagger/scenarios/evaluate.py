"""Evaluation harness: outcome rates with 95% Wilson intervals on a fixed, paired start list.

``evaluate(controller, track, n=100, seed=0)`` runs ``n`` overtaking episodes in one batch. The
start points are a function of ``(track, n, seed)`` only (:func:`start_points`), so every policy and
checkpoint evaluated with the same arguments faces the same starts (paired comparisons). Episode
``i`` of the list has episode id ``seed * 1_000_003 + i`` for per-episode randomness (an imperfect
expert's draws), so those are paired too.

Two ways of counting (``counting``):

* ``"ours"`` (default, the paper's text): an episode ends at its first overtake, contact with the
  opponent or with a wall, or at the time limit; ``collision`` = wall + opponent contacts, and the
  rates of the four outcomes sum to 1.
* ``"authors"`` (the authors' evaluation scripts): overtakes do not end the episode and an episode
  counts as an overtake if the overtake condition held at any step before it ended; any contact
  still ends the episode (their loop sets ``done`` on every collision flag), but only ego–wall
  contacts count as collisions; finally the collision rate is clipped so that overtake + collision
  <= 1 (``collision = min(wall, 1 - overtake)``). Their 2-decimal rounding is not applied.
  ``collision_wall`` and ``collision_opponent`` keep the raw (unclipped) counts of how episodes ended.

The authors' evaluation differed in three more ways, each a switch (:data:`AUTHORS_RULES` turns
on the first two with ``counting="authors"``; docs/experiments.md cites their code):

* ``params`` with ``overtake_rule="opponent_lidar"`` and ``collision_model="ittc"``
  (:mod:`megadagger.scenarios.overtaking`);
* ``opponent_slow_episodes=k``: the opponent of the first ``k`` episodes of the list drives at
  ``opponent_slow_factor`` (0.8) × its speed (their planner's slowdown counter was not reset
  between episodes, so the first 9 met a 0.56× opponent instead of 0.70×);
* ``starts="authors"``: the start list is their draw, ``numpy.random.default_rng(0)`` over lane 0's
  waypoints, the same for every seed (:func:`authors_start_points`).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from megadagger.scenarios.overtaking import OUTCOMES, OvertakingScenario, ScenarioParams

__all__ = ["AUTHORS_RULES", "COUNTINGS", "EvaluationResult", "authors_planner_episodes",
           "authors_start_points", "count_outcomes", "evaluate", "start_points", "wilson_interval"]

COUNTINGS = ("ours", "authors")
START_LISTS = ("ours", "authors")
PLANNER_STATES = ("reset", "authors")
#: the authors' evaluation rules, as ``evaluate`` keyword arguments and ``ScenarioParams`` changes
#: (``"params"``). Their start list is left out: any fixed list pairs the comparisons, and ours
#: differs per seed, so Table III's trials and held-out checkpoint picks stay independent.
AUTHORS_RULES: dict = {"counting": "authors", "opponent_slow_episodes": 9,
                       "params": {"overtake_rule": "opponent_lidar", "collision_model": "ittc"}}


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (95% by default)."""
    if n <= 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def start_points(track, n: int, seed: int = 0) -> np.ndarray:
    """(n,) lane-0 waypoint indices, uniform, from ``seed`` only."""
    rng = np.random.default_rng([seed, 7919])
    return rng.integers(0, len(track.lane(0).xy), size=n)


def authors_start_points(track, n: int, num_rows: int | None = None) -> np.ndarray:
    """(n,) lane-0 waypoint indices as the authors' evaluation drew them: one ``default_rng(0)``
    stream, the same list for every policy, checkpoint and trial; per episode one uniform row of
    the lane file, then six draws for a start-pose noise that they scaled by 0.

    ``num_rows``: rows of their lane file; default one more than lane 0's points, as in the
    paper's maps, whose last row repeats the first (we drop it; that row is waypoint 0 here).
    With it the list has the 91 distinct starts on Map 1 (93 on Map 2) that their script drew.
    """
    m = len(track.lane(0).xy)
    rows = m + 1 if num_rows is None else int(num_rows)
    rng = np.random.default_rng(0)
    out = np.empty(n, dtype=np.int64)
    for i in range(n):
        out[i] = rng.integers(0, rows, size=1)[0] % m
        rng.random(6)
    return out


def authors_planner_episodes(track, starts: np.ndarray, slowdown_buffer: int = 10,
                             avoid_buffer: int = 15, spawn_rows: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """The episodes of a start list whose opponent, in the authors' evaluation, follows lane 1 and
    whose opponent is slowed, from their opponent planner's state carried across episodes.

    Their evaluation builds one lane-switching planner for the opponent and plans once per
    episode. An episode whose opponent spawns across the lap seam from the ego (ego waypoint
    ``i`` with ``i + spawn_rows`` past lane 0's end: its arclength is then behind the ego's) finds
    lane 0 blocked, switches to lane 1 and restarts its slowdown counter; lane 1 is kept until
    ``avoid_buffer`` (15) episodes have passed, and episodes are slowed while the counter, raised
    once per episode, is below ``slowdown_buffer`` (their configuration's: 10, 5 on Map 2,
    :data:`AUTHORS_SLOWDOWN_BUFFER`). The counter is at 1 when the first episode checks it. docs/experiments.md cites
    their code.

    Returns:
        ``(lane1, slowed)``: sorted episode indices (int64 arrays).
    """
    m = len(track.lane(0).xy)
    lane1: list[int] = []
    slowed: list[int] = []
    counter, lane1_until = 1, -1
    for e, st in enumerate(np.asarray(starts, dtype=np.int64)):
        if int(st) + spawn_rows >= m:  # the seam: lane 0 is blocked, lane 1 free
            if e > lane1_until:  # a lane change restarts the slowdown
                counter = 0
            lane1_until = e + avoid_buffer - 1
        if e <= lane1_until:
            lane1.append(e)
        if counter < slowdown_buffer:
            slowed.append(e)
        counter += 1
    return np.array(lane1, dtype=np.int64), np.array(slowed, dtype=np.int64)


def episode_ids(n: int, seed: int = 0) -> np.ndarray:
    return seed * 1_000_003 + np.arange(n, dtype=np.int64)


@dataclass
class EvaluationResult:
    """Outcome counts and rates of ``n`` episodes.

    ``rates``/``ci`` are keyed by outcome name (see ``OUTCOMES``) and ``collision`` (wall or
    opponent; under ``counting="authors"`` wall only, clipped). ``collision_xy`` (K, 2) and
    ``collision_kind`` (K,) say where the ego crashed (every contact that ended an episode).
    ``overtaken`` (n,) bool: the overtake condition held at some step of the episode.
    """

    n: int
    counts: dict[str, int]
    rates: dict[str, float]
    ci: dict[str, tuple[float, float]]
    mean_progress_m: float
    mean_time_to_overtake_s: float
    outcomes: np.ndarray = field(repr=False)
    collision_xy: np.ndarray = field(repr=False)
    collision_kind: list[str] = field(repr=False)
    start_index: np.ndarray = field(repr=False)
    counting: str = "ours"
    overtaken: np.ndarray | None = field(default=None, repr=False)

    def to_json(self) -> dict:
        d = {f"{k}_rate": v for k, v in self.rates.items()}
        d["counting"] = self.counting
        d.update({f"{k}_ci95": list(v) for k, v in self.ci.items()})
        d.update({"n": self.n, "counts": self.counts, "mean_progress_m": self.mean_progress_m,
                  "mean_time_to_overtake_s": self.mean_time_to_overtake_s,
                  "collisions": [{"x": float(x), "y": float(y), "kind": k}
                                 for (x, y), k in zip(self.collision_xy, self.collision_kind, strict=True)]})
        return d

    def summary(self) -> dict:
        return {k: v for k, v in asdict(self).items() if k not in ("outcomes", "collision_xy", "collision_kind", "start_index", "overtaken")}


def count_outcomes(outcome: np.ndarray, overtaken: np.ndarray, counting: str = "ours") -> dict[str, int]:
    """Episode counts from how each episode ended and whether it ever overtook.

    Args:
        outcome: (n,) int, the index into ``OUTCOMES`` of the event that ended each episode.
        overtaken: (n,) bool, the overtake condition held at some step of the episode.
        counting: ``"ours"`` or ``"authors"`` (module docs).

    Returns:
        counts of ``overtake``, ``collision_wall``, ``collision_opponent``, ``timeout`` (how the
        episodes ended; under ``"authors"`` ``overtake`` counts every episode that overtook) and
        ``collision`` (ours: wall + opponent; authors: ``min(wall, n - overtake)``).
    """
    outcome = np.asarray(outcome)
    n = int(outcome.size)
    counts = {name: int((outcome == i).sum()) for i, name in enumerate(OUTCOMES)}
    if counting == "ours":
        counts["collision"] = counts["collision_wall"] + counts["collision_opponent"]
    elif counting == "authors":
        counts["overtake"] = int(np.asarray(overtaken, dtype=bool).sum())
        counts["collision"] = min(counts["collision_wall"], n - counts["overtake"])
    else:
        raise ValueError(f"counting must be one of {list(COUNTINGS)}, got {counting!r}")
    return counts


#: ``slowdown_buffer`` of the authors' lane-switcher configuration per known track (their
#: ``configs/<map>/lane_switcher_config.yaml``; 10 elsewhere). Their evaluation's opponent planner
#: reads it; our experts keep 10 on map0 (docs/experts.md).
AUTHORS_SLOWDOWN_BUFFER = {"map0": 5}


def _slowdown_buffer(track) -> int:
    from megadagger.tracks.settings import known_track

    kt = known_track(track)
    return AUTHORS_SLOWDOWN_BUFFER.get(kt.name, 10) if kt is not None else 10


def _episode_set(name: str, value, n: int) -> np.ndarray:
    """Episode indices from a count (the first k of ``n``) or a list of indices in ``[0, n)``."""
    if isinstance(value, numbers.Integral) or (isinstance(value, float) and value == int(value)):
        k = int(value)
        if k < 0:
            raise ValueError(f"{name} must be a whole number >= 0 or a list of episodes, got {value!r}")
        return np.arange(min(k, n))
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence | np.ndarray):
        raise ValueError(f"{name} must be a whole number >= 0 or a list of episodes, got {value!r}")
    idx = np.asarray(value)
    if idx.size and (not np.issubdtype(idx.dtype, np.integer) or idx.ndim != 1 or idx.min() < 0
                     or idx.max() >= n):
        raise ValueError(f"{name}: episode indices must be whole numbers in [0, {n}), got {list(value)!r}")
    return np.unique(idx.astype(np.int64))


def evaluate(controller, track, n: int = 100, seed: int = 0, params: ScenarioParams | None = None,
             scenario: OvertakingScenario | None = None, counting: str = "ours", *,
             opponent_slow_episodes: int | Sequence[int] = 0, opponent_slow_factor: float = 0.8,
             starts: str = "ours", opponent_lane1_episodes: Sequence[int] = (),
             planner_state: str = "reset") -> EvaluationResult:
    """Run ``n`` paired episodes with ``controller`` driving the ego; see the module docs.

    ``counting``: ``"ours"`` or ``"authors"`` (module docs). Under ``"authors"`` the scenario runs
    with ``end_on_overtake=False``; a given ``scenario`` must then have been built that way.
    ``opponent_slow_episodes``, ``opponent_slow_factor``, ``starts``: the authors' evaluation
    rules (module docs); the defaults are the paper's text. ``opponent_slow_episodes`` is a count
    (the first k episodes) or a list of episode indices. ``opponent_lane1_episodes``: episode
    indices whose opponent follows lane 1 instead of lane 0 (a diagnostic of the authors' planner
    state, docs/experiments.md; default none). ``planner_state="authors"`` sets both lists from
    the start list as their evaluation's opponent planner did (:func:`authors_planner_episodes`),
    in place of ``opponent_slow_episodes`` and ``opponent_lane1_episodes``; ``"reset"`` (default)
    leaves them as given.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if counting not in COUNTINGS:
        raise ValueError(f"counting must be one of {list(COUNTINGS)}, got {counting!r}")
    if starts not in START_LISTS:
        raise ValueError(f"starts must be one of {list(START_LISTS)}, got {starts!r}")
    slow = _episode_set("opponent_slow_episodes", opponent_slow_episodes, n)
    lane1 = _episode_set("opponent_lane1_episodes", opponent_lane1_episodes, n)
    if not (math.isfinite(opponent_slow_factor) and opponent_slow_factor >= 0):
        raise ValueError(f"opponent_slow_factor must be a finite number >= 0, got {opponent_slow_factor!r}")
    if counting == "authors":
        if scenario is not None and scenario.params.end_on_overtake:
            raise ValueError("evaluate(counting='authors') needs a scenario with end_on_overtake=False")
        params = replace(params or ScenarioParams(), end_on_overtake=False) if scenario is None else scenario.params
    if scenario is not None and params is not None and scenario.params != params:
        raise ValueError("evaluate: `params` differ from the given scenario's; pass one or the other")
    sc = scenario if scenario is not None and scenario.num_envs == n else OvertakingScenario(
        track, n, params, seed=seed)
    wanted = getattr(controller, "obs_spec", None)
    if wanted is not None and wanted != sc.params.observation:
        raise ValueError(f"evaluate: {getattr(controller, 'name', 'the controller')} was trained on "
                         f"observation {wanted.to_json()}, the scenario gives "
                         f"{sc.params.observation.to_json()}; pass params with "
                         "observation=controller.obs_spec")
    start_idx = start_points(track, n, seed) if starts == "ours" else authors_start_points(track, n)
    if planner_state not in PLANNER_STATES:
        raise ValueError(f"planner_state must be one of {list(PLANNER_STATES)}, got {planner_state!r}")
    if planner_state == "authors":
        lane1, slow = authors_planner_episodes(track, start_idx, _slowdown_buffer(track))
    opp_scale = None
    if slow.size:
        opp_scale = np.full(n, sc.params.opponent_speed_scale)
        opp_scale[slow] *= opponent_slow_factor
    opp_lane = None
    if lane1.size:
        opp_lane = np.zeros(n, dtype=np.int64)
        opp_lane[lane1] = 1
    sc.world.seed(seed)
    sc.reset(start_idx, opponent_speed_scale=opp_scale, opponent_lane=opp_lane)
    controller.reset(episode_ids(n, seed))
    for _ in range(sc.params.max_steps):
        if sc.done.all():
            break
        sc.step(controller(sc))
    outcome = sc.outcome.copy()
    names = np.array(OUTCOMES)
    overtaken = sc.overtake_step >= 0
    counts = count_outcomes(outcome, overtaken, counting)
    rates = {k: v / n for k, v in counts.items()}
    ci = {k: wilson_interval(v, n) for k, v in counts.items()}
    over = overtaken
    t_step = np.where(over, sc.overtake_step, 0)
    t_over = float(np.mean(t_step[over]) * sc.params.dt) if over.any() else float("nan")
    coll = (outcome == 1) | (outcome == 2)
    return EvaluationResult(
        n=n, counts=counts, rates=rates, ci=ci, mean_progress_m=float(np.mean(sc.ego_progress())),
        mean_time_to_overtake_s=t_over, outcomes=names[outcome], collision_xy=sc.end_pose[coll, :2].copy(),
        collision_kind=list(names[outcome[coll]]), start_index=start_idx, counting=counting,
        overtaken=overtaken,
    )
