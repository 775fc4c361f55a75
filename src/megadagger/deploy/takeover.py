"""Takeover on the car: a person with a gamepad (``/joy``) overrides the novice (no ROS here).

The ROS 2 node (:mod:`megadagger.deploy.ros_node`) feeds every ``sensor_msgs/Joy`` message to
:meth:`JoyTakeover.on_joy` and asks :meth:`JoyTakeover.select` on every scan which command to
publish on ``/drive``:

* while the dead-man button (``deadman_button``, default 4 = LB on common pads; or the
  optional ``takeover_button``) is held in the latest ``/joy`` message, and that message is at
  most ``joy_timeout`` seconds old, the person drives: ``steer = steer_scale * axes[steer_axis]``
  and ``speed = speed_scale * axes[speed_axis]`` (defaults: axis 3 right stick horizontal,
  axis 1 left stick vertical, scales 0.34 rad and 2.0 m/s, those of the F1TENTH teleop
  configuration), clipped to ``±max_steer`` and ``[min_speed, max_speed]``;
* otherwise (released, or ``/joy`` silent for longer than ``joy_timeout``: a dead-man that
  stops arriving counts as released) the novice's command is published.

The answer carries the intervention flag that the node publishes as ``std_msgs/Bool`` on
``/megadagger/intervention`` beside ``/drive``; ``import-bag`` reads it back, so a drive on the
car imports as an HG-DAgger rollout (novice segments and corrections told apart).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["JoyConfig", "JoyTakeover"]


@dataclass(frozen=True)
class JoyConfig:
    """Gamepad mapping and limits of the person's command (all settable as ROS parameters)."""

    deadman_button: int = 4
    takeover_button: int = -1  # a second button that also takes over; -1 = none
    steer_axis: int = 3
    speed_axis: int = 1
    steer_scale: float = 0.34  # rad at full stick
    speed_scale: float = 2.0  # m/s at full stick
    max_steer: float = 0.4189
    min_speed: float = 0.0
    max_speed: float = 2.0
    joy_timeout: float = 0.25  # s

    def __post_init__(self) -> None:
        if self.deadman_button < 0:
            raise ValueError(f"deadman_button must be >= 0, got {self.deadman_button}")
        if self.steer_axis < 0 or self.speed_axis < 0:
            raise ValueError("steer_axis and speed_axis must be >= 0")
        if not (self.joy_timeout > 0 and self.max_steer > 0 and self.min_speed <= self.max_speed):
            raise ValueError(f"invalid takeover limits in {self}")


class JoyTakeover:
    """The dead-man takeover state machine (times in seconds of one monotonic clock)."""

    def __init__(self, config: JoyConfig | None = None) -> None:
        self.config = config or JoyConfig()
        self._t = -math.inf
        self._held = False
        self._cmd = (0.0, 0.0)

    def on_joy(self, axes: Sequence[float], buttons: Sequence[int], now_s: float) -> None:
        """Store one ``/joy`` message (its ``axes`` and ``buttons``) received at ``now_s``."""
        c = self.config

        def pressed(i: int) -> bool:
            return 0 <= i < len(buttons) and bool(buttons[i])

        def axis(i: int) -> float:
            v = float(axes[i]) if 0 <= i < len(axes) else 0.0
            return v if math.isfinite(v) else 0.0

        self._t = float(now_s)
        self._held = pressed(c.deadman_button) or pressed(c.takeover_button)
        steer = min(max(c.steer_scale * axis(c.steer_axis), -c.max_steer), c.max_steer)
        speed = min(max(c.speed_scale * axis(c.speed_axis), c.min_speed), c.max_speed)
        self._cmd = (steer, speed)

    def held(self, now_s: float) -> bool:
        """The person holds the dead-man and their ``/joy`` is fresh."""
        return self._held and (float(now_s) - self._t) <= self.config.joy_timeout

    def select(self, novice: tuple[float, float], now_s: float) -> tuple[float, float, bool]:
        """``(steer, speed, intervention)`` to publish now, given the novice's command."""
        if self.held(now_s):
            return self._cmd[0], self._cmd[1], True
        return float(novice[0]), float(novice[1]), False
