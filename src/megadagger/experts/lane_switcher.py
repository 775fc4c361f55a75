"""The lane-switching overtaking planner (F1TENTH ICRA 2022 winning strategy) and its imperfect variants.

Every ``replan_every`` steps (10 = 0.1 s) the planner decides which lane to follow:

1. project ego and opponent onto lane 0; if the opponent is more than ``avoid_dist`` ahead along
   the lap (an opponent behind is a full lap ahead in this measure) or at least ``avoid_dist``
   away in a straight line, every lane is free; otherwise lane i is occupied when its point
   nearest to the opponent is within ``lane_occupied_dist`` of it;
2. if the current lane is occupied, switch to the lane farthest from the opponent (and start the
   slowdown window); if every lane is occupied, stay and follow at ``follow_v_scale`` × speed;
3. on another lane, return to lane 0 once it has been free for ``avoid_buffer`` replans.

Every step, pure pursuit tracks the chosen lane. For ``slowdown_buffer`` replans after a switch
the lane speed is scaled by ``slowdown_v_scale × overtake_scale`` (0.8 × 0.8 = 0.64 normally).

Imperfection (how the paper's five experts were made; spec 02): with probability ``p_undesired``,
drawn once per episode from the expert's own seed, an episode is *undesired*: the overtake scale is
``undesired_overtake_scale`` (1.5 → 1.2 × lane speed) and, once the opponent is the nearest object
on the left or the right half of the ego's scan, steering is negated for the rest of the episode.
Only beams at least ``beside_min_angle`` (default π/2) from straight ahead count as "beside the
car": the trigger fires once the opponent is level with or behind the ego, i.e. while passing.
With 0 (the literal "left or right half of the scan") an opponent straight ahead already fires
it — at the spawn in most episodes — and every undesired episode crashes before it can overtake;
π/2 gives experts as imperfect as the paper's (see docs/experts.md).
Optionally (``step_reverse_prob``) each step's steering is negated independently instead.

Commands are clipped to the car's steering range (``steer_limit``). The authors' planner emitted
unclipped angles (the D term alone reaches 10+ rad right after a lane switch) and let the
simulator saturate them; the car does the same either way, but unclipped labels would dominate
the novice's MSE loss and make the gate's 0.1 rad test meaningless. ``steer_limit=0`` restores it.

The planner is a pure function of (what the car sees, planner state): :meth:`LaneSwitcher.plan`
returns the command *and* the next state without changing anything, so a gate can ask "what would
you do now?" at any state, including states the novice drove into. Batched over N envs.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numba as nb
import numpy as np

from megadagger.car import CAR_LENGTH, CAR_WIDTH
from megadagger.experts.pure_pursuit import (
    PackedLanes,
    PurePursuitParams,
    _pure_pursuit_kernel,
    nearest_point,
)
from megadagger.experts.view import RaceView
from megadagger.sim.rng import next_uniform

__all__ = ["DEFAULT_EXPERT_SEEDS", "LaneSwitcher", "LaneSwitcherParams", "PlannerState", "undesired_draw"]

DEFAULT_EXPERT_SEEDS = (5392, 6313, 5065, 7682, 4864)  # the authors' five experts


@dataclass(frozen=True)
class LaneSwitcherParams:
    """Planner parameters (defaults from the authors' General1 configuration)."""

    avoid_dist: float = 5.0  # m
    lane_occupied_dist: float = 0.3  # m
    avoid_buffer: int = 15  # replans lane 0 must be free before returning to it
    follow_v_scale: float = 0.85
    slowdown_buffer: int = 10  # replans after a switch with scaled speed (5 on map0)
    slowdown_v_scale: float = 0.8
    overtake_scale: float = 0.8  # normal episodes: 0.8 x 0.8 = 0.64
    undesired_overtake_scale: float = 1.5  # undesired episodes: 0.8 x 1.5 = 1.2
    v_scale: float = 1.0  # multiplies lane speeds
    replan_every: int = 10  # steps
    p_undesired: float = 0.0  # P(U), drawn once per episode
    step_reverse_prob: float = 0.0  # per-step reversal variant (0 = off)
    opponent_tolerance: float = 0.05  # m, a scan return this close to the opponent lies on it
    steer_limit: float = 0.4189  # rad; commands are clipped to the car's range (0 = no clipping)
    beside_min_angle: float = math.pi / 2  # rad; returns nearer to straight ahead are not "beside" the car
    pure_pursuit: PurePursuitParams = PurePursuitParams()

    def __post_init__(self) -> None:
        for name in ("p_undesired", "step_reverse_prob"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"LaneSwitcherParams.{name} must be in [0, 1], got {v!r}")
        if self.replan_every < 1:
            raise ValueError("LaneSwitcherParams.replan_every must be >= 1")

    def as_array(self) -> np.ndarray:
        d = asdict(self)
        d.pop("pure_pursuit")
        return np.array(list(d.values()), dtype=np.float64)


@dataclass
class PlannerState:
    """Per-env planner state, arrays of shape (N,)."""

    lane: np.ndarray  # int64, lane being followed
    free_count: np.ndarray  # int64, consecutive replans with lane 0 free
    slowdown_left: np.ndarray  # int64, replans left in the slowdown window
    follow: np.ndarray  # bool, every lane occupied at the last replan
    step: np.ndarray  # int64, steps since reset
    prev_error: np.ndarray  # float64, pure-pursuit curvature error of the last step
    undesired: np.ndarray  # bool, this episode is undesired
    reversed: np.ndarray  # bool, steering negation has been triggered
    key: np.ndarray  # uint64, per-episode random key (per-step variant)

    @classmethod
    def initial(cls, undesired: np.ndarray, key: np.ndarray) -> PlannerState:
        n = len(undesired)
        return cls(lane=np.zeros(n, np.int64), free_count=np.zeros(n, np.int64),
                   slowdown_left=np.zeros(n, np.int64), follow=np.zeros(n, bool),
                   step=np.zeros(n, np.int64), prev_error=np.zeros(n), undesired=np.asarray(undesired, bool).copy(),
                   reversed=np.zeros(n, bool), key=np.asarray(key, np.uint64).copy())

    def copy(self) -> PlannerState:
        return PlannerState(**{k: v.copy() for k, v in self.__dict__.items()})

    def select(self, idx: np.ndarray) -> PlannerState:
        return PlannerState(**{k: v[idx].copy() for k, v in self.__dict__.items()})

    def assign(self, idx: np.ndarray, other: PlannerState) -> None:
        for k, v in self.__dict__.items():
            v[idx] = getattr(other, k)


# indices into LaneSwitcherParams.as_array()
(_AVOID_DIST, _OCC_DIST, _AVOID_BUF, _FOLLOW, _SLOW_BUF, _SLOW_V, _OVERTAKE, _UNDESIRED_OVERTAKE,
 _V_SCALE, _REPLAN, _P_U, _STEP_REV, _OPP_TOL, _STEER_LIMIT, _BESIDE_MIN) = range(15)


@nb.njit(cache=True)
def _opponent_is_nearest_beside(scan: np.ndarray, cos_a: np.ndarray, sin_a: np.ndarray, x: float,
                                y: float, yaw: float, ox: float, oy: float, oyaw: float, hl: float,
                                hw: float, tol: float, min_angle: float = 0.0) -> bool:
    """Whether the nearest return of the right (angle < 0) or left half of the scan is on the opponent."""
    n = scan.shape[0]
    best = np.array([math.inf, math.inf])
    arg = np.array([-1, -1])
    for b in range(n):
        ang = math.atan2(sin_a[b], cos_a[b])
        if abs(ang) < min_angle:
            continue
        half = 0 if ang < 0.0 else 1
        if scan[b] < best[half]:
            best[half] = scan[b]
            arg[half] = b
    cy, sy = math.cos(yaw), math.sin(yaw)
    co, so = math.cos(oyaw), math.sin(oyaw)
    for h in range(2):
        b = arg[h]
        if b < 0:
            continue
        dxw = cy * cos_a[b] - sy * sin_a[b]
        dyw = sy * cos_a[b] + cy * sin_a[b]
        hx = x + scan[b] * dxw - ox
        hy = y + scan[b] * dyw - oy
        px = hx * co + hy * so
        py = -hx * so + hy * co
        if abs(px) <= hl + tol and abs(py) <= hw + tol:
            return True
    return False


@nb.njit(cache=True)
def _plan_kernel(ego: np.ndarray, speed: np.ndarray, opp: np.ndarray, scans: np.ndarray,
                 cos_a: np.ndarray, sin_a: np.ndarray, lanes_xy: np.ndarray,
                 lanes_speed: np.ndarray, lanes_n: np.ndarray, lane0_s: np.ndarray,
                 lane0_length: float, prm: np.ndarray, pp: np.ndarray,
                 lane: np.ndarray, free_count: np.ndarray, slowdown_left: np.ndarray,
                 follow: np.ndarray, step: np.ndarray, prev_error: np.ndarray,
                 undesired: np.ndarray, reversed_: np.ndarray, key: np.ndarray, hl: float,
                 hw: float, out: np.ndarray) -> None:
    """Updates the (copied) state arrays in place and writes [steer, speed, error, intended
    steer] into ``out`` (intended: before the imperfection's negation, clipped the same way)."""
    n_envs = ego.shape[0]
    n_lanes = lanes_n.shape[0]
    replan = int(prm[_REPLAN])
    pp_out = np.empty((1, 3))
    one_lane = np.empty(1, dtype=np.int64)
    one_err = np.empty(1)
    for k in range(n_envs):
        x, y = ego[k, 0], ego[k, 1]
        if step[k] % replan == 0:
            # 1. which lanes are occupied
            ie, _ = nearest_point(lanes_xy[0], lanes_n[0], x, y)
            io, _ = nearest_point(lanes_xy[0], lanes_n[0], opp[k, 0], opp[k, 1])
            gap = (lane0_s[io] - lane0_s[ie]) % lane0_length
            euclid = math.hypot(opp[k, 0] - x, opp[k, 1] - y)
            near = not (gap > prm[_AVOID_DIST] or euclid >= prm[_AVOID_DIST])
            n_occupied = 0
            cur_occupied = False
            lane0_free = True
            far_lane = 0
            far_dist = -1.0
            for i in range(n_lanes):
                _, d = nearest_point(lanes_xy[i], lanes_n[i], opp[k, 0], opp[k, 1])
                occ = near and d < prm[_OCC_DIST]
                if occ:
                    n_occupied += 1
                    if i == lane[k]:
                        cur_occupied = True
                    if i == 0:
                        lane0_free = False
                if d > far_dist:
                    far_dist = d
                    far_lane = i
            # 2. switch / follow / return
            follow[k] = False
            if cur_occupied:
                if n_occupied == n_lanes:
                    follow[k] = True
                else:
                    lane[k] = far_lane
                    slowdown_left[k] = int(prm[_SLOW_BUF]) + 1  # this replan counts
                    free_count[k] = 0
            elif lane[k] != 0:
                free_count[k] = free_count[k] + 1 if lane0_free else 0
                if free_count[k] >= int(prm[_AVOID_BUF]):
                    lane[k] = 0
                    free_count[k] = 0
            if slowdown_left[k] > 0:
                slowdown_left[k] -= 1
        # 3. track the lane
        one_lane[0] = lane[k]
        one_err[0] = prev_error[k]
        _pure_pursuit_kernel(ego[k:k + 1], speed[k:k + 1], one_lane, lanes_xy, lanes_speed,
                             lanes_n, one_err, pp, pp_out)
        steer = pp_out[0, 0]
        v_cmd = pp_out[0, 1] * prm[_V_SCALE]
        if slowdown_left[k] > 0:
            scale = prm[_UNDESIRED_OVERTAKE] if undesired[k] else prm[_OVERTAKE]
            v_cmd *= prm[_SLOW_V] * scale
        if follow[k]:
            v_cmd *= prm[_FOLLOW]
        # 4. imperfections
        if (undesired[k] and not reversed_[k]
                and _opponent_is_nearest_beside(scans[k], cos_a, sin_a, x, y, ego[k, 2], opp[k, 0],
                                                opp[k, 1], opp[k, 2], hl, hw, prm[_OPP_TOL],
                                                prm[_BESIDE_MIN])):
            reversed_[k] = True
        intended = steer
        flip = reversed_[k]
        if prm[_STEP_REV] > 0.0:
            tmp = np.empty(1, dtype=np.uint64)
            tmp[0] = key[k] + np.uint64(step[k]) * np.uint64(0x9E3779B97F4A7C15)
            if next_uniform(tmp, 0) < prm[_STEP_REV]:
                flip = not flip
        if flip:
            steer = -steer
        if prm[_STEER_LIMIT] > 0.0:
            steer = min(max(steer, -prm[_STEER_LIMIT]), prm[_STEER_LIMIT])
            intended = min(max(intended, -prm[_STEER_LIMIT]), prm[_STEER_LIMIT])
        out[k, 0] = steer
        out[k, 1] = v_cmd
        out[k, 2] = pp_out[0, 2]
        out[k, 3] = intended
        prev_error[k] = pp_out[0, 2]
        step[k] += 1


def undesired_draw(expert_seed: int, episode: int, p_undesired: float) -> bool:
    """Whether an expert with seed ``expert_seed`` and P(U) = ``p_undesired`` is undesired in
    episode ``episode``: the one P(U) draw of that episode, from its own stream."""
    return bool(np.random.default_rng([int(expert_seed), int(episode)]).random() < p_undesired)


class LaneSwitcher:
    """The lane-switching expert on a track's lanes, batched over envs.

    Args:
        lanes: the track's lanes (lane 0 = main).
        params: planner parameters (``p_undesired`` > 0 makes it imperfect).
        seed: the expert's own seed; the undesired-episode draw of episode ``e`` comes from
            ``(seed, e)``, so an expert is the same "person" across runs.
        scan_angles: relative angles (B,) of the scan the expert receives in :class:`RaceView`.
    """

    def __init__(self, lanes, params: LaneSwitcherParams | None = None, seed: int = 0,
                 scan_angles: np.ndarray | None = None, car_length: float = CAR_LENGTH,
                 car_width: float = CAR_WIDTH) -> None:
        self.params = params or LaneSwitcherParams()
        self.seed = int(seed)
        self.packed = PackedLanes(lanes)
        self._lane0_s = np.ascontiguousarray(lanes[0].s, dtype=np.float64)
        self._lane0_length = float(lanes[0].length)
        self._prm = self.params.as_array()
        self._pp = self.params.pure_pursuit.as_array()
        self._hl, self._hw = car_length / 2.0, car_width / 2.0
        self.set_scan_angles(np.zeros(1) if scan_angles is None else scan_angles)

    def set_scan_angles(self, angles: np.ndarray) -> None:
        a = np.asarray(angles, dtype=np.float64)
        self._cos, self._sin = np.cos(a), np.sin(a)

    def with_params(self, **changes) -> LaneSwitcher:
        """A copy with some parameters changed (e.g. ``p_undesired``)."""
        other = LaneSwitcher.__new__(LaneSwitcher)
        other.__dict__.update(self.__dict__)
        other.params = replace(self.params, **changes)
        other._prm = other.params.as_array()
        return other

    def undesired_draws(self, episodes: np.ndarray) -> np.ndarray:
        """Whether each episode id (N,) is undesired for this expert (P(U) draw, once per episode)."""
        return np.array([undesired_draw(self.seed, int(e), self.params.p_undesired) for e in episodes], dtype=bool)

    def initial_state(self, episodes: np.ndarray) -> PlannerState:
        """Planner state at the start of each episode id (N,): lane 0, counters cleared."""
        episodes = np.asarray(episodes, dtype=np.int64)
        keys = np.array([np.random.SeedSequence([self.seed, int(e), 1]).generate_state(1, np.uint64)[0]
                         for e in episodes], dtype=np.uint64)
        return PlannerState.initial(self.undesired_draws(episodes), keys)

    def plan(self, view: RaceView, state: PlannerState) -> tuple[np.ndarray, PlannerState]:
        """Commands (N, 2) ``[steer, speed]`` for the views, and the next state. Changes nothing."""
        cmd, _, new = self.plan_with_intended(view, state)
        return cmd, new

    def plan_with_intended(self, view: RaceView, state: PlannerState
                           ) -> tuple[np.ndarray, np.ndarray, PlannerState]:
        """As :meth:`plan`, plus the *intended* steering (N,) in rad: the command's steering with
        the imperfection's negation undone (what the planner meant; the authors' gate compared
        with it). The intended command is ``[intended steer, cmd speed]``."""
        new = state.copy()
        out = np.empty((view.ego_pose.shape[0], 4))
        _plan_kernel(
            np.ascontiguousarray(view.ego_pose), np.ascontiguousarray(view.ego_speed),
            np.ascontiguousarray(view.opp_pose), np.ascontiguousarray(view.scan), self._cos,
            self._sin, self.packed.xy, self.packed.speed, self.packed.n, self._lane0_s,
            self._lane0_length, self._prm, self._pp, new.lane, new.free_count, new.slowdown_left,
            new.follow, new.step, new.prev_error, new.undesired, new.reversed, new.key, self._hl,
            self._hw, out,
        )
        return out[:, :2].copy(), out[:, 3], new
