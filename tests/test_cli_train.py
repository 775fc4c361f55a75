"""``megadagger train`` through typer's CliRunner: outputs, resume after a kill, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from megadagger.cli.main import app

runner = CliRunner()
BASE = ("train", "--track", "twin-straights", "--experts", "2", "--updates-per-round", "5",
        "--seed", "3")


def train(out, *extra: str):
    return runner.invoke(app, [*BASE, "--out", str(out), *extra])


def log_rollouts(out) -> list[int]:
    return [json.loads(line)["rollout"] for line in (out / "log.jsonl").read_text().splitlines()]


def test_train_writes_config_log_dataset_policy(tmp_path):
    out = tmp_path / "run"
    r = train(out, "--method", "mega-dagger", "--rollouts", "4", "--checkpoint-every", "2")
    assert r.exit_code == 0, r.output
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["method"] == "mega-dagger" and cfg["seed"] == 3
    assert cfg["expert_seeds"] == [5392, 6313] and cfg["p_undesired"] == 0.5
    assert cfg["method_config"]["updates_per_round"] == 5
    assert cfg["method_config"]["use_resolver"] is True
    assert cfg["method_config"]["gate_thresholds"] == [0.1, 1.0]  # resolved: the racing task's
    for pkg in ("numpy", "torch", "megadagger"):
        assert pkg in cfg["versions"]
    assert "git_commit" in cfg
    assert log_rollouts(out) == [0, 1, 2, 3]
    rec = json.loads((out / "log.jsonl").read_text().splitlines()[0])
    for key in ("expert_id", "outcome", "num_steps", "num_kept", "loss", "resolver", "wall_s"):
        assert key in rec
    assert [json.loads(x)["expert_id"] for x in (out / "log.jsonl").read_text().splitlines()] \
        == [0, 1, 0, 1]  # round-robin over the 2 experts
    assert (out / "checkpoints" / "latest").read_text().strip() == "rollout-0000004"
    assert (out / "checkpoints" / "rollout-0000002").is_dir()
    from megadagger.il import Dataset, MLPPolicy

    ds = Dataset.load(out / "dataset.parquet")
    assert len(ds.rollouts) == 4 and len(ds) > 0
    assert list(ds.extras) == ["pose"] and np.isfinite(ds.column("pose")).all()
    pol = MLPPolicy.load(out / "policy")
    assert pol.obs_dim == 108 and pol.act_dim == 2
    assert "replaced_conflict" in r.output  # the summary names filtered / replaced samples


def test_resume_after_a_kill_equals_an_uninterrupted_run(tmp_path):
    full, part = tmp_path / "full", tmp_path / "part"
    r = train(full, "--method", "hg-dagger", "--rollouts", "4", "--checkpoint-every", "2")
    assert r.exit_code == 0, r.output
    r = train(part, "--method", "hg-dagger", "--rollouts", "2", "--checkpoint-every", "2")
    assert r.exit_code == 0, r.output
    # simulate a kill during rollout 3: rollout 2 was logged but never checkpointed, and the
    # last line was cut mid-write
    with (part / "log.jsonl").open("a") as f:
        f.write(json.dumps({"rollout": 2, "outcome": "bogus"}) + "\n" + '{"rollout": 3, "ou')
    r = train(part, "--method", "hg-dagger", "--rollouts", "4", "--checkpoint-every", "2")
    assert r.exit_code == 0, r.output
    assert "resuming" in r.output
    assert log_rollouts(part) == [0, 1, 2, 3]
    a = [json.loads(x) for x in (full / "log.jsonl").read_text().splitlines()]
    b = [json.loads(x) for x in (part / "log.jsonl").read_text().splitlines()]
    for ra, rb in zip(a, b, strict=True):
        assert ra["outcome"] == rb["outcome"] and ra["num_steps"] == rb["num_steps"]
    from megadagger.il import MLPPolicy

    pa, pb = MLPPolicy.load(full / "policy"), MLPPolicy.load(part / "policy")
    for (ka, va), (kb, vb) in zip(pa.state_dict().items(), pb.state_dict().items(), strict=True):
        assert ka == kb
        np.testing.assert_array_equal(va.numpy(), vb.numpy())


def test_resume_refuses_a_different_config_and_no_resume_starts_over(tmp_path):
    out = tmp_path / "run"
    assert train(out, "--method", "bc", "--rollouts", "2").exit_code == 0
    r = train(out, "--method", "dagger", "--rollouts", "2")
    assert r.exit_code == 1
    assert "name ('bc' there, 'dagger' here)" in " ".join(r.output.split()), r.output
    # the refused resume changed nothing: the directory still describes the bc run
    assert json.loads((out / "config.json").read_text())["method"] == "bc"
    assert log_rollouts(out) == [0, 1]
    r = train(out, "--method", "dagger", "--rollouts", "2", "--no-resume")
    assert r.exit_code == 0, r.output
    assert json.loads((out / "config.json").read_text())["method"] == "dagger"
    assert log_rollouts(out) == [0, 1]


@pytest.mark.parametrize(("args", "needle"), [
    (("--method", "nope", "--rollouts", "1"), "unknown method 'nope'"),
    (("--experts", "7", "--rollouts", "1"), "--experts must be in 1..5"),
    (("--experts", "2", "--expert-seeds", "1,x", "--rollouts", "1"), "comma-separated integers"),
    (("--experts", "2", "--expert-seeds", "1,2,3", "--rollouts", "1"), "3 seeds given"),
    (("--p-undesired", "2", "--rollouts", "1"), "--p-undesired"),
])
def test_bad_train_arguments(tmp_path, args, needle):
    r = runner.invoke(app, ["train", "--track", "twin-straights", "--out", str(tmp_path / "x"),
                            *args])
    assert r.exit_code != 0
    assert needle in " ".join(r.output.replace("│", " ").split()), r.output
