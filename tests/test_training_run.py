"""The one owner of a training-run directory (experiments.training_run.TrainingRun): layout,
fresh start, resume (log repaired to the checkpoint, the resumed start recorded), pruning; and
``megadagger train`` and the experiment units write the same kind of directory through it."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from megadagger.cli.main import app
from megadagger.experiments.training_run import TrainingRun
from megadagger.il import METHODS, CorridorTask, run_training

CFG = METHODS["hg-dagger"].with_(updates_per_round=5, max_steps=40, hidden=(8,))


class Stop(Exception):
    pass


def train(run: TrainingRun, n: int, stop_at: int | None = None):
    def stop(done, policy, record):
        if done == stop_at:
            raise Stop

    with run.logging(stop) as cb:
        return run_training(CorridorTask(p_undesired=0.2), CFG, n, seed=1,
                            checkpoint_dir=run.checkpoint_dir, checkpoint_every=2, callback=cb)


def records(run: TrainingRun) -> list[dict]:
    return [json.loads(x) for x in run.log_path.read_text().splitlines()]


def test_fresh_resume_and_start_over(tmp_path):
    run = TrainingRun(tmp_path / "r", keep_checkpoints=2)
    assert run.begin({"what": "toy"}, resume=True) == 0
    cfg = json.loads(run.config_path.read_text())
    assert cfg["what"] == "toy" and "git_commit" in cfg and "numpy" in cfg["versions"]
    assert "resumed_from" not in cfg
    with pytest.raises(Stop):
        train(run, 6, stop_at=5)  # killed after rollout 5 was logged, before its checkpoint
    assert [r["rollout"] for r in records(run)] == [0, 1, 2, 3, 4]
    # only the two newest checkpoints are kept
    assert sorted(p.name for p in run.checkpoint_dir.glob("rollout-*")) == \
        ["rollout-0000002", "rollout-0000004"]
    first_start = cfg["started"]
    run2 = TrainingRun(tmp_path / "r", keep_checkpoints=2)
    assert run2.begin({"what": "toy"}, resume=True) == 4  # rollout 5 is replayed
    assert [r["rollout"] for r in records(run2)] == [0, 1, 2, 3]
    cfg2 = json.loads(run2.config_path.read_text())
    assert cfg2["resumed_from"] == first_start and cfg2["resumed_at_rollout"] == 4
    res = train(run2, 6)
    assert [r["rollout"] for r in records(run2)] == [0, 1, 2, 3, 4, 5]
    assert sorted(p.name for p in run2.checkpoint_dir.glob("rollout-*")) == \
        ["rollout-0000004", "rollout-0000006"]
    # the same as an uninterrupted run, record for record (wall times aside)
    ref_run = TrainingRun(tmp_path / "ref")
    ref_run.begin({"what": "toy"}, resume=True)
    ref = train(ref_run, 6)
    strip = [{k: v for k, v in r.items() if k != "wall_s"} for r in records(ref_run)]
    assert [{k: v for k, v in r.items() if k != "wall_s"} for r in records(run2)] == strip
    assert all(isinstance(r["wall_s"], float) and r["wall_s"] >= 0 for r in records(ref_run))
    assert len(res.dataset) == len(ref.dataset)
    # starting over deletes the checkpoints, the log and the named outputs
    (tmp_path / "r" / "policy").mkdir()
    assert run2.begin({"what": "toy"}, resume=False, outputs=("policy",)) == 0
    assert not run2.checkpoint_dir.exists() and not run2.log_path.exists()
    assert not (tmp_path / "r" / "policy").exists()


def test_cli_and_unit_directories_have_the_same_layout(tmp_path):
    from megadagger.experiments.protocol import load_protocol
    from megadagger.experiments.runner import plan_units
    from megadagger.experiments.units import run_unit, unit_dir

    out = tmp_path / "cli"
    r = CliRunner().invoke(app, ["train", "--method", "hg-dagger", "--track", "twin-straights",
                                 "--rollouts", "2", "--updates-per-round", "3", "--out", str(out)])
    assert r.exit_code == 0, r.output
    p = load_protocol("method-comparison", "tiny", overrides={
        "methods": ["hg-dagger"], "tracks": ["twin-straights"], "trials": 1,
        "training.rollouts": 2, "training.updates_per_round": 3, "evaluation.rollouts": 2})
    (unit,) = [pu.unit for pu in plan_units(p) if pu.unit.kind == "train"]
    run_unit(unit.to_json(), str(tmp_path / "rep"))
    d = unit_dir(tmp_path / "rep", unit.uid)
    a, b = json.loads((out / "config.json").read_text()), json.loads((d / "config.json").read_text())
    for key in ("method_config", "versions", "git_commit", "started"):
        assert key in a and key in b
    assert a["method_config"] == b["method_config"]
    la = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    lb = [json.loads(x) for x in (d / "log.jsonl").read_text().splitlines()]
    assert [list(x) for x in la] == [list(x) for x in lb]  # same fields, same order
    assert [x["outcome"] for x in la] == [x["outcome"] for x in lb]  # and the same run
