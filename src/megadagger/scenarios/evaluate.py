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
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from megadagger.scenarios.overtaking import OUTCOMES, OvertakingScenario, ScenarioParams

__all__ = ["AUTHORS_RULES", "COUNTINGS", "EvaluationResult", "authors_start_points", "count_outcomes",
           "evaluate", "start_points", "wilson_interval"]

COUNTINGS = ("ours", "authors")
START_LISTS = ("ours", "authors")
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


def evaluate(controller, track, n: int = 100, seed: int = 0, params: ScenarioParams | None = None,
             scenario: OvertakingScenario | None = None, counting: str = "ours", *,
             opponent_slow_episodes: int = 0, opponent_slow_factor: float = 0.8,
             starts: str = "ours") -> EvaluationResult:
    """Run ``n`` paired episodes with ``controller`` driving the ego; see the module docs.

    ``counting``: ``"ours"`` or ``"authors"`` (module docs). Under ``"authors"`` the scenario runs
    with ``end_on_overtake=False``; a given ``scenario`` must then have been built that way.
    ``opponent_slow_episodes``, ``opponent_slow_factor``, ``starts``: the authors' evaluation
    rules (module docs); the defaults are the paper's text.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if counting not in COUNTINGS:
        raise ValueError(f"counting must be one of {list(COUNTINGS)}, got {counting!r}")
    if starts not in START_LISTS:
        raise ValueError(f"starts must be one of {list(START_LISTS)}, got {starts!r}")
    if int(opponent_slow_episodes) != opponent_slow_episodes or opponent_slow_episodes < 0:
        raise ValueError(f"opponent_slow_episodes must be a whole number >= 0, got {opponent_slow_episodes!r}")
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
    opp_scale = None
    if opponent_slow_episodes:
        opp_scale = np.full(n, sc.params.opponent_speed_scale)
        opp_scale[: int(opponent_slow_episodes)] *= opponent_slow_factor
    sc.world.seed(seed)
    sc.reset(start_idx, opponent_speed_scale=opp_scale)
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
