"""Deployment on an F1TENTH car: ONNX export (:mod:`.onnx_export`), the node's scan-to-command
functions (:mod:`.drive`) and the ROS 2 node (:mod:`.ros_node`, needs ``rclpy``).

Importing this package needs neither ROS nor onnxruntime; :mod:`.onnx_export` needs torch and onnx.
"""

from .drive import (
    DriveConfig,
    NativePolicy,
    ObsSpec,
    OnnxPolicy,
    ScanError,
    Watchdog,
    check_scan,
    drive_config_for,
    preprocess_ranges,
    scan_to_command,
    shape_command,
    spec_from_policy,
)

__all__ = ["DriveConfig", "NativePolicy", "ObsSpec", "OnnxPolicy", "ScanError", "Watchdog",
           "check_scan", "drive_config_for", "preprocess_ranges", "scan_to_command",
           "shape_command", "spec_from_policy"]
