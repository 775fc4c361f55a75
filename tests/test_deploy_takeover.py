"""Takeover on the car without ROS: the dead-man logic of the node, and a bag with its topics."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from megadagger.cli.main import app
from megadagger.deploy.takeover import JoyConfig, JoyTakeover
from megadagger.il import Dataset, Status
from megadagger.il.offline import recorded_rollouts
from megadagger.io.bags import load_bag, write_rollout_mcap

pytest.importorskip("rosbags")


def joy(steer_axis=0.0, speed_axis=0.0, held=True, n_axes=6, n_buttons=8, button=4):
    axes = [0.0] * n_axes
    axes[3], axes[1] = steer_axis, speed_axis
    buttons = [0] * n_buttons
    if held and button < n_buttons:
        buttons[button] = 1
    return axes, buttons


def test_deadman_held_publishes_the_persons_scaled_clipped_command():
    tk = JoyTakeover()
    tk.on_joy(*joy(0.5, 0.75), now_s=10.0)
    assert tk.select((0.1, 1.0), 10.1) == pytest.approx((0.17, 1.5, True))  # 0.34*0.5, 2*0.75
    tk.on_joy(*joy(-2.0, 5.0), now_s=10.2)  # out-of-range axes are clipped
    s, v, flag = tk.select((0.1, 1.0), 10.2)
    assert flag and s == pytest.approx(-0.4189) and v == pytest.approx(2.0)
    tk.on_joy(*joy(0.0, -1.0), now_s=10.3)  # no reversing below min_speed 0
    assert tk.select((0.1, 1.0), 10.3)[1] == 0.0


def test_release_stale_joy_and_other_buttons_give_the_novice():
    tk = JoyTakeover(JoyConfig(joy_timeout=0.25, takeover_button=0))
    tk.on_joy(*joy(0.5, 0.5, held=False), now_s=1.0)
    assert tk.select((0.1, 1.0), 1.0) == (0.1, 1.0, False)
    tk.on_joy(*joy(0.5, 0.5), now_s=2.0)
    assert tk.select((0.1, 1.0), 2.25)[2] is True
    assert tk.select((0.1, 1.0), 2.26) == (0.1, 1.0, False)  # /joy went silent: released
    tk.on_joy(*joy(0.5, 0.5, button=0), now_s=3.0)  # the second takeover button
    assert tk.select((0.1, 1.0), 3.0)[2] is True
    tk.on_joy([float("nan")] * 2, [0] * 5 + [1], now_s=4.0)  # short arrays, NaN axes
    assert tk.select((0.1, 1.0), 4.0) == (0.1, 1.0, False)
    with pytest.raises(ValueError):
        JoyConfig(deadman_button=-1)


def _car_drive(n=30, seed=1):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.025  # 40 Hz scans
    scans = rng.uniform(0.8, 10.0, (n, 1081)).astype(np.float32)
    angles = -2.356194 + np.arange(1081) * 0.004363323
    novice = np.stack([np.linspace(-0.2, 0.2, n), np.full(n, 1.2)], 1)
    person = np.stack([np.full(n, 0.3), np.full(n, 0.9)], 1)
    flag = np.zeros(n, bool)
    flag[6:14] = True
    flag[20:23] = True
    # the node's rule: the person's command while held, else the novice's
    tk = JoyTakeover()
    drive = np.zeros((n, 2))
    for i in range(n):
        tk.on_joy(*joy(person[i, 0] / 0.34, person[i, 1] / 2.0, held=bool(flag[i])), t[i])
        s, v, f = tk.select(tuple(novice[i]), t[i])
        assert f == flag[i]
        drive[i] = s, v
    odom = np.stack([np.arange(n) * 0.03, np.zeros(n), np.zeros(n), np.full(n, 1.0),
                     np.zeros(n)], 1)
    return t, scans, drive, odom, angles, flag, novice, person


def test_bag_with_takeover_topics_imports_as_an_hg_dagger_rollout(tmp_path):
    t, scans, drive, odom, angles, flag, novice, person = _car_drive()
    bag = write_rollout_mcap(tmp_path / "car", t, scans, drive, odom, angles=angles,
                             intervention=flag, novice_drive=novice)
    data = load_bag(bag)
    np.testing.assert_array_equal(data.intervention, flag)
    np.testing.assert_allclose(data.novice_action, novice, atol=1e-6)
    out = tmp_path / "car.parquet"
    r = CliRunner().invoke(app, ["import-bag", str(bag), "--expert", "carol", "--out", str(out)])
    assert r.exit_code == 0, r.output
    ds = Dataset.load(out)
    np.testing.assert_array_equal(ds.column("expert_in_control"), flag)
    np.testing.assert_array_equal(ds.column("status") == Status.NOT_LABELLED, ~flag)
    np.testing.assert_allclose(ds.column("action")[flag], person[flag], atol=1e-6)
    rec = ds.rollouts[0]
    assert rec["mode"] == "takeover" and rec["takeovers"] == 2 and rec["person_steps"] == 11
    ros = recorded_rollouts(ds)  # what train --dataset learns from: the corrections only
    assert len(ros) == 1 and len(ros[0]) == 11
    np.testing.assert_allclose(ros[0].action, person[flag], atol=1e-6)
    # the training view of the file (docs/bags.md) excludes the novice's own steps
    assert ds.training_view()[0].shape[0] == 11


def test_plain_bag_is_unchanged(tmp_path):
    t, scans, drive, odom, angles, *_ = _car_drive()
    data = load_bag(write_rollout_mcap(tmp_path / "plain", t, scans, drive, odom, angles=angles))
    assert data.intervention is None and data.novice_action is None
    ds = Dataset(108, 2)
    from megadagger.io.bags import bag_to_dataset

    bag_to_dataset(data, "dave", ds)
    assert ds.column("expert_in_control").all() and (ds.column("status") == Status.KEPT).all()
    assert "mode" not in ds.rollouts[0]
