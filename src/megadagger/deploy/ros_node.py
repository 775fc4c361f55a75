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
====================  ==========  ============================================================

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
    scan_to_command,
)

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


def main(argv: list[str] | None = None) -> int:
    """Run the node until shutdown. Without ROS 2 it prints what is missing and exits with 2."""
    try:
        import rclpy
        from ackermann_msgs.msg import AckermannDriveStamped
        from rclpy.node import Node
        from sensor_msgs.msg import LaserScan
    except ImportError as e:
        print(f"megadagger-ros-drive needs ROS 2 (rclpy, sensor_msgs, ackermann_msgs): {e}.\n"
              "Source your ROS 2 installation (e.g. `source /opt/ros/humble/setup.bash`) in an "
              "environment where megadagger is installed, then run it again.", file=sys.stderr)
        sys.exit(2)

    class DriveNode(Node):  # type: ignore[misc]
        def __init__(self) -> None:
            super().__init__("megadagger_drive")
            d = DriveConfig()
            p = {
                "policy": "", "backend": "auto", "speed_scale": d.speed_scale,
                "max_speed": d.max_speed, "min_speed": d.min_speed, "max_steer": d.max_steer,
                "watchdog_timeout": d.watchdog_timeout, "watchdog_rate": 20.0,
                "angle_tol": d.angle_tol, "scan_topic": "/scan", "drive_topic": "/drive",
            }
            for name, default in p.items():
                self.declare_parameter(name, default)
            g = {name: self.get_parameter(name).value for name in p}
            if not g["policy"]:
                raise SystemExit("parameter 'policy' is required (an .onnx file or policy dir)")
            self.policy_fn = load_policy_fn(str(g["policy"]), str(g["backend"]))
            lengths = getattr(self.policy_fn, "input_lengths", d.accepted_beams)
            self.config = DriveConfig(
                speed_scale=float(g["speed_scale"]), max_speed=float(g["max_speed"]),
                min_speed=float(g["min_speed"]), max_steer=float(g["max_steer"]),
                angle_tol=float(g["angle_tol"]), accepted_beams=tuple(lengths),
                watchdog_timeout=float(g["watchdog_timeout"]))
            self.watchdog = Watchdog(self.config.watchdog_timeout)
            self.pub = self.create_publisher(AckermannDriveStamped, str(g["drive_topic"]), 10)
            self.create_subscription(LaserScan, str(g["scan_topic"]), self.on_scan, 10)
            self.create_timer(1.0 / float(g["watchdog_rate"]), self.on_timer)
            self.stopped = True
            self.get_logger().info(
                f"policy {g['policy']} ({type(self.policy_fn).__name__}), scans of "
                f"{'/'.join(map(str, lengths))} beams on {g['scan_topic']} -> {g['drive_topic']}, "
                f"speed = clip(v*{self.config.speed_scale}, {self.config.min_speed}, "
                f"{self.config.max_speed})")

        def publish(self, steer: float, speed: float) -> None:
            msg = AckermannDriveStamped()
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.header.frame_id = "base_link"
            msg.drive.steering_angle = float(steer)
            msg.drive.speed = float(speed)
            self.pub.publish(msg)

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
