"""A broken newest checkpoint: ``--resume`` falls back to the newest intact one (with a warning
naming what is broken) and ends bit-identical to an uninterrupted run; a log that lost records is
rebuilt from the checkpoint's history.

Three entry points, one fallback (``megadagger.il.checkpoint.find_checkpoint``): the library
(``run_training`` on the toy task), ``megadagger train`` and the experiment units.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from megadagger.il import (
    METHODS,
    CheckpointWarning,
    CorridorTask,
    Dataset,
    MLPPolicy,
    checkpoint_rollouts,
    find_checkpoint,
    run_training,
)
from megadagger.il.dataset import _SCALAR_COLUMNS


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """Tiny networks: one torch thread is several times faster than contended many."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


FAST = dict(updates_per_round=20, max_steps=60, hidden=(32, 32), train_every="rollout")


def _truncate_dataset(ck: Path) -> str:
    p = ck / "dataset.parquet"
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    return "dataset"


def _drop_trainer(ck: Path) -> str:
    (ck / "trainer.safetensors").unlink()
    return "trainer.safetensors"


def _garbage_state(ck: Path) -> str:
    (ck / "state.json").write_text('{"rollouts_done": 4, "seed": ')
    return "state.json"


def _dangling_latest(ck: Path) -> str:
    # the newest checkpoint directory is gone; `latest` still names it
    shutil.rmtree(ck)
    return "latest"


def _truncate_policy(ck: Path) -> str:
    p = ck / "policy" / "policy.safetensors"
    p.write_bytes(p.read_bytes()[:100])
    return "policy"


CORRUPTIONS = [_truncate_dataset, _drop_trainer, _garbage_state, _dangling_latest, _truncate_policy]


def assert_same_dataset(a: Dataset, b: Dataset) -> None:
    assert len(a) == len(b)
    for name in ("obs", "action", "original_action", "pose", *_SCALAR_COLUMNS):
        np.testing.assert_array_equal(a.column(name), b.column(name), err_msg=name)
    assert a.rollouts == b.rollouts


def assert_same_weights(p: torch.nn.Module, q: torch.nn.Module) -> None:
    sa, sb = p.state_dict(), q.state_dict()
    assert list(sa) == list(sb)
    for k in sa:
        assert torch.equal(sa[k].cpu(), sb[k].cpu()), k


# ---------------------------------------------------------------------------- library level

@pytest.fixture(scope="module")
def clean_run():
    cfg = METHODS["mega-dagger"].with_(**FAST)
    return cfg, run_training(CorridorTask(), cfg, 6, seed=4)


@pytest.mark.parametrize("corrupt", CORRUPTIONS, ids=lambda f: f.__name__.strip("_"))
def test_library_resume_skips_a_broken_newest_checkpoint(tmp_path, clean_run, corrupt):
    cfg, full = clean_run
    run_training(CorridorTask(), cfg, 4, seed=4, checkpoint_dir=tmp_path, checkpoint_every=2)
    assert (tmp_path / "latest").read_text() == "rollout-0000004"
    what = corrupt(tmp_path / "rollout-0000004")
    with pytest.warns(CheckpointWarning, match=r"rollout-0000004|latest") as rec:
        assert checkpoint_rollouts(tmp_path) == 2
        resumed = run_training(CorridorTask(), cfg, 6, seed=4, checkpoint_dir=tmp_path,
                               checkpoint_every=2)
    msg = " ".join(str(w.message) for w in rec)
    assert what in msg and "rollout-0000002" in msg, msg
    assert_same_weights(full.policy, resumed.policy)
    assert_same_dataset(full.dataset, resumed.dataset)
    assert json.dumps(full.history) == json.dumps(resumed.history)
    # the run went on and left an intact newest checkpoint
    assert find_checkpoint(tmp_path, warn=False).rollouts_done == 6


def test_library_every_checkpoint_broken_starts_from_scratch(tmp_path, clean_run):
    cfg, full = clean_run
    run_training(CorridorTask(), cfg, 4, seed=4, checkpoint_dir=tmp_path, checkpoint_every=2)
    _garbage_state(tmp_path / "rollout-0000004")
    _truncate_dataset(tmp_path / "rollout-0000002")
    with pytest.warns(CheckpointWarning, match="starting from scratch"):
        resumed = run_training(CorridorTask(), cfg, 6, seed=4, checkpoint_dir=tmp_path,
                               checkpoint_every=2)
    assert_same_weights(full.policy, resumed.policy)
    assert_same_dataset(full.dataset, resumed.dataset)


def test_an_intact_checkpoint_gives_no_warning(tmp_path, clean_run, recwarn):
    cfg, _ = clean_run
    run_training(CorridorTask(), cfg, 2, seed=4, checkpoint_dir=tmp_path, checkpoint_every=2)
    assert find_checkpoint(tmp_path).rollouts_done == 2
    assert not [w for w in recwarn if issubclass(w.category, CheckpointWarning)]


# ---------------------------------------------------------------------------- megadagger train

runner = CliRunner()
BASE = ("train", "--track", "twin-straights", "--experts", "2", "--updates-per-round", "5",
        "--seed", "3", "--method", "mega-dagger", "--checkpoint-every", "2")


def _train(out: Path, n: int):
    return runner.invoke(app_(), [*BASE, "--out", str(out), "--rollouts", str(n)])


def app_():
    from megadagger.cli.main import app

    return app


def _log(out: Path) -> list[dict]:
    recs = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    for r in recs:
        r.pop("wall_s")
    return recs


def test_cli_resume_after_each_corruption_is_bit_identical(tmp_path):
    full, part = tmp_path / "full", tmp_path / "part"
    assert _train(full, 4).exit_code == 0
    assert _train(part, 4).exit_code == 0
    ref_ds = Dataset.load(full / "dataset.parquet")
    ref_pol = MLPPolicy.load(full / "policy")
    ref_log = _log(full)
    newest = part / "checkpoints" / "rollout-0000004"
    for corrupt in CORRUPTIONS:
        # each time: break the newest checkpoint, resume (falls back to rollout 2, replays 3-4)
        what = corrupt(newest)
        (part / "dataset.parquet").unlink()
        r = _train(part, 4)
        assert r.exit_code == 0, r.output
        out = " ".join(r.output.split())
        assert "warning: broken checkpoint skipped" in out and what in out, out
        assert "resuming" in out and "from rollout 2" in out, out
        assert "Traceback" not in r.output
        assert_same_dataset(ref_ds, Dataset.load(part / "dataset.parquet"))
        assert_same_weights(ref_pol, MLPPolicy.load(part / "policy"))
        assert _log(part) == ref_log
        assert newest.is_dir()  # rewritten by the resumed run

    # the log lost its last record (cut by a kill) or was deleted: rebuilt from the checkpoint
    for damage in ("cut", "deleted"):
        log = part / "log.jsonl"
        if damage == "cut":
            lines = log.read_text().splitlines()
            log.write_text("\n".join(lines[:-1]) + "\n" + lines[-1][:25])
        else:
            log.unlink()
        r = _train(part, 4)
        assert r.exit_code == 0, r.output
        assert "rebuilt" in " ".join(r.output.split()), r.output
        rebuilt = _log(part)
        assert [x["rollout"] for x in rebuilt] == [0, 1, 2, 3]
        for a, b in zip(ref_log, rebuilt, strict=True):
            assert a == b


# ---------------------------------------------------------------------------- experiment units

def test_unit_resume_falls_back_to_the_older_checkpoint(tmp_path, monkeypatch):
    import megadagger.scenarios as scenarios
    from megadagger.experiments.protocol import load_protocol
    from megadagger.experiments.runner import plan_units
    from megadagger.experiments.units import run_unit, unit_dir

    p = load_protocol("method-comparison", "tiny",
                      overrides={"methods": ["hg-dagger"], "training.rollouts": 6,
                                 "evaluation.rollouts": 2})
    unit = next(u.unit for u in plan_units(p) if u.unit.kind == "train")
    ref = run_unit(unit.to_json(), str(tmp_path / "ref"))

    real = scenarios.evaluate
    calls = {"n": 0}

    def killed_at_the_third_checkpoint(*a, **kw):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*a, **kw)

    out = tmp_path / "out"
    monkeypatch.setattr(scenarios, "evaluate", killed_at_the_third_checkpoint)
    with pytest.raises(KeyboardInterrupt):
        run_unit(unit.to_json(), str(out))
    monkeypatch.setattr(scenarios, "evaluate", real)
    d = unit_dir(out, unit.uid)
    cks = sorted(x.name for x in (d / "checkpoints").glob("rollout-*"))
    assert cks == ["rollout-0000002", "rollout-0000004"]  # the two newest are kept
    _truncate_dataset(d / "checkpoints" / "rollout-0000004")
    (d / "log.jsonl").unlink()
    with pytest.warns(UserWarning) as rec:
        res = run_unit(unit.to_json(), str(out))
    msgs = [(w.category, str(w.message)) for w in rec]
    assert any(c is CheckpointWarning and "rollout-0000004: dataset" in m for c, m in msgs), msgs
    assert any("log.jsonl" in m and "rebuilt" in m for _, m in msgs), msgs
    for key in ("checkpoints", "dataset", "training_outcomes"):
        assert res[key] == ref[key], key
    def records(path):  # wall_s, the seconds a rollout took, is the one field that may differ
        return [{k: v for k, v in json.loads(x).items() if k != "wall_s"}
                for x in path.read_text().splitlines()]

    ref_log = records(unit_dir(tmp_path / "ref", unit.uid) / "log.jsonl")
    assert records(d / "log.jsonl") == ref_log and len(ref_log) == unit.spec["training"]["rollouts"]
