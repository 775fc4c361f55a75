"""ROS 2 node ``megadagger-ros-drive``: ``/scan`` (sensor_msgs/LaserScan) -> policy ->
``/drive`` (ackermann_msgs/AckermannDriveStamped).

``rclpy`` and the message packages are imported only inside :func:`main`, so the rest of the
package works without ROS. All decisions are made by the plain functions of
:mod:`megadagger.deploy.drive` (tested without ROS); this module only wires them to topics.

Parameters (``ros2 run ... --ros-args -p name:=value``):

====================  ==========  ============================================================
``policy``            (required)  ``.onnx`` file from ``megadagger export``, or a policy directory
``backend``           ``auto``    ``onnx``, ``native`` (torch), or ``auto`` (by the path)
``speed_scale``       0.5         published speed = ``clip(v * speed_scale, min_speed, max_speed)``
``max_speed``         1.5         m/s (the authors: ``min(v/2, 1.5)``)
``min_speed``         0.0         m/s (0: never reverse)
``max_steer``         0.4189      rad, steering clip
``watchdog_timeout``  0.5         s without a scan -> zero speed published at ``watchdog_rate``
``watchdog_rate``     20.0        Hz
``angle_tol``         0.02        rad, tolerance of the scan angle checks
``scan_topic``        ``/scan``
``drive_topic``       ``/drive``
``takeover``          false       read ``/joy``: a person holding the dead-man drives (below)
``joy_topic``         ``/joy``    sensor_msgs/Joy
``intervention_topic``  (below)   std_msgs/Bool, default ``/megadagger/intervention``
``novice_topic``      (below)     the novice's command, default ``/megadagger/novice_drive``
``deadman_button``    4           button index held to take over (LB on common pads)
``takeover_button``   -1          a second takeover button (-1 none)
``steer_axis``        3           ``/joy`` axis for steering
``speed_axis``        1           ``/joy`` axis for speed
``joy_max_speed``     2.0         m/s, clip of the person's speed
``joy_timeout``       0.25        s; an older ``/joy`` counts as released
``joy_steer_scale``   0.34        rad at full stick
``joy_speed_scale``   2.0         m/s at full stick
====================  ==========  ============================================================

With ``takeover:=true`` (:mod:`megadagger.deploy.takeover`), every scan still runs the novice; the
command published on ``/drive`` is the person's while they hold the dead-man button, else the
novice's, and ``std_msgs/Bool`` on ``intervention_topic`` says which (the novice's own command
goes to ``novice_topic``). Record ``/scan /drive /megadagger/intervention /megadagger/novice_drive``
(plus odometry) and ``import-bag`` turns the drive into an HG-DAgger rollout.

A scan that fails the checks (length not 1080/1081, ``angle_min`` not ≈ -2.35 rad) or a
non-finite policy output gives a zero-speed command and a throttled error log.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

from .drive import (
    DriveConfig,
    NativePolicy,
    OnnxPolicy,
    PolicyFn,
    ScanError,
    Watchdog,
    drive_config_for,
    scan_to_command,
)
from .takeover import JoyConfig, JoyTakeover

__all__ = ["load_policy_fn", "main"]


def load_policy_fn(path: str, backend: str = "auto") -> PolicyFn:
    """``policy_fn`` for ``path``: an ``.onnx`` file (onnxruntime) or a policy directory (torch)."""
    if backend == "auto":
        backend = "onnx" if Path(path).suffix == ".onnx" else "native"
    if backend == "onnx":
        return OnnxPolicy(path)
    if backend == "native":
        return NativePolicy.load(path)
    raise ValueError(f"backend must be 'auto', 'onnx' or 'native', got {backend!r}")


def _parameter_defaults() -> dict[str, Any]:
    """The node's ROS parameters and their defaults (from :class:`DriveConfig` and :class:`JoyConfig`)."""
    d = DriveConfig()
    j = JoyConfig()
    return {
        "policy": "", "backend": "auto", "speed_scale": d.speed_scale,
        "max_speed": d.max_speed, "min_speed": d.min_speed, "max_steer": d.max_steer,
        "watchdog_timeout": d.watchdog_timeout, "watchdog_rate": 20.0,
        "angle_tol": d.angle_tol, "scan_topic": "/scan", "drive_topic": "/drive",
        "takeover": False, "joy_topic": "/joy",
        "intervention_topic": "/megadagger/intervention",
        "novice_topic": "/megadagger/novice_drive", "deadman_button": j.deadman_button,
        "takeover_button": j.takeover_button, "steer_axis": j.steer_axis,
        "speed_axis": j.speed_axis, "joy_steer_scale": j.steer_scale,
        "joy_speed_scale": j.speed_scale, "joy_max_speed": j.max_speed,
        "joy_timeout": j.joy_timeout,
    }


def _joy_config(g: dict[str, Any], config: DriveConfig) -> JoyConfig:
    """The joystick takeover's settings from the node's parameters ``g``; steering and the
    minimum speed are bounded like the policy's (``config``, a :class:`DriveConfig`)."""
    return JoyConfig(
        deadman_button=int(g["deadman_button"]),
        takeover_button=int(g["takeover_button"]), steer_axis=int(g["steer_axis"]),
        speed_axis=int(g["speed_axis"]), steer_scale=float(g["joy_steer_scale"]),
        speed_scale=float(g["joy_speed_scale"]), max_steer=config.max_steer,
        min_speed=config.min_speed, max_speed=float(g["joy_max_speed"]),
        joy_timeout=float(g["joy_timeout"]))


def main(argv: list[str] | None = None) -> int:
    """Run the node until shutdown. Without ROS 2 it prints what is missing and exits with 2."""
    try:
        import rclpy
        from ackermann_msgs.msg import AckermannDriveStamped
        from rclpy.node import Node
        from sensor_msgs.msg import Joy, LaserScan
        from std_msgs.msg import Bool
    except ImportError as e:
        print(f"megadagger-ros-drive needs ROS 2 (rclpy, sensor_msgs, ackermann_msgs): {e}.\n"
              "Source your ROS 2 installation (e.g. `source /opt/ros/humble/setup.bash`) in an "
              "environment where megadagger is installed, then run it again.", file=sys.stderr)
        sys.exit(2)

    class DriveNode(Node):  # type: ignore[misc]
        def __init__(self) -> None:
            super().__init__("megadagger_drive")
            p = _parameter_defaults()
            for name, default in p.items():
                self.declare_parameter(name, default)
            g = {name: self.get_parameter(name).value for name in p}
            if not g["policy"]:
                raise SystemExit("parameter 'policy' is required (an .onnx file or policy dir)")
            self.policy_fn = load_policy_fn(str(g["policy"]), str(g["backend"]))
            # scan lengths and angle_min from the policy's observation spec (its card)
            self.config = drive_config_for(
                self.policy_fn, speed_scale=float(g["speed_scale"]),
                max_speed=float(g["max_speed"]), min_speed=float(g["min_speed"]),
                max_steer=float(g["max_steer"]), angle_tol=float(g["angle_tol"]),
                watchdog_timeout=float(g["watchdog_timeout"]))
            lengths = self.config.accepted_beams
            self.watchdog = Watchdog(self.config.watchdog_timeout)
            self.pub = self.create_publisher(AckermannDriveStamped, str(g["drive_topic"]), 10)
            self.create_subscription(LaserScan, str(g["scan_topic"]), self.on_scan, 10)
            self.create_timer(1.0 / float(g["watchdog_rate"]), self.on_timer)
            self.stopped = True
            self.takeover = None
            if bool(g["takeover"]):
                self.takeover = JoyTakeover(_joy_config(g, self.config))
                self.create_subscription(Joy, str(g["joy_topic"]), self.on_joy, 10)
                self.pub_flag = self.create_publisher(Bool, str(g["intervention_topic"]), 10)
                self.pub_novice = self.create_publisher(AckermannDriveStamped,
                                                        str(g["novice_topic"]), 10)
                self.get_logger().info(
                    f"takeover: hold button {g['deadman_button']} on {g['joy_topic']} to drive; "
                    f"flag on {g['intervention_topic']}")
            self.get_logger().info(
                f"policy {g['policy']} ({type(self.policy_fn).__name__}), scans of "
                f"{'/'.join(map(str, lengths))} beams on {g['scan_topic']} -> {g['drive_topic']}, "
                f"speed = clip(v*{self.config.speed_scale}, {self.config.min_speed}, "
                f"{self.config.max_speed})")

        def publish(self, steer: float, speed: float, pub: Any = None) -> None:
            msg = AckermannDriveStamped()
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.header.frame_id = "base_link"
            msg.drive.steering_angle = float(steer)
            msg.drive.speed = float(speed)
            (pub or self.pub).publish(msg)

        def on_joy(self, joy: Any) -> None:
            self.takeover.on_joy(joy.axes, joy.buttons, time.monotonic())

        def on_scan(self, scan: Any) -> None:
            self.watchdog.feed(time.monotonic())
            try:
                steer, speed = scan_to_command(scan.ranges, scan.angle_min, scan.angle_max,
                                               scan.angle_increment, self.policy_fn, self.config)
            except ScanError as e:
                self.get_logger().error(f"{e}; publishing zero speed",
                                        throttle_duration_sec=1.0)
                steer, speed = 0.0, 0.0
            self.stopped = False
            if self.takeover is not None:
                self.publish(steer, speed, self.pub_novice)
                steer, speed, person = self.takeover.select((steer, speed), time.monotonic())
                self.pub_flag.publish(Bool(data=bool(person)))
            self.publish(steer, speed)

        def on_timer(self) -> None:
            if self.watchdog.expired(time.monotonic()):
                if not self.stopped:
                    self.get_logger().warning(
                        f"no scan for {self.config.watchdog_timeout} s; publishing zero speed")
                self.stopped = True
                self.publish(0.0, 0.0)

    rclpy.init(args=argv)
    node = DriveNode()
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.publish(0.0, 0.0)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
