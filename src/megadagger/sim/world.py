"""The batched simulator core: N independent environments × A cars, stepped in one numba call.

One :meth:`World.step` advances every car of every env by ``dt``: steering FIFO and low-level
controllers, integration (``megadagger.sim.vehicle``), collision tests at the new poses
(``megadagger.sim.collision``), then LiDAR scans of the scanned cars with the other cars ray-cast
in (``megadagger.sim.lidar``).

After a collision:

* wall (footprint overlap, or an iTTC trigger with ``collision_model="ittc"``): the car stops where
  it is — speed, yaw rate and slip are zeroed, pose and steering kept (upstream also zeroes the
  yaw, a bug we do not copy); it stays flagged while it overlaps the wall;
* car–car: both cars are flagged and keep moving (they pass through each other, as upstream).

Environments that terminated are simply stepped on; the Gymnasium wrappers decide when to reset.
Numba kernels are compiled with ``cache=True``; large batches use a parallel kernel over envs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from megadagger.sim.collision import (
    ITTC_THRESHOLD,
    footprint_hits_wall,
    ittc_hits_wall,
    rectangles_overlap,
)
from megadagger.sim.lidar import (
    DEFAULT_EPS,
    DEFAULT_MAX_RANGE,
    beam_angles,
    cast_rectangles,
    directions,
    trace_rays,
)
from megadagger.sim.rng import fill_normal, seed_streams
from megadagger.sim.vehicle import STATE_DIM, VehicleParams, integrator_code, vehicle_step

__all__ = ["COLLISION_MODELS", "World", "WorldStep"]

COLLISION_MODELS = {"footprint": 0, "ittc": 1}
PARALLEL_MIN_ENVS = 8  # below this the serial kernel is faster than thread start-up


@dataclass(frozen=True)
class WorldStep:
    """What one step (or reset) observed. Arrays are views into the world's buffers, which the
    next step overwrites: copy what you keep.

    Attributes:
        scans: (N, S, B) ranges (m) of the S scanned cars.
        wall: (N, A) bool, car overlaps a wall (or iTTC fired).
        car: (N, A) bool, car overlaps another car.
    """

    scans: np.ndarray
    wall: np.ndarray
    car: np.ndarray

    @property
    def collisions(self) -> np.ndarray:
        """(N, A) bool, any collision."""
        return self.wall | self.car


# ------------------------------------------------------------------------------------ kernels
@nb.njit(cache=True)
def _env_dynamics(n: int, states: np.ndarray, buf: np.ndarray, buf_len: np.ndarray,
                  actions: np.ndarray, p: np.ndarray, dt: float, integrator: int,
                  work: np.ndarray) -> None:
    for a in range(states.shape[1]):
        vehicle_step(states[n, a], buf[n, a], buf_len[n], a, actions[n, a, 0], actions[n, a, 1],
                     p, dt, integrator, work)


@nb.njit(cache=True)
def _env_sense(n: int, states: np.ndarray, edt: np.ndarray, occupied: np.ndarray, ox: float,
               oy: float, oyaw: float, res: float, scan_idx: np.ndarray, cos_rel: np.ndarray,
               sin_rel: np.ndarray, lidar_offset: float, max_range: float, eps: float,
               noise_std: float, rng_state: np.ndarray, collision_model: int, stop_on_wall: bool,
               hl: float, hw: float, scans: np.ndarray, wall: np.ndarray, car: np.ndarray,
               poses: np.ndarray, cw: np.ndarray, sw: np.ndarray, noise: np.ndarray) -> None:
    n_agents = states.shape[1]
    for a in range(n_agents):
        poses[a, 0] = states[n, a, 0]
        poses[a, 1] = states[n, a, 1]
        poses[a, 2] = states[n, a, 4]
        car[n, a] = False
    for a in range(n_agents):
        for b in range(a + 1, n_agents):
            if rectangles_overlap(poses[a, 0], poses[a, 1], poses[a, 2], poses[b, 0], poses[b, 1],
                                  poses[b, 2], hl, hw):
                car[n, a] = True
                car[n, b] = True
    if collision_model == 0:
        for a in range(n_agents):
            hit = footprint_hits_wall(poses[a, 0], poses[a, 1], poses[a, 2], hl, hw, occupied, edt,
                                      ox, oy, oyaw, res)
            wall[n, a] = hit
            if hit and stop_on_wall:
                states[n, a, 3] = 0.0
                states[n, a, 5] = 0.0
                states[n, a, 6] = 0.0
    for j in range(scan_idx.shape[0]):
        a = scan_idx[j]
        yaw = poses[a, 2]
        sx = poses[a, 0] + lidar_offset * math.cos(yaw)
        sy = poses[a, 1] + lidar_offset * math.sin(yaw)
        directions(yaw, cos_rel, sin_rel, cw, sw)
        out = scans[n, j]
        trace_rays(out, sx, sy, cw, sw, edt, ox, oy, oyaw, res, max_range, eps)
        if collision_model == 1:
            # upstream tests the time to collision on the walls-only scan, before the other cars
            # are cast in (an opponent close ahead is not a wall contact)
            hit = ittc_hits_wall(out, cos_rel, sin_rel, states[n, a, 3], ITTC_THRESHOLD)
            wall[n, a] = hit
            if hit and stop_on_wall:
                states[n, a, 3] = 0.0
                states[n, a, 5] = 0.0
                states[n, a, 6] = 0.0
        if n_agents > 1:
            cast_rectangles(out, sx, sy, cw, sw, poses, a, hl, hw)
        if noise_std > 0.0:
            fill_normal(rng_state[n], j, noise)
            for b in range(out.shape[0]):
                out[b] += noise_std * noise[b]


# Scalars travel packed in one float64 and one int64 vector: numba's per-call dispatch cost grows
# with the number of arguments, and it dominates small steps.
F_DT, F_OX, F_OY, F_OYAW, F_RES, F_OFFSET, F_RANGE, F_EPS, F_NOISE, F_HL, F_HW = range(11)
I_INTEGRATOR, I_COLLISION, I_STOP, I_DYNAMICS = range(4)


@nb.njit(cache=True)
def _all_finite(a: np.ndarray) -> bool:
    for v in a.ravel():
        if not math.isfinite(v):
            return False
    return True


@nb.njit(cache=True)
def _env_update(n: int, cfg: np.ndarray, icfg: np.ndarray, states: np.ndarray, buf: np.ndarray,
                buf_len: np.ndarray, actions: np.ndarray, p: np.ndarray, edt: np.ndarray,
                occupied: np.ndarray, scan_idx: np.ndarray, trig: np.ndarray,
                rng_state: np.ndarray, scans: np.ndarray, hits: np.ndarray, work: np.ndarray,
                poses: np.ndarray, cw: np.ndarray, sw: np.ndarray, noise: np.ndarray) -> None:
    if icfg[I_DYNAMICS]:
        _env_dynamics(n, states, buf, buf_len, actions, p, cfg[F_DT], icfg[I_INTEGRATOR], work)
    _env_sense(n, states, edt, occupied, cfg[F_OX], cfg[F_OY], cfg[F_OYAW], cfg[F_RES], scan_idx,
               trig[0], trig[1], cfg[F_OFFSET], cfg[F_RANGE], cfg[F_EPS], cfg[F_NOISE],
               rng_state, icfg[I_COLLISION], icfg[I_STOP] != 0, cfg[F_HL], cfg[F_HW], scans,
               hits[0], hits[1], poses, cw, sw, noise)


@nb.njit(cache=True)
def _world_kernel(env_mask: np.ndarray, cfg: np.ndarray, icfg: np.ndarray, states: np.ndarray,
                  buf: np.ndarray, buf_len: np.ndarray, actions: np.ndarray, p: np.ndarray,
                  edt: np.ndarray, occupied: np.ndarray, scan_idx: np.ndarray, trig: np.ndarray,
                  rng_state: np.ndarray, scans: np.ndarray, hits: np.ndarray,
                  n_chunks: int) -> bool:
    """Serial driver. Returns False (and does nothing) if any action is non-finite."""
    if icfg[I_DYNAMICS] and not _all_finite(actions):
        return False
    n_beams = trig.shape[1]
    work = np.empty((5, STATE_DIM))
    poses = np.empty((states.shape[1], 3))
    cw = np.empty(n_beams)
    sw = np.empty(n_beams)
    noise = np.empty(n_beams)
    for n in range(states.shape[0]):
        if env_mask[n]:
            _env_update(n, cfg, icfg, states, buf, buf_len, actions, p, edt, occupied, scan_idx,
                        trig, rng_state, scans, hits, work, poses, cw, sw, noise)
    return True


@nb.njit(cache=True, parallel=True)
def _world_kernel_parallel(env_mask: np.ndarray, cfg: np.ndarray, icfg: np.ndarray,
                           states: np.ndarray, buf: np.ndarray, buf_len: np.ndarray,
                           actions: np.ndarray, p: np.ndarray, edt: np.ndarray,
                           occupied: np.ndarray, scan_idx: np.ndarray, trig: np.ndarray,
                           rng_state: np.ndarray, scans: np.ndarray, hits: np.ndarray,
                           n_chunks: int) -> bool:
    """Multi-threaded driver: envs are split into ``n_chunks`` interleaved chunks."""
    if icfg[I_DYNAMICS] and not _all_finite(actions):
        return False
    n_beams = trig.shape[1]
    n_envs = states.shape[0]
    for chunk in nb.prange(n_chunks):
        work = np.empty((5, STATE_DIM))
        poses = np.empty((states.shape[1], 3))
        cw = np.empty(n_beams)
        sw = np.empty(n_beams)
        noise = np.empty(n_beams)
        for n in range(chunk, n_envs, n_chunks):
            if env_mask[n]:
                _env_update(n, cfg, icfg, states, buf, buf_len, actions, p, edt, occupied,
                            scan_idx, trig, rng_state, scans, hits, work, poses, cw, sw, noise)
    return True


# ------------------------------------------------------------------------------------ World
class World:
    """N envs × A cars on one map, stepped together.

    Args:
        occupancy_map: a :class:`megadagger.tracks.OccupancyMap`; its EDT is computed once and
            shared by every env and car.
        num_envs: N independent environments.
        num_agents: A cars per env (agent 0 is conventionally the ego).
        params: vehicle parameters (shared by all cars).
        integrator: ``"rk4"`` or ``"euler"``.
        dt: step (s).
        angles: relative beam angles (B,) in rad; default 1080 beams over 4.7 rad. Pass e.g.
            ``beam_angles()[::10]`` for the paper's 108-beam observation.
        scanned_agents: which cars carry a LiDAR (default all).
        lidar_offset: forward offset of the scan origin from the CoG (m).
        max_range, eps: sphere tracing limits (m).
        noise_std: scan noise σ (m), one stream per (env, scanned car).
        seed: seeds the noise streams.
        collision_model: ``"footprint"`` (exact, default) or ``"ittc"`` (upstream's rule; needs
            every car scanned).
        stop_on_wall_collision: zero speed/yaw rate/slip of a car that hits a wall.
        parallel: use the multi-threaded kernel (default: when ``num_envs >= 8``).
    """

    def __init__(
        self,
        occupancy_map,
        num_envs: int = 1,
        num_agents: int = 2,
        *,
        params: VehicleParams | None = None,
        integrator: str = "rk4",
        dt: float = 0.01,
        angles: np.ndarray | None = None,
        scanned_agents: list[int] | tuple[int, ...] | None = None,
        lidar_offset: float = 0.0,
        max_range: float = DEFAULT_MAX_RANGE,
        eps: float = DEFAULT_EPS,
        noise_std: float = 0.01,
        seed: int | None = None,
        collision_model: str = "footprint",
        stop_on_wall_collision: bool = True,
        parallel: bool | None = None,
    ) -> None:
        if num_envs < 1 or num_agents < 1:
            raise ValueError(f"num_envs and num_agents must be >= 1, got {num_envs}, {num_agents}")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number, got {dt!r}")
        if collision_model not in COLLISION_MODELS:
            raise ValueError(f"collision_model must be one of {sorted(COLLISION_MODELS)}, got {collision_model!r}")
        if noise_std < 0 or not math.isfinite(noise_std):
            raise ValueError(f"noise_std must be >= 0, got {noise_std!r}")
        self.map = occupancy_map
        self.num_envs = int(num_envs)
        self.num_agents = int(num_agents)
        self.params = params or VehicleParams()
        self.integrator = integrator
        self.dt = float(dt)
        self.angles = np.ascontiguousarray(beam_angles() if angles is None else angles, dtype=np.float64)
        if self.angles.ndim != 1 or self.angles.size == 0 or not np.isfinite(self.angles).all():
            raise ValueError("angles must be a non-empty 1-D array of finite relative beam angles")
        idx = list(range(num_agents)) if scanned_agents is None else list(scanned_agents)
        if any(not (0 <= i < num_agents) for i in idx) or len(set(idx)) != len(idx):
            raise ValueError(f"scanned_agents must be distinct indices in [0, {num_agents}), got {idx}")
        if collision_model == "ittc" and sorted(idx) != list(range(num_agents)):
            raise ValueError("collision_model='ittc' needs every car scanned (scanned_agents=None)")
        self.scanned_agents = np.asarray(idx, dtype=np.int64)
        self.lidar_offset = float(lidar_offset)
        self.max_range = float(max_range)
        self.eps = float(eps)
        self.noise_std = float(noise_std)
        self.collision_model = collision_model
        self.stop_on_wall_collision = bool(stop_on_wall_collision)
        self.parallel = (num_envs >= PARALLEL_MIN_ENVS) if parallel is None else bool(parallel)

        self._p = self.params.as_array()
        self._integrator = integrator_code(integrator)
        self._collision = COLLISION_MODELS[collision_model]
        self._trig = np.ascontiguousarray(np.stack([np.cos(self.angles), np.sin(self.angles)]))
        self._edt = occupancy_map.edt
        self._occ = occupancy_map.occupied
        n, a, s, b = self.num_envs, self.num_agents, len(idx), self.angles.size
        self.state = np.zeros((n, a, STATE_DIM))
        self._buf = np.zeros((n, a, 2))
        self._buf_len = np.zeros((n, a), dtype=np.int64)
        self._scans = np.zeros((n, s, b))
        self._hits = np.zeros((2, n, a), dtype=bool)  # [wall, car]
        self._all_envs = np.ones(n, dtype=bool)
        self._no_actions = np.zeros((n, a, 2))
        self._rng_state = np.zeros((n, max(s, 1)), dtype=np.uint64)
        self.seed(seed)
        self._kernel = _world_kernel_parallel if self.parallel else _world_kernel
        self._n_chunks = min(self.num_envs, 4 * nb.get_num_threads())
        ox, oy, oyaw = occupancy_map.origin
        self._cfg = np.array([
            self.dt, ox, oy, oyaw, occupancy_map.resolution, self.lidar_offset, self.max_range,
            self.eps, self.noise_std, self.params.length / 2.0, self.params.width / 2.0,
        ])
        self._icfg = np.array([self._integrator, self._collision, int(self.stop_on_wall_collision), 0])
        self._result = WorldStep(scans=self._scans, wall=self._hits[0], car=self._hits[1])

    # -------------------------------------------------------------- public API
    @property
    def poses(self) -> np.ndarray:
        """(N, A, 3) x, y, yaw of every car (a copy)."""
        return self.state[..., [0, 1, 4]].copy()

    @property
    def speeds(self) -> np.ndarray:
        """(N, A) longitudinal speed (m/s) (a copy)."""
        return self.state[..., 3].copy()

    @property
    def last(self) -> WorldStep:
        """What the latest step or reset observed (views into the world's buffers)."""
        return self._result

    def seed(self, seed: int | None, envs: np.ndarray | None = None) -> None:
        """Re-seed every (env, scanned car) noise stream from ``seed``.

        ``envs``: re-seed only these env indices (or bool mask), each from ``seed`` alone, so env
        ``i`` of a batch gets the streams env 0 of a one-env world gets from ``world.seed(seed)``.
        """
        n, s = self._rng_state.shape
        if envs is None:
            self._rng_state[:] = seed_streams(seed, n * s).reshape(n, s)
            return
        self._rng_state[self._env_mask(envs)] = seed_streams(seed, s)

    def reset(self, poses: np.ndarray, envs: np.ndarray | None = None) -> WorldStep:
        """Place cars at rest at ``poses`` and sense.

        Args:
            poses: (N, A, 3), or (A, 3) for every selected env, or (len(envs), A, 3).
            envs: optional indices (or bool mask) of the envs to reset; others are untouched.
        """
        mask = self._env_mask(envs)
        sel = np.flatnonzero(mask)
        p = np.asarray(poses, dtype=np.float64)
        if p.shape == (self.num_agents, 3):
            p = np.broadcast_to(p, (sel.size, self.num_agents, 3))
        elif p.shape == (self.num_envs, self.num_agents, 3) and sel.size != self.num_envs:
            p = p[sel]
        if p.shape != (sel.size, self.num_agents, 3):
            raise ValueError(
                f"poses must have shape ({self.num_agents}, 3), ({sel.size}, {self.num_agents}, 3)"
                f" or ({self.num_envs}, {self.num_agents}, 3); got {np.shape(poses)}"
            )
        if not np.isfinite(p).all():
            raise ValueError("poses must be finite (x, y, yaw)")
        self.state[sel] = 0.0
        self.state[sel, :, 0] = p[..., 0]
        self.state[sel, :, 1] = p[..., 1]
        self.state[sel, :, 4] = np.mod(p[..., 2], 2.0 * np.pi)
        self._buf[sel] = 0.0
        self._buf_len[sel] = 0
        self._run(False, mask, self._no_actions)
        return self._result

    def step(self, actions: np.ndarray) -> WorldStep:
        """Advance every env by one ``dt``.

        Args:
            actions: (N, A, 2) ``[steer_cmd (rad), speed_cmd (m/s)]``; (A, 2) is accepted when N = 1.
        """
        act = np.asarray(actions, dtype=np.float64)
        if act.shape != (self.num_envs, self.num_agents, 2):
            if act.shape == (self.num_agents, 2) and self.num_envs == 1:
                act = act[None]
            else:
                raise ValueError(
                    f"actions must have shape ({self.num_envs}, {self.num_agents}, 2) [steer, speed],"
                    f" got {np.shape(actions)}"
                )
        if not act.flags.c_contiguous:
            act = np.ascontiguousarray(act)
        if not self._run(True, self._all_envs, act):
            bad = tuple(int(i) for i in np.argwhere(~np.isfinite(act))[0])
            raise ValueError(
                f"actions must be finite; actions[{bad[0]}, {bad[1]}] = {act[bad[:2]].tolist()}"
                " (no env was stepped)"
            )
        return self._result

    # -------------------------------------------------------------- internals
    def _env_mask(self, envs: np.ndarray | None) -> np.ndarray:
        if envs is None:
            return self._all_envs
        e = np.asarray(envs)
        if e.dtype == bool:
            if e.shape != (self.num_envs,):
                raise ValueError(f"env mask must have shape ({self.num_envs},), got {e.shape}")
            return e
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[e.astype(np.int64)] = True
        return mask

    def _run(self, do_dynamics: bool, mask: np.ndarray, actions: np.ndarray) -> bool:
        self._icfg[I_DYNAMICS] = int(do_dynamics)
        return self._kernel(
            mask, self._cfg, self._icfg, self.state, self._buf, self._buf_len, actions, self._p,
            self._edt, self._occ, self.scanned_agents, self._trig, self._rng_state, self._scans,
            self._hits, self._n_chunks,
        )
