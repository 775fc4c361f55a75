"""Domain-agnostic interactive imitation learning (BC, DAgger, HG-DAgger, MEGA-DAgger).

Imports nothing from the racing packages; tasks plug in through :mod:`.interfaces`.
"""

from .checkpoint import (
    Checkpoint,
    CheckpointError,
    CheckpointWarning,
    checkpoint_history,
    find_checkpoint,
)
from .collect import RolloutData, collect_rollout
from .conflict import ConflictReport, ResolutionResult, resolve_conflicts
from .data_filter import SafetyFilter, beta_cut, random_truncation
from .dataset import Dataset, DatasetError, Relabel, Status
from .gate import (
                   AlwaysExpert,
                   BetaMixture,
                   CallableGate,
                   ConstantSchedule,
                   ControlRule,
                   ExponentialSchedule,
                   LinearSchedule,
                   ThresholdGate,
)
from .gym_task import GymnasiumTask, GymTaskError
from .interfaces import ActionPolicy, InteractiveTask, StepResult
from .methods import (
    METHODS,
    MethodConfig,
    TrainingResult,
    checkpoint_rollouts,
    expert_for_rollout,
    run_training,
)
from .policy import MLPPolicy, PolicyLoadError
from .toy import CorridorTask, evaluate_policy
from .trainer import Trainer

__all__ = [
    "ActionPolicy", "AlwaysExpert", "BetaMixture", "CallableGate", "Checkpoint", "CheckpointError",
    "CheckpointWarning", "ConflictReport",
    "ConstantSchedule", "ControlRule", "CorridorTask", "Dataset", "DatasetError",
    "ExponentialSchedule", "GymTaskError", "GymnasiumTask", "InteractiveTask", "LinearSchedule", "METHODS", "MLPPolicy",
    "MethodConfig", "PolicyLoadError", "Relabel", "ResolutionResult", "RolloutData",
    "SafetyFilter", "Status", "StepResult", "ThresholdGate", "Trainer", "TrainingResult",
    "beta_cut", "checkpoint_history", "checkpoint_rollouts", "collect_rollout", "evaluate_policy", "expert_for_rollout",
    "find_checkpoint", "random_truncation", "resolve_conflicts", "run_training",
]
