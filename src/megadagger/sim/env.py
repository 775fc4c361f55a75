"""Gymnasium environments over the batched :class:`~megadagger.sim.world.World`.

* :class:`F110Env` — one environment with A cars, registered as ``megadagger/F110-v0``.
* :class:`F110VectorEnv` — N such environments stepped in one numba call
  (``gymnasium.make_vec("megadagger/F110-v0", num_envs=N)``), with next-step autoreset.

Observation (a dict): ``scans`` (A, B) ranges (m) — for cars without a LiDAR the row is absent
(``scanned_agents``) —, ``poses`` (A, 3) x, y, yaw, ``velocities`` (A,) speed (m/s),
``yaw_rates`` (A,), ``steering`` (A,) steering angle (rad), ``collisions`` (A,) int8.
Action: (A, 2) ``[steering angle command (rad), speed command (m/s)]`` per car.
Reward: ``dt`` per step (as f1tenth_gym); tasks define their own rewards in wrappers.
Termination is configurable (``terminate_on``): ``"ego_collision"`` (default), ``"any_collision"``,
``"never"``, or a callable ``f(obs) -> bool``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from megadagger.car import ObservationSpec
from megadagger.sim.lidar import DEFAULT_FOV, DEFAULT_MAX_RANGE, DEFAULT_NUM_BEAMS
from megadagger.sim.vehicle import VehicleParams
from megadagger.sim.world import World

__all__ = ["EnvSettings", "F110Env", "F110VectorEnv", "resolve_map"]

TerminationRule = str | Callable[[dict[str, np.ndarray]], bool]
_RULES = ("ego_collision", "any_collision", "never")


def resolve_map(track: Any):
    """Accept an OccupancyMap, a Track (anything with ``.map``), a map YAML path, a track directory
    or a built-in track name; return ``(occupancy_map, track_or_None)``."""
    from megadagger.tracks import OccupancyMap

    if isinstance(track, OccupancyMap):
        return track, None
    if hasattr(track, "map") and isinstance(track.map, OccupancyMap):
        return track.map, track
    if isinstance(track, str | Path):
        p = Path(track)
        if p.suffix in (".yaml", ".yml") and p.is_file():
            return OccupancyMap.from_yaml(p), None
        from megadagger.tracks import load_track  # built-in names and F1TENTH directories

        t = load_track(track)
        return t.map, t
    raise TypeError(f"track must be an OccupancyMap, a Track, a map YAML path or a track name; got {type(track).__name__}")


_RESET_OPTIONS = ("poses",)


def check_reset_options(options: dict[str, Any] | None,
                        accepted: tuple[str, ...] = _RESET_OPTIONS) -> dict[str, Any]:
    """``reset(options=...)`` as a dict ({} for None), refusing keys not in ``accepted`` (typos are
    not ignored) and anything that is not a dict."""
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise TypeError(f"reset options must be a dict, got {type(options).__name__}")
    unknown = sorted(str(k) for k in options if k not in accepted)
    if unknown:
        raise ValueError(f"unknown reset option(s) {', '.join(map(repr, unknown))}; "
                         f"accepted: {', '.join(accepted)}")
    return options


def _check_rule(rule: TerminationRule) -> TerminationRule:
    if callable(rule) or rule in _RULES:
        return rule
    raise ValueError(f"terminate_on must be one of {_RULES} or a callable(obs) -> bool, got {rule!r}")


def _terminated(rule: TerminationRule, obs: dict[str, np.ndarray]) -> bool:
    if callable(rule):
        return bool(rule(obs))
    if rule == "ego_collision":
        return bool(obs["collisions"][0])
    if rule == "any_collision":
        return bool(obs["collisions"].any())
    return False


def _terminated_batch(rule: TerminationRule, obs: dict[str, np.ndarray]) -> np.ndarray:
    if rule == "ego_collision":
        return obs["collisions"][:, 0].astype(bool)
    if rule == "any_collision":
        return obs["collisions"].any(axis=1)
    if rule == "never":
        return np.zeros(obs["collisions"].shape[0], dtype=bool)
    n = obs["collisions"].shape[0]
    return np.array([bool(rule({k: v[i] for k, v in obs.items()})) for i in range(n)])


def _default_poses(occupancy_map, track, num_agents: int, spacing_m: float = 2.0) -> np.ndarray:
    """Cars one behind the other, ``spacing_m`` apart: on lane 0 heading along it when a track is
    known; on a bare map, along +x behind the free cell farthest from any wall."""
    if track is None:
        r, c = np.unravel_index(np.argmax(occupancy_map.edt), occupancy_map.edt.shape)
        res = occupancy_map.resolution
        front = occupancy_map.map_to_world(np.array([(c + 0.5) * res, (r + 0.5) * res]))
        yaw = occupancy_map.origin[2]
        offsets = np.arange(num_agents) * min(spacing_m, 0.7)
        xy = front - offsets[:, None] * np.array([np.cos(yaw), np.sin(yaw)])
        return np.column_stack([xy, np.full(num_agents, yaw)])
    lane = track.lane(0)
    s = (np.arange(num_agents)[::-1] * spacing_m) % lane.length
    xy = lane.to_xy(s)
    idx = lane.nearest_index(xy)
    return np.column_stack([xy, lane.heading[idx]])


def _build(track: Any, num_envs: int, num_agents: int, num_beams: int, fov: float, beam_stride: int,
           max_range: float, **world_kwargs: Any):
    """(map, track or None, World, observation space, action space) for one env's settings.

    ``track=None`` is the default built-in track. Raises ``ValueError`` naming a keyword that is
    not a simulator setting, or a beam layout that selects no beams or reverses the scan.
    """
    import inspect

    known = [n for n, p in inspect.signature(World.__init__).parameters.items()
             if p.kind is inspect.Parameter.KEYWORD_ONLY and n not in ("angles", "max_range")]
    bad = sorted(k for k in world_kwargs if k not in known)
    if bad:
        raise ValueError(f"unknown F110 env keyword(s) {bad}; the env takes track, num_agents, num_beams, fov, "
                         f"beam_stride, max_range, terminate_on and the simulator's {known}")
    if isinstance(beam_stride, bool) or int(beam_stride) != beam_stride or beam_stride < 1:
        raise ValueError(f"beam_stride must be a whole number >= 1 (every k-th beam), got {beam_stride!r}")
    if isinstance(num_beams, bool) or int(num_beams) != num_beams or num_beams < 1:
        raise ValueError(f"num_beams must be a whole number >= 1, got {num_beams!r}")
    if track is None:
        from megadagger.tracks import DEFAULT_TRACK

        track = DEFAULT_TRACK
    occupancy_map, trk = resolve_map(track)
    # the beams traced: those of an observation layout (every beam_stride-th of num_beams)
    angles = ObservationSpec(num_beams=int(num_beams), step=int(beam_stride), fov=float(fov)).angles()
    world = World(occupancy_map, num_envs, num_agents, angles=angles, max_range=max_range, **world_kwargs)
    obs_space, act_space = _Spaces.build(num_agents, len(world.scanned_agents), angles.size, max_range,
                                         world.params, world.dt, world.noise_std)
    return occupancy_map, trk, world, obs_space, act_space


def _observation(world: World) -> dict[str, np.ndarray]:
    """Batched observation dict (leading dim N) of a world's latest step (copies)."""
    st = world.state
    res = world.last
    return {
        "scans": res.scans.copy(),
        "poses": st[..., [0, 1, 4]].copy(),
        "velocities": st[..., 3].copy(),
        "yaw_rates": st[..., 5].copy(),
        "steering": st[..., 2].copy(),
        "collisions": (res.wall | res.car).astype(np.int8),
    }


# Largest |z| of the simulator's normal draws: Marsaglia's polar method on uniforms of the form
# (k + 1/2) 2^-53 gives q = u² + v² >= 2^-105, so |z| <= sqrt(-2 ln q) <= sqrt(210 ln 2) < 12.1.
_NOISE_Z_MAX = 12.1
# "any finite value": half the float64 range, so that Box.sample() (uniform over high - low) stays
# finite; a NaN or inf observation is outside the space.
_FINITE = float(np.finfo(np.float64).max) / 2.0


class _Spaces:
    """Observation/action spaces shared by the single and vector envs.

    The bounds are what the model can reach, so every observation lies inside them:

    * ``steering``: ``[s_min + sv_min dt, s_max + sv_max dt]``. The steering-rate constraint stops
      the rate once the angle is at its limit, but only at a stage boundary, so one step of
      ``dt`` can carry the angle past ``s_min``/``s_max`` by at most the rate limit times ``dt``
      (the rate's sign is held over the step, so it does not grow further);
    * ``velocities``: ``[v_min - a_max dt, v_max + a_max dt]``, by the same argument for the speed
      limits and the acceleration limit;
    * ``scans``: traced ranges lie in ``[0, max_range]``; the added Gaussian noise is bounded by
      ``12.1 noise_std`` (see ``_NOISE_Z_MAX``); the bounds are at least ``[-1, max_range + 1]``;
    * ``poses``: x, y any finite value, yaw in ``[0, 2π]`` (wrapped every step and at reset);
    * ``yaw_rates``: any finite value.
    """

    @staticmethod
    def build(num_agents: int, num_scanned: int, num_beams: int, max_range: float,
              params: VehicleParams, dt: float = 0.01,
              noise_std: float = 0.0) -> tuple[spaces.Dict, spaces.Box]:
        margin = max(1.0, _NOISE_Z_MAX * noise_std)
        pose_low = np.tile([-_FINITE, -_FINITE, 0.0], (num_agents, 1))
        pose_high = np.tile([_FINITE, _FINITE, 2.0 * np.pi], (num_agents, 1))
        a_dt = params.a_max * dt
        obs = spaces.Dict({
            "scans": spaces.Box(-margin, max_range + margin, (num_scanned, num_beams), np.float64),
            "poses": spaces.Box(pose_low, pose_high, dtype=np.float64),
            "velocities": spaces.Box(params.v_min - a_dt, params.v_max + a_dt, (num_agents,),
                                     np.float64),
            "yaw_rates": spaces.Box(-_FINITE, _FINITE, (num_agents,), np.float64),
            "steering": spaces.Box(params.s_min + params.sv_min * dt,
                                   params.s_max + params.sv_max * dt, (num_agents,), np.float64),
            "collisions": spaces.MultiBinary(num_agents),
        })
        low = np.tile([params.s_min, params.v_min], (num_agents, 1))
        high = np.tile([params.s_max, params.v_max], (num_agents, 1))
        act = spaces.Box(low.astype(np.float64), high.astype(np.float64), dtype=np.float64)
        return obs, act


@dataclass(frozen=True)
class EnvSettings:
    """The constructor settings :class:`F110Env` and :class:`F110VectorEnv` share (one
    definition of their names and defaults).

    Attributes:
        track: map YAML path, track directory / built-in name, Track or OccupancyMap; default
            (``None``) the default built-in track, so ``gymnasium.make("megadagger/F110-v0")``
            needs no argument.
        num_agents: cars (agent 0 = ego).
        num_beams: beams per scan over ``fov`` (default 1080 over 4.7 rad).
        fov: rad, first to last beam.
        beam_stride: keep every k-th beam of that layout (10 gives the paper's 108 beams).
        scanned_agents: cars with a LiDAR (default all).
        integrator: ``"rk4"`` or ``"euler"``.
        dt: s per step.
        seed: seeds the sensor noise streams.
        params: vehicle parameters (default :class:`VehicleParams`).
        terminate_on: termination rule (see module docs).
        max_range: LiDAR range (m).
        world: the remaining keyword arguments, for :class:`World` (an unknown one is a
            ``ValueError`` naming it, when the env is built).
    """

    track: Any = None
    num_agents: int = 2
    num_beams: int = DEFAULT_NUM_BEAMS
    fov: float = DEFAULT_FOV
    beam_stride: int = 1
    scanned_agents: list[int] | None = None
    integrator: str = "rk4"
    dt: float = 0.01
    seed: int | None = None
    params: VehicleParams | None = None
    terminate_on: TerminationRule = "ego_collision"
    max_range: float = DEFAULT_MAX_RANGE
    world: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def of(cls, track: Any = None, num_agents: int = 2, num_beams: int = DEFAULT_NUM_BEAMS,
           **kwargs: Any) -> EnvSettings:
        """The settings of an env constructor call: the named settings, the rest for ``World``."""
        names = {f.name for f in fields(cls)} - {"world"}
        own = {k: v for k, v in kwargs.items() if k in names}
        world = {k: v for k, v in kwargs.items() if k not in names}
        return cls(track, num_agents, num_beams, **own, world=world)

    def build(self, num_envs: int):
        """(map, track or None, World, single observation space, single action space)."""
        return _build(self.track, num_envs, self.num_agents, self.num_beams, self.fov,
                      self.beam_stride, self.max_range, params=self.params,
                      integrator=self.integrator, dt=self.dt,
                      scanned_agents=self.scanned_agents, seed=self.seed, **self.world)


def _seed_and_poses(env: Any, seed: int | None, options: dict[str, Any] | None) -> np.ndarray:
    """The reset both envs share: ``seed`` (if given) reseeds the sensor noise; returns the start
    poses asked for (``options["poses"]``; default a line on lane 0 of a track) as float64."""
    if seed is not None:
        env.world.seed(seed)
    poses = (options or {}).get("poses")
    if poses is None:
        poses = _default_poses(env.map, env.track, env.num_agents)
    return np.asarray(poses, dtype=np.float64)


class F110Env(gym.Env):
    """One F1TENTH environment with ``num_agents`` cars on one map.

    Args:
        track, num_agents, num_beams: as :class:`EnvSettings` (positional or keyword).
        kwargs: the other :class:`EnvSettings` (``fov``, ``beam_stride``, ``scanned_agents``,
            ``integrator``, ``dt``, ``seed``, ``params``, ``terminate_on``, ``max_range``);
            remaining keyword arguments go to :class:`World`. The settings are kept as
            ``self.settings``.
    """

    metadata = {"render_modes": []}

    def __init__(self, track: Any = None, num_agents: int = 2,
                 num_beams: int = DEFAULT_NUM_BEAMS, **kwargs: Any) -> None:
        self.settings = st = EnvSettings.of(track, num_agents, num_beams, **kwargs)
        self.map, self.track, self.world, self.observation_space, self.action_space = st.build(1)
        self.num_agents = st.num_agents
        self.terminate_on = _check_rule(st.terminate_on)
        self._was_reset = False

    def _obs(self) -> dict[str, np.ndarray]:
        return {k: v[0] for k, v in _observation(self.world).items()}

    def _info(self) -> dict[str, Any]:
        res = self.world.last
        return {"wall_collisions": res.wall[0].copy(), "car_collisions": res.car[0].copy()}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Place the cars at ``options["poses"]`` (A, 3) (default: a line on lane 0 of a track).

        ``options`` may hold only ``"poses"``; another key is a ``ValueError`` (not ignored).
        """
        check_reset_options(options)
        super().reset(seed=seed)
        poses = _seed_and_poses(self, seed, options)
        if poses.shape != (self.num_agents, 3):
            raise ValueError(f"options['poses'] must have shape ({self.num_agents}, 3), got {poses.shape}")
        self.world.reset(poses[None])
        self._was_reset = True
        return self._obs(), self._info()

    def step(self, action: np.ndarray):
        """Apply (A, 2) ``[steer, speed]`` commands for one ``dt``."""
        if not self._was_reset:
            raise RuntimeError("F110Env.step() before reset(): call reset() first (the cars have no start poses)")
        self.world.step(action)
        obs = self._obs()
        return obs, self.world.dt, _terminated(self.terminate_on, obs), False, self._info()


class F110VectorEnv(VectorEnv):
    """``num_envs`` F1TENTH environments stepped together (next-step autoreset).

    ``reset(options={"poses": (N, A, 3) or (A, 3)})`` sets start poses; an env that terminates is
    reset on the following ``step`` to the poses of its last reset (or ``pose_sampler(rng, env)``
    if given), ignoring that step's action for it, as Gymnasium's next-step autoreset specifies.

    Args:
        track, num_agents, num_beams, kwargs: as :class:`F110Env` (the :class:`EnvSettings`).
        num_envs: environments.
        max_episode_steps: truncate an episode after this many steps (``None``: never).
        pose_sampler: ``pose_sampler(rng, env) -> (A, 3)`` start poses of an autoreset env.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, track: Any = None, num_envs: int = 1, num_agents: int = 2,
                 num_beams: int = DEFAULT_NUM_BEAMS, *, max_episode_steps: int | None = None,
                 pose_sampler: Callable[[np.random.Generator, int], np.ndarray] | None = None,
                 **kwargs: Any) -> None:
        self.settings = st = EnvSettings.of(track, num_agents, num_beams, **kwargs)
        (self.map, self.track, self.world, self.single_observation_space,
         self.single_action_space) = st.build(num_envs)
        self.num_envs = num_envs
        self.num_agents = st.num_agents
        self.terminate_on = _check_rule(st.terminate_on)
        self.max_episode_steps = max_episode_steps
        self.pose_sampler = pose_sampler
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self._start_poses = np.zeros((num_envs, num_agents, 3))
        self._needs_reset = np.zeros(num_envs, dtype=bool)
        self._elapsed = np.zeros(num_envs, dtype=np.int64)
        self._was_reset = False

    def _obs(self) -> dict[str, np.ndarray]:
        return _observation(self.world)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start poses from ``options["poses"]`` (the only key accepted), else lane 0."""
        check_reset_options(options)
        super().reset(seed=seed)
        poses = _seed_and_poses(self, seed, options)
        if poses.shape == (self.num_agents, 3):
            poses = np.broadcast_to(poses, (self.num_envs, self.num_agents, 3))
        if poses.shape != (self.num_envs, self.num_agents, 3):
            raise ValueError(f"options['poses'] must have shape ({self.num_agents}, 3) or "
                             f"({self.num_envs}, {self.num_agents}, 3), got {poses.shape}")
        self._start_poses[:] = poses
        self.world.reset(self._start_poses)
        self._needs_reset[:] = False
        self._elapsed[:] = 0
        self._was_reset = True
        return self._obs(), {}

    def step(self, actions: np.ndarray):
        if not self._was_reset:
            raise RuntimeError("F110VectorEnv.step() before reset(): call reset() first (the cars have no "
                               "start poses)")
        act = np.asarray(actions, dtype=np.float64)
        if act.size != self.num_envs * self.num_agents * 2:
            raise ValueError(f"actions must have shape ({self.num_envs}, {self.num_agents}, 2), got {act.shape}")
        act = act.reshape(self.num_envs, self.num_agents, 2)
        resetting = self._needs_reset.copy()
        if resetting.any():
            act = act.copy()
            act[resetting] = 0.0
        self.world.step(act)
        if resetting.any():
            idx = np.flatnonzero(resetting)
            if self.pose_sampler is not None:
                for i in idx:
                    self._start_poses[i] = self.pose_sampler(self.np_random, int(i))
            self.world.reset(self._start_poses[idx], envs=idx)
            self._elapsed[idx] = 0
        self._elapsed += 1
        self._elapsed[resetting] = 0
        obs = self._obs()
        terminated = _terminated_batch(self.terminate_on, obs) & ~resetting
        truncated = np.zeros(self.num_envs, dtype=bool)
        if self.max_episode_steps is not None:
            truncated = (self._elapsed >= self.max_episode_steps) & ~terminated & ~resetting
        rewards = np.where(resetting, 0.0, self.world.dt)
        self._needs_reset = terminated | truncated
        info = {"wall_collisions": self.world.last.wall.copy(),
                "car_collisions": self.world.last.car.copy()}
        return obs, rewards, terminated, truncated, info
