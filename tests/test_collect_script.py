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


def test_units_only_keeps_the_destinations_manifest_and_appends_only_the_copied_units_log_lines(tmp_path) -> None:
    """A run of another protocol (e.g. docs/results/leaders-first.yaml) sharing the destination
    run's units: its manifest must not replace the destination's, and of its log only the lines
    of the units copied are added (not its start lines, not a unit's whose id extends another's)."""
    run, dest = _run_dir(tmp_path), tmp_path / "dest"
    (run / "runner.log").write_text("t0 start: 2 units\nt1 done train-a in 5.0 s\nt2 done train-ab in 6.0 s\n")
    (dest / "units").mkdir(parents=True)
    (dest / "manifest.json").write_text('{"mine": true}')
    (dest / "runner.log").write_text("t start: 61 units\n")
    assert _script().main([str(run), str(dest), "--units-only"]) is None
    assert json.loads((dest / "manifest.json").read_text()) == {"mine": True}
    assert (dest / "runner.log").read_text().splitlines() == [
        "t start: 61 units", "t1 done train-a in 5.0 s (run by run, copied here)"]
    assert sorted(p.name for p in (dest / "units" / "train-a" / "policies").iterdir()) == ["0000050", "0000150"]
    assert _script().collect(run, dest, units_only=True) == []  # nothing new: the log is left as it is
    assert len((dest / "runner.log").read_text().splitlines()) == 2
