"""Domain-agnostic interactive imitation learning (BC, DAgger, HG-DAgger, MEGA-DAgger, IWR,
EnsembleDAgger, ThriftyDAgger, ILEED-style expert reliabilities).

Imports nothing from the racing packages; tasks plug in through :mod:`.interfaces`.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .checkpoint import (
        Checkpoint,
        CheckpointError,
        CheckpointWarning,
        check_resumable,
        checkpoint_history,
        checkpoint_rollouts,
        find_checkpoint,
    )
    from .collect import RolloutData, collect_rollout
    from .conflict import ConflictReport, ResolutionResult, resolve_conflicts
    from .data_filter import SafetyFilter, beta_cut, random_truncation
    from .dataset import Dataset, DatasetError, Relabel, Status
    from .ensemble import EnsemblePolicy, EnsembleTrainer, ensemble_disagreement, load_any_policy
    from .gate import (
                       AlwaysExpert,
                       BetaMixture,
                       CallableGate,
                       ConstantSchedule,
                       ControlRule,
                       ExponentialSchedule,
                       InterventionGate,
                       LinearSchedule,
                       NoveltyGate,
                       ThresholdGate,
                       novelty_threshold,
                   resolve_gate_thresholds,
    )
    from .gym_task import GymnasiumTask, GymTaskError
    from .interfaces import ActionPolicy, Extra, InteractiveTask, StepResult
    from .loop import LiveRollouts, RolloutSource, RunState, TrainingResult, run_training, start_run
    from .merge import merge_rollout
    from .methods import (
        METHODS,
        MethodConfig,
        MethodConfigError,
        config_for_task,
        expert_for_rollout,
        method_config,
        prepare_method,
    )
    from .policy import MLPPolicy, PolicyLoadError
    from .toy import CorridorTask, evaluate_policy
    from .trainer import Trainer, intervention_weights

# names are imported on first use (PEP 562), so `import megadagger.il.methods` or the CLI's
# `--help` do not load torch. The one list of the public names: name -> submodule (the
# TYPE_CHECKING imports above repeat it for type checkers; a test keeps the two equal)
_LAZY: dict[str, str] = {
    "ActionPolicy": "interfaces",
    "AlwaysExpert": "gate",
    "BetaMixture": "gate",
    "CallableGate": "gate",
    "Checkpoint": "checkpoint",
    "CheckpointError": "checkpoint",
    "CheckpointWarning": "checkpoint",
    "ConflictReport": "conflict",
    "ConstantSchedule": "gate",
    "ControlRule": "gate",
    "CorridorTask": "toy",
    "Dataset": "dataset",
    "DatasetError": "dataset",
    "ExponentialSchedule": "gate",
    "Extra": "interfaces",
    "GymTaskError": "gym_task",
    "GymnasiumTask": "gym_task",
    "InteractiveTask": "interfaces",
    "EnsemblePolicy": "ensemble",
    "EnsembleTrainer": "ensemble",
    "InterventionGate": "gate",
    "NoveltyGate": "gate",
    "LinearSchedule": "gate",
    "LiveRollouts": "loop",
    "METHODS": "methods",
    "MLPPolicy": "policy",
    "MethodConfig": "methods",
    "MethodConfigError": "methods",
    "PolicyLoadError": "policy",
    "Relabel": "dataset",
    "ResolutionResult": "conflict",
    "RolloutData": "collect",
    "RolloutSource": "loop",
    "RunState": "loop",
    "SafetyFilter": "data_filter",
    "Status": "dataset",
    "StepResult": "interfaces",
    "ThresholdGate": "gate",
    "Trainer": "trainer",
    "TrainingResult": "loop",
    "beta_cut": "data_filter",
    "check_resumable": "checkpoint",
    "checkpoint_history": "checkpoint",
    "checkpoint_rollouts": "checkpoint",
    "collect_rollout": "collect",
    "ensemble_disagreement": "ensemble",
    "load_any_policy": "ensemble",
    "novelty_threshold": "gate",
    "config_for_task": "methods",
    "evaluate_policy": "toy",
    "expert_for_rollout": "methods",
    "find_checkpoint": "checkpoint",
    "intervention_weights": "trainer",
    "merge_rollout": "merge",
    "method_config": "methods",
    "prepare_method": "methods",
    "random_truncation": "data_filter",
    "resolve_conflicts": "conflict",
    "resolve_gate_thresholds": "gate",
    "run_training": "loop",
    "start_run": "loop",
}

__all__ = sorted(_LAZY)  # the public names are the lazy table's keys (tests/test_il_init.py)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
