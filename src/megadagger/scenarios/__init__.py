"""The overtaking scenario: spawning, opponent, outcomes, safety/progress scores, evaluation."""

from megadagger.scenarios.controllers import (
    ExpertController,
    NonFiniteCommandError,
    PolicyController,
    make_expert,
)
from megadagger.scenarios.evaluate import EvaluationResult, evaluate, start_points, wilson_interval
from megadagger.scenarios.overtaking import OUTCOMES, OvertakingScenario, ScenarioParams
from megadagger.scenarios.safety import CBFParams, barrier, cbf_condition, transition_safety

__all__ = [
    "OUTCOMES",
    "CBFParams",
    "EvaluationResult",
    "ExpertController",
    "NonFiniteCommandError",
    "OvertakingScenario",
    "PolicyController",
    "ScenarioParams",
    "barrier",
    "cbf_condition",
    "evaluate",
    "make_expert",
    "start_points",
    "transition_safety",
    "wilson_interval",
]
