"""People as experts: live takeover in the simulator (``megadagger drive``), simulated operators.

Racing-side package (it may import the scenario and pygame); the learning core
(:mod:`megadagger.il`) sees only an :class:`~megadagger.il.InteractiveTask` and a control rule.
pygame is imported only when a window or a keyboard/gamepad is used (extra ``[humans]``).
"""

from .operators import OperatorInput, TakeoverRule, VirtualOperator, operator_seed, parse_input
from .session import (
    DriveOptions,
    OperatorGate,
    OperatorTask,
    drive_episodes,
    effort,
    make_operator,
    takeovers,
)

__all__ = ["DriveOptions", "OperatorGate", "OperatorInput", "OperatorTask", "TakeoverRule",
           "VirtualOperator", "drive_episodes", "effort", "make_operator", "operator_seed",
           "parse_input", "takeovers"]
