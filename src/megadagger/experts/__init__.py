"""Racing experts: pure pursuit, the lane-switching overtaking planner and its imperfect versions.

Every expert is a pure function of (what the car sees, planner state), batched over envs, so it
can be asked "what would you command here?" at any state without side effects.
"""

from megadagger.experts.lane_switcher import (
    DEFAULT_EXPERT_SEEDS,
    LaneSwitcher,
    LaneSwitcherParams,
    PlannerState,
)
from megadagger.experts.pure_pursuit import PackedLanes, PurePursuitParams, pure_pursuit
from megadagger.experts.view import RaceView

__all__ = [
    "DEFAULT_EXPERT_SEEDS",
    "LaneSwitcher",
    "LaneSwitcherParams",
    "PackedLanes",
    "PlannerState",
    "PurePursuitParams",
    "RaceView",
    "pure_pursuit",
]
