"""scripts/collect_finished_units.py: what it copies out of a running results folder."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "collect_finished_units.py"


def _script():
    spec = importlib.util.spec_from_file_location("collect_finished_units", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _run_dir(tmp_path: Path) -> Path:
    run = tmp_path / "run"
    (run / "units").mkdir(parents=True)
    (run / "manifest.json").write_text("{}")
    (run / "runner.log").write_text("log\n")
    done = run / "units" / "train-a"
    for ck in (50, 100, 150):
        (done / "policies" / f"{ck:07d}").mkdir(parents=True)
        (done / "policies" / f"{ck:07d}" / "policy.json").write_text("{}")
    # checkpoint 50 is the unit's own best, 150 the final; 100 is neither
    cks = [{"checkpoint": 50, "overtake_rate": 0.6, "collision_rate": 0.1},
           {"checkpoint": 100, "overtake_rate": 0.4, "collision_rate": 0.1},
           {"checkpoint": 150, "overtake_rate": 0.5, "collision_rate": 0.1}]
    (done / "result.json").write_text(json.dumps({"checkpoints": cks}))
    (done / "log.jsonl").write_text("{}\n")
    running = run / "units" / "train-b"  # no result.json yet
    (running / "policies" / "0000050").mkdir(parents=True)
    return run


def test_copies_finished_units_with_their_final_and_own_best_policy_only(tmp_path) -> None:
    run, dest = _run_dir(tmp_path), tmp_path / "dest"
    assert _script().collect(run, dest) == ["train-a"]
    assert sorted(p.name for p in (dest / "units" / "train-a" / "policies").iterdir()) == ["0000050", "0000150"]
    assert (dest / "units" / "train-a" / "log.jsonl").is_file() and (dest / "manifest.json").is_file()
    assert not (dest / "units" / "train-b").exists()
    (dest / "units" / "train-a" / "log.jsonl").write_text("kept\n")
    assert _script().collect(run, dest) == []  # already there: left as it is
    assert (dest / "units" / "train-a" / "log.jsonl").read_text() == "kept\n"


def test_no_policies_copies_no_weights_and_a_folder_that_is_no_run_is_refused(tmp_path, capsys) -> None:
    run, dest = _run_dir(tmp_path), tmp_path / "dest"
    mod = _script()
    mod.main([str(run), str(dest), "--no-policies"])
    assert capsys.readouterr().out.split() == ["train-a"]
    assert not (dest / "units" / "train-a" / "policies").exists()
    assert (dest / "units" / "train-a" / "result.json").is_file()
    (run / "manifest.json").unlink()  # an existing folder that is no results folder
    with pytest.raises(SystemExit):
        mod.main([str(run), str(tmp_path / "dest2")])
    assert "no manifest.json" in capsys.readouterr().err
    assert not (tmp_path / "dest2").exists()
