"""The node's plain functions: preprocessing, scan checks, command shaping, watchdog, no-ROS main."""

from __future__ import annotations

import importlib.util
import math

import numpy as np
import pytest

from megadagger.deploy.drive import (
    DriveConfig,
    ObsSpec,
    ScanError,
    Watchdog,
    check_scan,
    preprocess_ranges,
    scan_to_command,
)

SIM = (-2.35, 2.35, 4.7 / 1079)  # simulator LaserScan angles
HOKUYO = (-2.356194496154785, 2.356194496154785, 0.004363323096185923)  # UST-10LX, 1081 beams


def test_preprocess_selects_every_tenth_beam_of_1080():
    r = np.arange(1080, dtype=np.float32) / 100.0
    obs = preprocess_ranges(r)
    assert obs.shape == (108,)
    np.testing.assert_array_equal(obs, np.array([i * 10 / 100.0 for i in range(108)], np.float32))


def test_preprocess_drops_first_beam_of_1081():
    r = np.arange(1081, dtype=np.float32) / 100.0
    obs = preprocess_ranges(r)
    np.testing.assert_array_equal(obs, np.array([(1 + i * 10) / 100.0 for i in range(108)],
                                                np.float32))


def test_preprocess_non_finite_and_clip_follow_rep117():
    r = np.full(1080, 5.0, np.float32)
    r[0], r[10], r[20], r[30], r[40] = np.nan, np.inf, -np.inf, 45.0, -1.0
    obs = preprocess_ranges(r)
    assert obs[:5].tolist() == [30.0, 30.0, 0.0, 30.0, 0.0]
    assert np.all(obs[5:] == 5.0)


@pytest.mark.parametrize("n", [1079, 1082, 108, 0])
def test_preprocess_rejects_other_lengths(n):
    with pytest.raises(ScanError, match=f"{n} ranges"):
        preprocess_ranges(np.ones(n))


def test_obs_spec_from_card_defaults_and_consistency():
    from megadagger.car import ObservationSpecWarning

    with pytest.warns(ObservationSpecWarning):  # cards without a layout: the old rule, warned
        assert ObsSpec.from_card({"dim": 108}, 108) == ObsSpec()
        spec = ObsSpec.from_card({"dim": 54, "num_beams": 1080}, 54)
    assert spec.step == 20 and spec.indices()[-1] == 1060
    with pytest.raises(ValueError, match="dim 108 != the policy's obs_dim 54"):
        ObsSpec.from_card({"dim": 108}, 54)


def test_check_scan_accepts_sim_and_hokuyo():
    cfg = DriveConfig()
    check_scan(1080, *SIM, cfg)
    check_scan(1081, *HOKUYO, cfg)


def test_check_scan_errors():
    cfg = DriveConfig()
    with pytest.raises(ScanError, match="1080 or 1081"):
        check_scan(720, *SIM, cfg)
    with pytest.raises(ScanError, match="angle_min"):
        check_scan(1080, -math.pi, math.pi, 2 * math.pi / 1079, cfg)
    with pytest.raises(ScanError, match="inconsistent"):
        check_scan(1080, -2.35, 2.35, 0.5 * 4.7 / 1079, cfg)
    with pytest.raises(ScanError, match="not usable"):
        check_scan(1080, -2.35, 2.35, 0.0, cfg)


def constant(action):
    return lambda ranges: np.asarray(action, np.float32)


@pytest.mark.parametrize(("raw", "expected"), [
    ((0.1, 2.0), (0.1, 1.0)),  # v/2
    ((0.1, 4.0), (0.1, 1.5)),  # capped at 1.5
    ((1.0, 1.0), (0.4189, 0.5)),  # steering clipped
    ((-1.0, -3.0), (-0.4189, 0.0)),  # no reversing
])
def test_scan_to_command_speed_scaling_and_clips(raw, expected):
    steer, speed = scan_to_command(np.ones(1080), *SIM, constant(raw), DriveConfig())
    assert steer == pytest.approx(expected[0], abs=1e-6)
    assert speed == pytest.approx(expected[1], abs=1e-6)


def test_scan_to_command_parameters_and_policy_input():
    seen = {}

    def policy(r):
        seen["r"] = r
        return np.array([0.0, 3.0])

    cfg = DriveConfig(speed_scale=1.0, max_speed=2.5)
    ranges = list(np.linspace(1, 2, 1081))
    assert scan_to_command(ranges, *HOKUYO, policy, cfg) == (0.0, 2.5)
    assert seen["r"].dtype == np.float32 and seen["r"].shape == (1081,)


def test_scan_to_command_rejects_bad_output_and_shape():
    with pytest.raises(ScanError, match="finite"):
        scan_to_command(np.ones(1080), *SIM, constant((np.nan, 1.0)))
    with pytest.raises(ScanError, match="1000 ranges"):
        scan_to_command(np.ones(1000), *SIM, constant((0.0, 1.0)))


def test_watchdog():
    w = Watchdog(0.5)
    assert w.expired(0.0)
    w.feed(10.0)
    assert not w.expired(10.4)
    assert w.expired(10.6)
    w.feed(10.6)
    assert not w.expired(10.7)
    with pytest.raises(ValueError):
        Watchdog(0.0)


def test_drive_config_validation():
    with pytest.raises(ValueError):
        DriveConfig(min_speed=2.0, max_speed=1.0)
    with pytest.raises(ValueError):
        DriveConfig(speed_scale=-1.0)


@pytest.mark.skipif(importlib.util.find_spec("rclpy") is not None, reason="ROS 2 is installed")
def test_ros_node_main_without_ros_exits_nonzero(capsys):
    from megadagger.deploy import ros_node

    with pytest.raises(SystemExit) as exc:
        ros_node.main([])
    assert exc.value.code != 0
    assert "ROS 2" in capsys.readouterr().err


def test_load_policy_fn_backend_errors(tmp_path):
    from megadagger.deploy.ros_node import load_policy_fn

    with pytest.raises(ValueError, match="backend"):
        load_policy_fn(str(tmp_path), "tensorrt")
