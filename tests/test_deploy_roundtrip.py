"""Round trip: simulated rollout -> bag -> dataset -> trained policy -> ONNX -> node function."""

from __future__ import annotations

import numpy as np

from megadagger.deploy.drive import (
    DriveConfig,
    NativePolicy,
    ObsSpec,
    OnnxPolicy,
    scan_to_command,
)
from megadagger.deploy.onnx_export import export_onnx, verify_onnx
from megadagger.il.policy import MLPPolicy
from megadagger.il.trainer import Trainer
from megadagger.io.bags import load_bag, read_bag, write_rollout_mcap
from megadagger.io.rollout import pure_pursuit_rollout


def test_rollout_bag_dataset_policy_onnx_node(tmp_path):
    r = pure_pursuit_rollout(steps=60, seed=1)
    bag = write_rollout_mcap(tmp_path / "run", r["times"], r["scans"], r["drive"],
                             r["ego_odom"], r["opp_odom"], r["angles"])
    ds = read_bag(bag, "pure-pursuit")
    ds.save(tmp_path / "ds.parquet")
    obs, act = ds.training_view()
    assert obs.shape == (60, 108)

    policy = MLPPolicy(normalization="scale", scale=1 / 30, obs_spec=ObsSpec().to_card())
    trainer = Trainer(policy, seed=0)
    first = trainer.update(obs, act, 20)
    last = trainer.update(obs, act, 300)
    assert last < 0.5 * first  # it learned something from the bag's labels
    policy.save(tmp_path / "policy")
    loaded = MLPPolicy.load(tmp_path / "policy")

    onnx_path = export_onnx(loaded, tmp_path / "policy.onnx").onnx_path
    data = load_bag(bag)
    assert verify_onnx(onnx_path, loaded, scans=data.ranges) <= 1e-5

    cfg = DriveConfig()
    angle_min, angle_max = float(r["angles"][0]), float(r["angles"][-1])
    inc = (angle_max - angle_min) / (r["angles"].size - 1)
    onnx_fn, torch_fn = OnnxPolicy(onnx_path), NativePolicy(loaded)
    cmds_onnx = np.array([scan_to_command(s, angle_min, angle_max, inc, onnx_fn, cfg)
                          for s in data.ranges])
    cmds_torch = np.array([scan_to_command(s, angle_min, angle_max, inc, torch_fn, cfg)
                           for s in data.ranges])
    np.testing.assert_allclose(cmds_onnx, cmds_torch, atol=1e-5)
    # the same commands, computed independently from the torch policy on ranges[::10]
    raw = policy.predict(np.clip(data.ranges[:, ::10], 0, 30))
    expected = np.stack([np.clip(raw[:, 0], -0.4189, 0.4189),
                         np.clip(raw[:, 1] * 0.5, 0.0, 1.5)], 1)
    np.testing.assert_allclose(cmds_onnx, expected, atol=1e-5)
    # a real car's 1081-beam scan (extra first beam) gives the same commands
    padded = np.concatenate([np.full((len(data.ranges), 1), 7.0, np.float32), data.ranges], 1)
    cmds_1081 = np.array([scan_to_command(s, angle_min - inc, angle_max, inc, onnx_fn, cfg)
                          for s in padded])
    np.testing.assert_allclose(cmds_1081, cmds_onnx, atol=1e-6)
