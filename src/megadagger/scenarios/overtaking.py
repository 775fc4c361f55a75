"""The paper's overtaking scenario, batched over N envs.

* Spawn: the ego at a lane-0 waypoint (chosen by the caller, e.g. from a seeded start list), the
  opponent ``spawn_gap`` (2.0 m) further along lane 0; both at rest, headings along the lane.
* Opponent: pure pursuit on lane 0 at ``opponent_speed_scale`` (0.7) × the lane speed — the lane
  switcher "planned once" of the authors, which never leaves lane 0.
* dt = 0.01 s, time limit 8 s. The episode ends at the first of these outcomes:

  - ``overtake``: the ego's unwrapped along-track position (centerline Frenet s) exceeds the
    opponent's by at least ``overtake_margin`` (one car length, 0.58 m) and the ego is not in
    collision;
  - ``collision_opponent``: the ego's footprint overlaps the opponent's (checked first: contact
    with the other car is the proximate event when both happen in one step);
  - ``collision_wall``: the ego's footprint overlaps a wall;
  - ``timeout``: 8 s elapsed.

With ``end_on_overtake=False`` (the authors' evaluation, see ``scenarios.evaluate``'s
``counting="authors"``) an overtake does not end the episode; ``overtake_step`` records the first
step at which the overtake condition held (-1: never), in both modes.

The authors' code judged two events differently; both are settings here (default: the paper's
text, as above):

* ``overtake_rule="opponent_lidar"``: the overtake condition is "the nearest return of the right
  or of the left half of the opponent's scan within ``opponent_window`` (1 rad) of its heading lies
  on the ego" (the ego is the nearest thing ahead of the opponent on that side), instead of the
  along-track lead;
* ``collision_model="ittc"``: wall contact is upstream f1tenth_gym's instantaneous
  time-to-collision rule on the full scan instead of the footprint overlap.

Either makes the simulator trace the full ``observation.num_beams`` scan of both cars; the
observation is then the spec's beams of the ego's scan (:meth:`ObservationSpec.indices`).
``reset(..., opponent_speed_scale=...)`` sets the opponent's speed scale per env (the authors'
evaluation met a slower opponent in its first episodes, ``scenarios.evaluate``).

Envs that ended keep being stepped (cheap) but their outcome and records are frozen.
Observation: the ego's scan at the beams of ``params.observation`` (a
:class:`~megadagger.car.ObservationSpec`; default beams 0, 10, …, 1070 of 1080: 108 values), with
noise. The simulator traces only those beams.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from megadagger.car import CAR_LENGTH, CAR_WIDTH, ObservationSpec, beam_angles
from megadagger.experts.pure_pursuit import PackedLanes, PurePursuitParams, pure_pursuit
from megadagger.experts.view import RaceView
from megadagger.scenarios.safety import CBFParams, transition_safety
from megadagger.sim import World
from megadagger.tracks import Track, progress

__all__ = ["OUTCOMES", "OVERTAKE_RULES", "OvertakingScenario", "ScenarioParams", "StepOutcome"]

OUTCOMES = ("overtake", "collision_wall", "collision_opponent", "timeout")
OVERTAKE_RULES = ("along_track", "opponent_lidar")
RUNNING = -1
OVERTAKE, COLLISION_WALL, COLLISION_OPPONENT, TIMEOUT = range(4)


@dataclass(frozen=True)
class ScenarioParams:
    """Scenario settings (defaults: the paper's / the authors' protocol)."""

    dt: float = 0.01  # s
    time_limit: float = 8.0  # s
    spawn_gap: float = 2.0  # m along lane 0 (10 waypoints of 0.2 m)
    opponent_speed_scale: float = 0.7
    overtake_margin: float = CAR_LENGTH  # m, one car length
    observation: ObservationSpec = field(default_factory=ObservationSpec)  # every 10th of 1080
    noise_std: float = 0.01  # m
    integrator: str = "rk4"
    collision_model: str = "footprint"
    end_on_overtake: bool = True  # False: overtakes are recorded (overtake_step) but do not end the episode
    overtake_rule: str = "along_track"  # or "opponent_lidar" (the authors' code; module docs)
    opponent_window: float = 1.0  # rad, half-width of the opponent's forward window ("opponent_lidar")
    cbf: CBFParams = field(default_factory=CBFParams)
    opponent_pure_pursuit: PurePursuitParams = field(default_factory=PurePursuitParams)

    def __post_init__(self) -> None:
        if self.overtake_rule not in OVERTAKE_RULES:
            raise ValueError(f"ScenarioParams.overtake_rule must be one of {list(OVERTAKE_RULES)}, "
                             f"got {self.overtake_rule!r}")
        if not 0.0 < self.opponent_window <= math.pi:
            raise ValueError(f"ScenarioParams.opponent_window must be in (0, pi] rad, got {self.opponent_window!r}")

    @property
    def max_steps(self) -> int:
        return int(round(self.time_limit / self.dt))

    @property
    def full_scan(self) -> bool:
        """Whether the simulator traces every beam of both cars (the authors' iTTC or overtake rule)."""
        return self.collision_model == "ittc" or self.overtake_rule == "opponent_lidar"

    @property
    def obs_angles(self) -> np.ndarray:
        """(B,) relative angles (rad) of the observation's beams (``observation.angles()``)."""
        return self.observation.angles()


@dataclass
class StepOutcome:
    """Per-env results of one scenario step (arrays of shape (N,))."""

    obs: np.ndarray  # (N, B) observation after the step
    safety: np.ndarray  # σ of the transition
    progress: np.ndarray  # ego speed after the step (m/s)
    done: np.ndarray  # bool, the episode has ended (now or earlier)
    just_done: np.ndarray  # bool, ended at this step
    outcome: np.ndarray  # int, RUNNING or an index into OUTCOMES


class OvertakingScenario:
    """N overtaking episodes on one track, stepped together.

    Args:
        track: the track (lanes, map).
        num_envs: N.
        params: scenario settings.
        seed: seeds the LiDAR noise streams.
    """

    def __init__(self, track: Track, num_envs: int = 1, params: ScenarioParams | None = None,
                 seed: int | None = 0) -> None:
        self.track = track
        self.params = params or ScenarioParams()
        self.num_envs = int(num_envs)
        p = self.params
        if p.full_scan:
            obs = p.observation
            angles, scanned = beam_angles(obs.num_beams, obs.fov), None
            self._obs_idx: np.ndarray | None = obs.indices()
            # the two halves of the opponent's forward window: right (angle < 0) and left
            self._windows = [np.flatnonzero((-p.opponent_window <= angles) & (angles < 0.0)),
                             np.flatnonzero((angles >= 0.0) & (angles <= p.opponent_window))]
            self._angles = angles
        else:
            angles, scanned, self._obs_idx = p.obs_angles, [0], None
        self.world = World(track.map, self.num_envs, 2, integrator=p.integrator, dt=p.dt,
                           angles=angles, max_range=p.observation.max_range,
                           scanned_agents=scanned, noise_std=p.noise_std,
                           seed=seed, collision_model=p.collision_model)
        self.lane0 = track.lane(0)
        self._opp_lanes = PackedLanes(list(track.lanes))  # the kernel reads each lane's own length
        self._opp_pp = PurePursuitParams(**{**p.opponent_pure_pursuit.__dict__,
                                            "vel_scale": p.opponent_speed_scale})
        self._walls = cKDTree(track.map.occupied_cell_centres())
        n = self.num_envs
        self.steps = np.zeros(n, dtype=np.int64)
        self.outcome = np.full(n, RUNNING, dtype=np.int64)
        self.end_step = np.zeros(n, dtype=np.int64)
        self.overtake_step = np.full(n, -1, dtype=np.int64)
        self.end_pose = np.zeros((n, 3))
        self.end_progress = np.zeros(n)
        self._opp_err = np.zeros(n)
        self._opp_scale: np.ndarray | None = None  # per-env opponent speed scale (None: the params')
        self._opp_lane = np.zeros(n, dtype=np.int64)  # per-env lane the opponent follows
        self._s_prev = np.zeros((n, 2))
        self.along = np.zeros((n, 2))  # unwrapped along-track positions of ego, opponent (m)
        self.start_along = np.zeros(n)
        self._d_wall = np.zeros(n)
        self._d_opp = np.zeros(n)

    # ----------------------------------------------------------------- spawning
    def spawn_poses(self, start_index: np.ndarray) -> np.ndarray:
        """(N, 2, 3) ego and opponent poses for lane-0 waypoint indices (N,)."""
        lane = self.lane0
        idx = np.asarray(start_index, dtype=np.int64) % len(lane.xy)
        s_ego = lane.s[idx]
        ego = np.column_stack([lane.xy[idx], lane.heading[idx]])
        s_opp = np.mod(s_ego + self.params.spawn_gap, lane.length)
        opp_xy = lane.to_xy(s_opp)
        j = np.clip(np.searchsorted(lane.s, s_opp, side="right") - 1, 0, len(lane.xy) - 1)
        opp = np.column_stack([opp_xy, lane.heading[j]])
        return np.stack([ego, opp], axis=1)

    def reset(self, start_index: np.ndarray, opponent_speed_scale: np.ndarray | None = None,
              envs: np.ndarray | None = None, opponent_lane: np.ndarray | None = None) -> np.ndarray:
        """Start every env at the given lane-0 waypoints; returns the observations (N, B).

        ``opponent_speed_scale`` (N,): the opponent's speed scale per env for this episode
        (default: ``params.opponent_speed_scale`` in every env).
        ``opponent_lane`` (N,): the lane the opponent's pure pursuit follows in each env (it still
        spawns on lane 0 and steers over; default: lane 0 in every env). A diagnostic of the
        authors' evaluation, whose opponent planner kept lane 1 across episodes.
        ``envs``: restart only these env indices (K,); ``start_index``, ``opponent_speed_scale``
        and ``opponent_lane`` then have shape (K,), and the other envs are left as they are.
        """
        n = self.num_envs
        sel = np.arange(n) if envs is None else np.asarray(envs, dtype=np.int64).reshape(-1)
        if sel.size and (sel.min() < 0 or sel.max() >= n or np.unique(sel).size != sel.size):
            raise ValueError(f"envs must be distinct indices in [0, {n}), got {sel.tolist()}")
        k = sel.size
        start_index = np.asarray(start_index)
        if start_index.shape != (k,):
            raise ValueError(f"start_index must have shape ({k},), got {start_index.shape}")
        if opponent_speed_scale is None:
            if envs is None or self._opp_scale is None:
                self._opp_scale = None
            else:
                self._opp_scale[sel] = self.params.opponent_speed_scale
        else:
            scale = np.asarray(opponent_speed_scale, dtype=np.float64)
            if scale.shape != (k,) or not (np.isfinite(scale).all() and (scale >= 0).all()):
                raise ValueError(f"opponent_speed_scale must be {k} finite values >= 0, "
                                 f"got shape {scale.shape}")
            if self._opp_scale is None:
                self._opp_scale = np.full(n, self.params.opponent_speed_scale)
            self._opp_scale[sel] = scale
        self._opp_lane[sel] = 0 if opponent_lane is None else self._checked_lanes(opponent_lane, k)
        poses = self.spawn_poses(start_index)
        self.world.reset(poses, envs=None if envs is None else sel)
        self.steps[sel] = 0
        self.outcome[sel] = RUNNING
        self.end_step[sel] = 0
        self.overtake_step[sel] = -1
        self._opp_err[sel] = 0.0
        s, _ = self.track.frenet(poses[..., :2].reshape(-1, 2))
        s = s.reshape(k, 2)
        self._s_prev[sel] = s
        self.along[sel, 0] = s[:, 0]
        self.along[sel, 1] = s[:, 0] + progress(s[:, 0], s[:, 1], self.track.length)
        self.start_along[sel] = self.along[sel, 0]
        d_wall, d_opp = self._distances()
        self._d_wall[sel], self._d_opp[sel] = d_wall[sel], d_opp[sel]
        return self.observation()

    def _checked_lanes(self, opponent_lane: np.ndarray, k: int) -> np.ndarray:
        lane = np.asarray(opponent_lane)
        n_lanes = len(self.track.lanes)
        if lane.shape != (k,) or not np.issubdtype(lane.dtype, np.integer) or \
                (lane.size and (lane.min() < 0 or lane.max() >= n_lanes)):
            raise ValueError(f"opponent_lane must be {k} lane indices in [0, {n_lanes}), got "
                             f"{lane.tolist() if lane.size <= 8 else lane.shape}")
        return lane

    # ----------------------------------------------------------------- views
    def observation(self) -> np.ndarray:
        """(N, B) the ego's scan at the observation's beams (a copy)."""
        if self._obs_idx is not None:
            return self.world.last.scans[:, 0, self._obs_idx]  # fancy indexing copies
        return self.world.last.scans[:, 0, :].copy()

    def view(self) -> RaceView:
        """What the ego's expert sees now."""
        st = self.world.state
        scan = self.world.last.scans[:, 0, :] if self._obs_idx is None else self.observation()
        return RaceView(ego_pose=st[:, 0, [0, 1, 4]], ego_speed=st[:, 0, 3].copy(),
                        opp_pose=st[:, 1, [0, 1, 4]], scan=scan)

    @property
    def done(self) -> np.ndarray:
        return self.outcome != RUNNING

    def distances(self) -> tuple[np.ndarray, np.ndarray]:
        """(N,) distance (m) from the ego centre to the nearest wall point and to the opponent."""
        return self._d_wall.copy(), self._d_opp.copy()

    def _distances(self) -> tuple[np.ndarray, np.ndarray]:
        st = self.world.state
        ego = st[:, 0, :2]
        d_wall, _ = self._walls.query(ego)
        d_opp = np.hypot(*(st[:, 1, :2] - ego).T)
        return np.asarray(d_wall, dtype=np.float64), d_opp

    def opponent_actions(self) -> np.ndarray:
        """(N, 2) the opponent's commands (pure pursuit on its lane, lane 0 unless ``reset`` chose
        another, at the scaled speed)."""
        st = self.world.state
        cmd = pure_pursuit(st[:, 1, [0, 1, 4]], st[:, 1, 3], self._opp_lanes, self._opp_lane,
                           self._opp_err, self._opp_pp)
        if self._opp_scale is not None:  # pure pursuit's speed is linear in its vel_scale
            cmd[:, 1] *= self._opp_scale / self._opp_pp.vel_scale
        return cmd

    def ego_leads_by_opponent_lidar(self) -> np.ndarray:
        """(N,) bool: the nearest return of the right or of the left half of the opponent's scan
        within ``opponent_window`` of its heading lies on the ego's footprint (within 5 cm, the
        scan noise being 1 cm): the authors' overtake condition."""
        if self._obs_idx is None:
            raise RuntimeError("the opponent's scan is traced only with a full-scan rule (params.full_scan)")
        st = self.world.state
        yaw, eyaw = st[:, 1, 4], st[:, 0, 4]
        ox = self.world.lidar_offset
        sx, sy = st[:, 1, 0] + ox * np.cos(yaw), st[:, 1, 1] + ox * np.sin(yaw)
        tol = 0.05
        on_ego = np.zeros(self.num_envs, dtype=bool)
        for window in self._windows:
            ranges = self.world.last.scans[:, 1, window]  # (N, W)
            b = np.argmin(ranges, axis=1)
            r = ranges[np.arange(self.num_envs), b]
            a = yaw + self._angles[window][b]
            hx, hy = sx + r * np.cos(a) - st[:, 0, 0], sy + r * np.sin(a) - st[:, 0, 1]
            px = hx * np.cos(eyaw) + hy * np.sin(eyaw)
            py = -hx * np.sin(eyaw) + hy * np.cos(eyaw)
            on_ego |= (np.abs(px) <= CAR_LENGTH / 2 + tol) & (np.abs(py) <= CAR_WIDTH / 2 + tol)
        return on_ego

    # ----------------------------------------------------------------- stepping
    def step(self, ego_actions: np.ndarray) -> StepOutcome:
        """Advance every env by one step with the ego's commands (N, 2) ``[steer, speed]``."""
        ego_actions = np.asarray(ego_actions, dtype=np.float64)
        if ego_actions.shape != (self.num_envs, 2):
            raise ValueError(f"ego actions must have shape ({self.num_envs}, 2), got {ego_actions.shape}")
        if not np.isfinite(ego_actions).all():
            bad = int(np.argwhere(~np.isfinite(ego_actions))[0, 0])
            raise ValueError(f"ego action of env {bad} is not finite: {ego_actions[bad].tolist()}")
        opp = self.opponent_actions()
        self._opp_err = opp[:, 2].copy()
        actions = np.stack([ego_actions, opp[:, :2]], axis=1)
        was_done = self.done.copy()
        out = self.world.step(actions)
        st = self.world.state
        self.steps[~was_done] += 1

        # along-track positions
        s, _ = self.track.frenet(st[:, :, :2].reshape(-1, 2))
        s = s.reshape(self.num_envs, 2)
        self.along += progress(self._s_prev, s, self.track.length)
        self._s_prev = s

        # safety of the transition
        d_wall, d_opp = self._distances()
        sigma = transition_safety(self._d_wall, d_wall, self._d_opp, d_opp, self.params.cbf)
        self._d_wall, self._d_opp = d_wall, d_opp

        # outcomes, in order of precedence
        running = ~was_done
        new = np.full(self.num_envs, RUNNING, dtype=np.int64)
        hit_opp = out.car[:, 0]
        hit_wall = out.wall[:, 0]
        if self.params.overtake_rule == "opponent_lidar":
            ahead = self.ego_leads_by_opponent_lidar()
        else:
            ahead = (self.along[:, 0] - self.along[:, 1]) >= self.params.overtake_margin
        new[running & (self.steps >= self.params.max_steps)] = TIMEOUT
        passed = running & ahead & ~hit_opp & ~hit_wall
        first = passed & (self.overtake_step < 0)
        self.overtake_step[first] = self.steps[first]
        if self.params.end_on_overtake:
            new[passed] = OVERTAKE
        new[running & hit_wall] = COLLISION_WALL
        new[running & hit_opp] = COLLISION_OPPONENT
        just = new != RUNNING
        self.outcome[just] = new[just]
        self.end_step[just] = self.steps[just]
        self.end_pose[just] = st[just][:, 0, [0, 1, 4]]
        self.end_progress[just] = self.along[just, 0] - self.start_along[just]
        return StepOutcome(obs=self.observation(), safety=sigma, progress=st[:, 0, 3].copy(),
                           done=self.done.copy(), just_done=just, outcome=self.outcome.copy())

    def ego_progress(self) -> np.ndarray:
        """(N,) along-track distance (m) the ego drove since the reset, frozen when its episode ended."""
        return np.where(self.done, self.end_progress, self.along[:, 0] - self.start_along)
