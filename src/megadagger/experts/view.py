"""What a racing expert sees at one step, for N envs at once."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["RaceView"]


@dataclass(frozen=True)
class RaceView:
    """The ego's view of the race in N envs.

    Attributes:
        ego_pose: (N, 3) x, y, yaw (m, rad).
        ego_speed: (N,) m/s.
        opp_pose: (N, 3) the opponent's pose.
        scan: (N, B) the ego's LiDAR ranges (m) at the expert's scan angles.
    """

    ego_pose: np.ndarray
    ego_speed: np.ndarray
    opp_pose: np.ndarray
    scan: np.ndarray

    def select(self, idx: np.ndarray | slice) -> RaceView:
        return RaceView(self.ego_pose[idx], self.ego_speed[idx], self.opp_pose[idx], self.scan[idx])
