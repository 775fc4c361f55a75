"""The overtaking scenario as a single-agent Gymnasium environment: ``megadagger/Overtaking-v0``.

* :class:`OvertakingEnv` — one episode at a time (``gymnasium.make("megadagger/Overtaking-v0")``).
* :class:`OvertakingVectorEnv` — N episodes in one batched scenario (one numba call per step),
  next-step autoreset (``gymnasium.make_vec("megadagger/Overtaking-v0", num_envs=N)``).

Both run :class:`~megadagger.scenarios.overtaking.OvertakingScenario` unchanged: the ego is the
agent, the opponent drives with its own planner (pure pursuit on lane 0 at 0.7 × the lane speed).

**Observation** ``Box((B,), float32)``: the ego's LiDAR ranges (m) at the beams of
``params.observation`` (an :class:`~megadagger.car.ObservationSpec`; default 108 beams, every 10th
of 1080 over 4.7 rad, right to left, up to 30 m, 1 cm noise) — the vector the novice policies of
this project read, so a trained :class:`~megadagger.il.MLPPolicy` drives the env as it is. Bounds
``[-m, max_range + m]`` with ``m = max(1, 12.1·noise_std)`` (as ``megadagger/F110-v0``).

**Action** ``Box((2,), float32)``: ``[steering angle (rad), speed (m/s)]`` of the ego, in the car's
range ``[s_min, s_max] × [v_min, v_max]`` (default ±0.4189 rad, −5 … 20 m/s). Actions outside are
clipped to the box; a NaN or infinite action is a ``ValueError``.

**Reward** of a step: ``Δs − collision_penalty·[the ego crashed] + overtake_bonus·[first overtake]``
where ``Δs`` is the ego's advance (m) along the track's centerline (unwrapped Frenet s; negative
when it drives backwards), ``collision_penalty`` (default 10) is paid once, at the step the ego
touches a wall or the opponent, and ``overtake_bonus`` (default 10) at the first step the overtake
condition holds. Summed over an episode: the distance driven, −10 for a crash, +10 for an overtake.

**Episode end** follows the scenario's outcomes (``info["outcome"]``): ``overtake``,
``collision_wall`` and ``collision_opponent`` terminate; ``timeout`` (the scenario's time limit,
8 s = 800 steps) truncates. With ``end_on_overtake=False`` an overtake earns its bonus and the
episode goes on. Stepping an ended episode without ``reset()`` is a ``RuntimeError``.

**Episodes and seeds.** ``reset(seed=e)`` plays episode ``e`` exactly as
:class:`~megadagger.scenarios.task.RacingTask` ``.reset(e, expert)`` does: the start waypoint
(uniform over lane 0's), the LiDAR noise streams and the experts' P(U) draws are functions of
``e``. ``reset()`` without a seed draws ``e`` from the env's ``np_random``. The vector env's
``reset(seed=s)`` gives env ``i`` episode ``s + i`` (Gymnasium's convention), the same episode as
the single env with ``seed=s + i``; autoresets draw the next episode ids from its ``np_random``.
``options``: ``start_index`` (a lane-0 waypoint index instead of the drawn one),
``opponent_speed_scale`` (this episode's opponent speed scale) and ``expert`` (which expert
``info`` reports from this episode on); any other key is a ``ValueError``.

**info** (single env; the vector env gives the same keys as arrays over envs):

* ``expert_action`` (2,) float64: the chosen expert's command for the observation returned with
  this info (a lane switcher with imperfection P(U) = ``p_undesired``, planned every step whoever
  drives, its planner state advanced along the driven trajectory — what an interactive-learning
  library queries as the supervisor's label); absent with ``expert=None``;
* ``expert`` int, ``undesired`` bool (this episode is an undesired one of that expert),
  ``episode_id`` int (not ``episode``: Gymnasium's and SB3's episode statistics use that key),
  ``start_index`` int;
* after a step: ``sigma`` float, the CBF safety score σ of the transition
  (:func:`~megadagger.scenarios.safety.transition_safety`; < 0 unsafe), ``outcome`` (one of
  ``OUTCOMES`` at the step that ended the episode, else ``None``), ``progress_m`` (Δs), ``speed``
  (the ego's speed after the step, m/s: the paper's progress score).

Keyword arguments: ``track`` (a built-in name, a track directory or a :class:`Track`; default
the default built-in track), ``expert``, ``p_undesired``, ``expert_seeds``, ``params`` (a
:class:`ScenarioParams`), ``collision_penalty``, ``overtake_bonus``, and any
:class:`ScenarioParams` field by name (e.g. ``opponent_speed_scale=0.5``, ``time_limit=4.0``).
Another keyword is a ``ValueError`` naming it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from megadagger.experts import LaneSwitcher
from megadagger.experts.lane_switcher import DEFAULT_EXPERT_SEEDS
from megadagger.registration import OVERTAKING_ENV_ID
from megadagger.scenarios.controllers import make_expert
from megadagger.scenarios.overtaking import (
    COLLISION_OPPONENT,
    COLLISION_WALL,
    OUTCOMES,
    OVERTAKE,
    TIMEOUT,
    OvertakingScenario,
    ScenarioParams,
)
from megadagger.scenarios.task import EPISODE_SALT
from megadagger.sim.env import check_reset_options

__all__ = ["OVERTAKING_ENV_ID", "OvertakingEnv", "OvertakingVectorEnv"]
_NOISE_Z_MAX = 12.1  # bound of the simulator's normal draws (see megadagger.sim.env)
_RESET_OPTIONS = ("start_index", "opponent_speed_scale", "expert")
_KEYWORDS = ("track", "expert", "p_undesired", "expert_seeds", "params", "collision_penalty",
             "overtake_bonus")
_SCENARIO_FIELDS = tuple(f.name for f in dataclasses.fields(ScenarioParams))


def _resolve_track(track: Any):
    """A :class:`Track` from a built-in name, a track directory or a Track (default: the default
    built-in track)."""
    from megadagger.tracks import DEFAULT_TRACK, Track, load_track

    if track is None:
        track = DEFAULT_TRACK
    if isinstance(track, Track):
        return track
    if isinstance(track, str) or hasattr(track, "__fspath__"):
        return load_track(track)
    raise TypeError(f"track must be a built-in track name, a track directory or a Track; "
                    f"got {type(track).__name__}")


def _scenario_params(params: ScenarioParams | None, fields: dict[str, Any], env: str) -> ScenarioParams:
    """``params`` with the named :class:`ScenarioParams` fields replaced; an unknown keyword is a
    ``ValueError`` naming it."""
    bad = sorted(k for k in fields if k not in _SCENARIO_FIELDS)
    if bad:
        raise ValueError(f"unknown {env} keyword(s) {bad}; the env takes {list(_KEYWORDS)} and the "
                         f"ScenarioParams fields {list(_SCENARIO_FIELDS)}")
    if params is not None and not isinstance(params, ScenarioParams):
        raise TypeError(f"params must be a ScenarioParams, got {type(params).__name__}")
    p = params or ScenarioParams()
    return dataclasses.replace(p, **fields) if fields else p


def _finite_number(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return v


class _Episodes:
    """The state both envs share: a batched scenario, the experts and their planner state, the
    per-env episode ids, and the reward of each step. Arrays have a leading dim N."""

    def __init__(self, track: Any, num_envs: int, params: ScenarioParams, expert: int | None,
                 p_undesired: float | Sequence[float], expert_seeds: Sequence[int],
                 collision_penalty: float, overtake_bonus: float) -> None:
        self.track = _resolve_track(track)
        self.params = params
        self.num_envs = int(num_envs)
        self.scenario = OvertakingScenario(self.track, self.num_envs, params, seed=0)
        seeds = tuple(int(s) for s in expert_seeds)
        if not seeds:
            raise ValueError("expert_seeds must name at least one expert seed")
        pus = ((p_undesired,) * len(seeds) if np.isscalar(p_undesired) else tuple(p_undesired))
        if len(pus) != len(seeds):
            raise ValueError(f"p_undesired has {len(pus)} values for {len(seeds)} expert_seeds")
        angles = params.obs_angles
        self.experts: list[LaneSwitcher] = [
            make_expert(self.track, float(p), s, scan_angles=angles) for p, s in zip(pus, seeds, strict=True)]
        self.default_expert = self.check_expert(expert)
        self.collision_penalty = _finite_number("collision_penalty", collision_penalty)
        self.overtake_bonus = _finite_number("overtake_bonus", overtake_bonus)
        n = self.num_envs
        self.expert_of_env = np.full(n, -1 if expert is None else expert, dtype=np.int64)
        self.episode = np.zeros(n, dtype=np.int64)
        self.start_index = np.zeros(n, dtype=np.int64)
        self.undesired = np.zeros(n, dtype=bool)
        self.state = self.experts[0].initial_state(np.zeros(n, dtype=np.int64))
        self._planned: tuple[np.ndarray, Any] | None = None
        self._progress = np.zeros(n)
        self.was_reset = np.zeros(n, dtype=bool)
        m = max(1.0, _NOISE_Z_MAX * params.noise_std)
        r = params.observation.max_range
        self.observation_space = spaces.Box(-m, r + m, (params.observation.dim,), np.float32)
        vp = self.scenario.world.params
        self.action_space = spaces.Box(np.array([vp.s_min, vp.v_min], np.float32),
                                       np.array([vp.s_max, vp.v_max], np.float32), dtype=np.float32)

    def check_expert(self, expert: Any) -> int | None:
        if expert is None:
            return None
        if isinstance(expert, bool) or not isinstance(expert, int | np.integer) \
                or not 0 <= int(expert) < len(self.experts):
            raise ValueError(f"expert must be None or an index in [0, {len(self.experts)}), got {expert!r}")
        return int(expert)

    # ------------------------------------------------------------------ episodes
    def reset(self, envs: np.ndarray, episodes: np.ndarray, options: dict[str, Any] | None) -> None:
        """Start episode ids ``episodes`` (K,) in envs ``envs`` (K,)."""
        opts = check_reset_options(options, _RESET_OPTIONS)
        sc = self.scenario
        m = len(self.track.lane(0).xy)
        starts = np.empty(envs.size, dtype=np.int64)
        noise_seeds = []
        for j, e in enumerate(episodes):
            rng = np.random.default_rng([int(e), EPISODE_SALT])
            starts[j] = int(rng.integers(0, m))
            noise_seeds.append(int(rng.integers(0, 2**62)))
        if "start_index" in opts:
            starts[:] = _per_env(opts["start_index"], envs.size, "start_index", int)
            if (starts < 0).any() or (starts >= m).any():
                raise ValueError(f"options['start_index'] must be a lane-0 waypoint index in [0, {m}), "
                                 f"got {opts['start_index']!r}")
        scale = None
        if "opponent_speed_scale" in opts:
            scale = _per_env(opts["opponent_speed_scale"], envs.size, "opponent_speed_scale", float)
        if "expert" in opts:
            k = self.check_expert(opts["expert"])
            self.expert_of_env[envs] = -1 if k is None else k
        for i, ns in zip(envs, noise_seeds, strict=True):  # options checked: now change things
            sc.world.seed(ns, envs=np.array([i]))
        full = envs.size == self.num_envs and (envs == np.arange(self.num_envs)).all()
        sc.reset(starts, opponent_speed_scale=scale, envs=None if full else envs)
        self.episode[envs] = episodes
        self.start_index[envs] = starts
        for k in np.unique(self.expert_of_env[envs]):
            sel = envs[self.expert_of_env[envs] == k]
            init = self.experts[max(int(k), 0)].initial_state(self.episode[sel])
            self.state.assign(sel, init)
        self.undesired[envs] = self.state.undesired[envs] & (self.expert_of_env[envs] >= 0)
        self._progress[envs] = 0.0
        self.was_reset[envs] = True
        self._planned = None

    def expert_actions(self) -> tuple[np.ndarray, Any]:
        """(N, 2) every env's chosen expert's command now (NaN where none), and the next planner
        state; planned once per step (the plan changes nothing)."""
        if self._planned is None:
            cmd = np.full((self.num_envs, 2), np.nan)
            nxt = self.state.copy()
            view = self.scenario.view()
            for k in np.unique(self.expert_of_env):
                if k < 0:
                    continue
                sel = np.flatnonzero(self.expert_of_env == k)
                c, new = self.experts[int(k)].plan(view, self.state)
                cmd[sel] = c[sel]
                nxt.assign(sel, new.select(sel))
            self._planned = (cmd, nxt)
        return self._planned

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, Any]:
        """Step every env with the ego commands (N, 2) (clipped to the action box); returns
        (reward (N,), along-track advance Δs (N,) in m, the scenario's step outcome)."""
        a = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, 2)
        if not np.isfinite(a).all():
            bad = int(np.argwhere(~np.isfinite(a))[0, 0])
            raise ValueError(f"action of env {bad} is not finite: {a[bad].tolist()}")
        a = np.clip(a, self.action_space.low.astype(np.float64), self.action_space.high.astype(np.float64))
        _, nxt = self.expert_actions()
        self.state = nxt
        self._planned = None
        sc = self.scenario
        first_overtake_before = sc.overtake_step >= 0
        out = sc.step(a)
        prog = sc.ego_progress()
        delta = prog - self._progress
        self._progress = prog
        crashed = out.just_done & ((out.outcome == COLLISION_WALL) | (out.outcome == COLLISION_OPPONENT))
        overtook = (sc.overtake_step >= 0) & ~first_overtake_before
        reward = delta - self.collision_penalty * crashed + self.overtake_bonus * overtook
        return reward, delta, out

    def observation(self) -> np.ndarray:
        """(N, B) float32 observations."""
        return self.scenario.observation().astype(np.float32)

    def info(self, i: int, out: Any | None, delta: np.ndarray | None) -> dict[str, Any]:
        """The info dict of env ``i`` (module docs)."""
        k = int(self.expert_of_env[i])
        d: dict[str, Any] = {"episode_id": int(self.episode[i]), "start_index": int(self.start_index[i]),
                             "expert": None if k < 0 else k, "undesired": bool(self.undesired[i])}
        if k >= 0:
            d["expert_action"] = self.expert_actions()[0][i].copy()
        if out is not None:
            d["sigma"] = float(out.safety[i])
            d["outcome"] = OUTCOMES[int(out.outcome[i])] if out.just_done[i] else None
            d["progress_m"] = float(delta[i])
            d["speed"] = float(out.progress[i])
        return d


def _per_env(value: Any, k: int, name: str, kind: type) -> np.ndarray:
    """A scalar or a (K,) sequence as a (K,) array of ``kind``."""
    v = np.asarray(value)
    if v.ndim == 0:
        v = np.full(k, v)
    if v.shape != (k,):
        raise ValueError(f"options[{name!r}] must be a number or {k} numbers, got shape {v.shape}")
    if kind is int:
        if not np.issubdtype(v.dtype, np.integer):
            raise ValueError(f"options[{name!r}] must be whole numbers, got {value!r}")
        return v.astype(np.int64)
    v = v.astype(np.float64)
    if not (np.isfinite(v).all() and (v >= 0).all()):
        raise ValueError(f"options[{name!r}] must be finite and >= 0, got {value!r}")
    return v


def _terminal(outcome: np.ndarray, just_done: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(terminated, truncated) from the scenario's outcomes at the step that ended an episode."""
    terminated = just_done & ((outcome == OVERTAKE) | (outcome == COLLISION_WALL)
                              | (outcome == COLLISION_OPPONENT))
    truncated = just_done & (outcome == TIMEOUT)
    return terminated, truncated


class OvertakingEnv(gym.Env):
    """The overtaking scenario, ego as the agent (module docs: observation, action, reward, info).

    Args:
        track: built-in track name, track directory or :class:`Track`; default (``None``) the
            default built-in track.
        expert: index of the expert whose command ``info["expert_action"]`` carries (``None``: no
            expert is planned).
        p_undesired: P(U) of the experts (one value, or one per expert).
        expert_seeds: one seed per expert (default the paper's five).
        params: scenario settings; ``ScenarioParams`` fields may also be given by name.
        collision_penalty: reward subtracted at the step the ego crashes.
        overtake_bonus: reward added at the first step of an overtake.
    """

    metadata = {"render_modes": []}

    def __init__(self, track: Any = None, *, expert: int | None = 0,
                 p_undesired: float | Sequence[float] = 0.0,
                 expert_seeds: Sequence[int] = DEFAULT_EXPERT_SEEDS,
                 params: ScenarioParams | None = None, collision_penalty: float = 10.0,
                 overtake_bonus: float = 10.0, **scenario_fields: Any) -> None:
        p = _scenario_params(params, scenario_fields, "Overtaking env")
        self._ep = _Episodes(track, 1, p, expert, p_undesired, expert_seeds, collision_penalty,
                             overtake_bonus)
        self.track, self.params, self.experts = self._ep.track, p, self._ep.experts
        self.observation_space = self._ep.observation_space
        self.action_space = self._ep.action_space

    @property
    def scenario(self) -> OvertakingScenario:
        """The underlying one-env scenario (read it, do not step it)."""
        return self._ep.scenario

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode: episode id ``seed``, or one drawn from ``np_random`` (module docs)."""
        super().reset(seed=seed)
        e = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
        self._ep.reset(np.array([0]), np.array([e], dtype=np.int64), options)
        return self._ep.observation()[0], self._ep.info(0, None, None)

    def step(self, action: np.ndarray):
        """One step of 0.01 s with the ego's ``[steer (rad), speed (m/s)]`` (clipped to the box)."""
        if not self._ep.was_reset[0]:
            raise RuntimeError("OvertakingEnv.step() before reset(): call reset() first")
        if self._ep.scenario.done[0]:
            raise RuntimeError("OvertakingEnv.step() after the episode ended: call reset()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape not in ((2,), (1, 2)):
            raise ValueError(f"action must have shape (2,) [steer, speed], got {a.shape}")
        reward, delta, out = self._ep.step(a.reshape(1, 2))
        terminated, truncated = _terminal(out.outcome, out.just_done)
        return (self._ep.observation()[0], float(reward[0]), bool(terminated[0]),
                bool(truncated[0]), self._ep.info(0, out, delta))


class OvertakingVectorEnv(VectorEnv):
    """``num_envs`` overtaking episodes in one batched scenario, next-step autoreset.

    The keyword arguments are :class:`OvertakingEnv`'s. An env whose episode ended is reset on the
    following ``step`` (its action ignored; reward 0, neither terminated nor truncated; its info
    is the new episode's reset info), as Gymnasium's next-step autoreset specifies. ``info`` holds
    arrays over envs: ``expert_action`` (N, 2), ``sigma``, ``progress_m``, ``speed`` (N,) float
    (NaN for an env that was reset at this step), ``outcome`` (N,) object (a name or ``None``),
    ``episode_id``, ``start_index``, ``expert`` (N,) int (-1: none), ``undesired`` (N,) bool.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, track: Any = None, num_envs: int = 1, *, expert: int | None = 0,
                 p_undesired: float | Sequence[float] = 0.0,
                 expert_seeds: Sequence[int] = DEFAULT_EXPERT_SEEDS,
                 params: ScenarioParams | None = None, collision_penalty: float = 10.0,
                 overtake_bonus: float = 10.0, **scenario_fields: Any) -> None:
        if isinstance(num_envs, bool) or int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a whole number >= 1, got {num_envs!r}")
        p = _scenario_params(params, scenario_fields, "Overtaking vector env")
        self._ep = _Episodes(track, int(num_envs), p, expert, p_undesired, expert_seeds,
                             collision_penalty, overtake_bonus)
        self.track, self.params, self.experts = self._ep.track, p, self._ep.experts
        self.num_envs = int(num_envs)
        self.single_observation_space = self._ep.observation_space
        self.single_action_space = self._ep.action_space
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self._needs_reset = np.zeros(self.num_envs, dtype=bool)

    @property
    def scenario(self) -> OvertakingScenario:
        """The underlying batched scenario (read it, do not step it)."""
        return self._ep.scenario

    def _infos(self, out: Any | None, progress: np.ndarray | None, fresh: np.ndarray) -> dict[str, Any]:
        ep, n = self._ep, self.num_envs
        info: dict[str, Any] = {"episode_id": ep.episode.copy(), "start_index": ep.start_index.copy(),
                                "expert": ep.expert_of_env.copy(), "undesired": ep.undesired.copy()}
        if (ep.expert_of_env >= 0).any():
            info["expert_action"] = ep.expert_actions()[0].copy()
        if out is not None:
            outcome = np.array([OUTCOMES[int(o)] if j else None
                                for o, j in zip(out.outcome, out.just_done, strict=True)], dtype=object)
            outcome[fresh] = None
            info["sigma"] = np.where(fresh, np.nan, out.safety)
            info["outcome"] = outcome
            info["progress_m"] = np.where(fresh, np.nan, progress)
            info["speed"] = np.where(fresh, np.nan, out.progress)
        else:
            nan = np.full(n, np.nan)
            info.update(sigma=nan, outcome=np.full(n, None, dtype=object), progress_m=nan.copy(),
                        speed=nan.copy())
        return info

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict[str, Any] | None = None):
        """Start every env: env ``i`` plays episode ``seed + i`` (or ``seed[i]``), else ids drawn
        from ``np_random``; ``options`` as :class:`OvertakingEnv`'s: ``start_index`` and
        ``opponent_speed_scale`` one value or N values, ``expert`` one index for every env."""
        n = self.num_envs
        if seed is None:
            super().reset(seed=None)
            episodes = self.np_random.integers(0, 2**31 - 1, size=n)
        elif np.ndim(seed) == 0:
            super().reset(seed=int(seed))
            episodes = int(seed) + np.arange(n)
        else:
            episodes = np.asarray(seed, dtype=np.int64)
            if episodes.shape != (n,):
                raise ValueError(f"seed must be an int or {n} ints, got shape {episodes.shape}")
            super().reset(seed=int(episodes[0]))
        self._ep.reset(np.arange(n), np.asarray(episodes, dtype=np.int64), options)
        self._needs_reset[:] = False
        return self._ep.observation(), self._infos(None, None, np.ones(n, bool))

    def step(self, actions: np.ndarray):
        if not self._ep.was_reset.all():
            raise RuntimeError("OvertakingVectorEnv.step() before reset(): call reset() first")
        act = np.asarray(actions, dtype=np.float64)
        if act.size != self.num_envs * 2:
            raise ValueError(f"actions must have shape ({self.num_envs}, 2), got {act.shape}")
        act = act.reshape(self.num_envs, 2).copy()
        fresh = self._needs_reset.copy()
        act[fresh] = 0.0
        reward, progress, out = self._ep.step(act)
        terminated, truncated = _terminal(out.outcome, out.just_done)
        if fresh.any():
            idx = np.flatnonzero(fresh)
            episodes = self.np_random.integers(0, 2**31 - 1, size=idx.size)
            self._ep.reset(idx, episodes.astype(np.int64), None)
        reward = np.where(fresh, 0.0, reward)
        terminated &= ~fresh
        truncated &= ~fresh
        self._needs_reset = terminated | truncated
        return (self._ep.observation(), reward, terminated, truncated,
                self._infos(out, progress, fresh))

