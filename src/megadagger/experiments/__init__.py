"""Every result of the paper as a declarative protocol, run in parallel (locally or on Ray),
resumable, with a tidy results table and a report side by side with the paper."""

from megadagger.experiments.protocol import (
    EXPERIMENT_KINDS,
    Protocol,
    ProtocolError,
    builtin_protocols,
    load_protocol,
)
from megadagger.experiments.runner import DEFAULT_EXPERIMENTS, UnitFailed, plan_units, reproduce

__all__ = [
    "DEFAULT_EXPERIMENTS",
    "EXPERIMENT_KINDS",
    "Protocol",
    "ProtocolError",
    "UnitFailed",
    "builtin_protocols",
    "load_protocol",
    "plan_units",
    "reproduce",
]
