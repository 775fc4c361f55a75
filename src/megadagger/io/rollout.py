"""A small simulated two-car rollout (pure pursuit on lane 0) to export as a bag or test with.

Not the project's scenario machinery (``megadagger.scenarios``): a self-contained recording helper
so that bag export and the deployment round trip can be exercised without it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["pure_pursuit_rollout"]


def pure_pursuit_rollout(track: str = "twin-straights", *, steps: int = 100,
                         control_dt: float = 0.1, ego_speed_scale: float = 0.6,
                         opp_speed_scale: float = 0.4, gap_points: int = 60,
                         steer_bias: float = 0.0, seed: int = 0) -> dict[str, Any]:
    """Drive an ego and an opponent car with pure pursuit on the track's lane 0.

    The controllers run at the simulator rate (``dt`` = 0.01 s); one scan and the command issued
    with it are recorded every ``control_dt``.

    Args:
        track: built-in track name.
        steps: control steps recorded (one scan and one command each).
        control_dt: seconds per control step (10 Hz, as the authors' car node).
        ego_speed_scale, opp_speed_scale: multiply the lane's speed profile.
        gap_points: the opponent starts this many lane points ahead of the ego.
        steer_bias: rad added to the ego's steering (an "imperfect driver").
        seed: simulator noise seed.

    Returns:
        dict with ``times (T,)`` s, ``scans (T, 1080)`` m, ``drive (T, 2)`` [steer, speed] of the
        ego, ``ego_odom`` / ``opp_odom`` ``(T, 5)`` [x, y, yaw, v, yaw_rate], ``angles (1080,)``.
    """
    from megadagger.experts.pure_pursuit import PackedLanes, PurePursuitParams, pure_pursuit
    from megadagger.io.bags import odom_from_state
    from megadagger.sim import World
    from megadagger.tracks import load_track

    tr = load_track(track)
    lane = tr.lane(0)
    world = World(tr.map, 1, 2, seed=seed)
    n_pts = len(lane.xy)

    def pose(i: int) -> list[float]:
        i %= n_pts
        return [float(lane.xy[i, 0]), float(lane.xy[i, 1]), float(lane.heading[i])]

    world.reset(np.array([[pose(0), pose(gap_points)]]))
    packed = PackedLanes([lane])
    params = [PurePursuitParams(vel_scale=ego_speed_scale),
              PurePursuitParams(vel_scale=opp_speed_scale)]
    err = np.zeros(2)
    sub = max(1, round(control_dt / world.dt))
    scans, drive, ego, opp = [], [], [], []
    def command() -> np.ndarray:
        act = np.zeros((2, 2))
        for k in range(2):
            out = pure_pursuit(world.poses[0, k:k + 1], world.speeds[0, k:k + 1], packed,
                               np.zeros(1, np.int64), err[k:k + 1], params[k])
            err[k] = out[0, 2]
            act[k] = out[0, :2]
        act[0, 0] += steer_bias
        return act

    for _ in range(steps):
        scans.append(world.last.scans[0, 0].copy())
        ego.append(world.state[0, 0].copy())
        opp.append(world.state[0, 1].copy())
        act = command()
        drive.append(act[0].copy())
        for j in range(sub):
            world.step((act if j == 0 else command())[None])
    return {
        "times": np.arange(steps) * control_dt,
        "scans": np.asarray(scans, np.float32),
        "drive": np.asarray(drive, np.float64),
        "ego_odom": odom_from_state(np.asarray(ego)),
        "opp_odom": odom_from_state(np.asarray(opp)),
        "angles": world.angles.copy(),
    }
