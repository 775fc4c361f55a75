"""scripts/score_released_policies.py: every checkpoint of every run scored once, resumable."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch
from torch import nn

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "score_released_policies.py"


def _script():
    spec = importlib.util.spec_from_file_location("score_released_policies", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


class _Agent(nn.Module):
    def __init__(self, speed: float) -> None:
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(108, 4), nn.ReLU(), nn.Linear(4, 2))
        with torch.no_grad():
            for p in self.mlp.parameters():
                p.zero_()
            self.mlp[2].bias.copy_(torch.tensor([0.0, speed]))  # straight ahead at `speed` m/s


def _root(tmp_path: Path) -> Path:
    root = tmp_path / "models"
    for run, speeds in (("fast/0.5", (6.0, 7.0)), ("slow/0.5", (0.0,))):
        (root / run).mkdir(parents=True)
        for i, v in enumerate(speeds):
            torch.save(_Agent(v).state_dict(), root / run / f"iter_{(i + 1) * 100}_model.pkl")
    (root / "fast" / "0.5" / "notes.txt").write_text("not a checkpoint")
    return root


def test_runs_and_checkpoints_are_found_by_folder_and_number(tmp_path):
    runs = _script().find_checkpoints(_root(tmp_path), r"iter_(\d+)_model\.pkl")
    assert sorted(runs) == ["fast/0.5", "slow/0.5"]
    assert sorted(runs["fast/0.5"]) == [100, 200] and sorted(runs["slow/0.5"]) == [100]


def test_scores_each_checkpoint_once_and_rescored_only_when_the_file_changes(tmp_path, monkeypatch):
    mod = _script()
    root, out = _root(tmp_path), tmp_path / "out"
    import megadagger.scenarios as scenarios

    calls = []
    real = scenarios.evaluate

    def counting(*a, **k):
        calls.append(a[0].name)
        return real(*a, **k)

    monkeypatch.setattr(scenarios, "evaluate", counting)
    rows = mod.score(root, "twin-straights", out, ["paper"], 2, 0, r"iter_(\d+)_model\.pkl", quiet=True)
    assert len(calls) == 3
    by = {r["run"]: r for r in rows}
    # a car that stands still never overtakes and never hits anything: every episode times out
    slow = json.loads((out / "slow_0.5--paper.json").read_text())
    assert slow["checkpoints"][0]["timeout_rate"] == 1.0 and by["slow/0.5"]["mean"] == 0.0
    fast = json.loads((out / "fast_0.5--paper.json").read_text())
    assert [c["checkpoint"] for c in fast["checkpoints"]] == [100, 200]
    assert fast["rule"] == "paper" and len(fast["checkpoints"][0]["sha256"]) == 64
    assert "| slow/0.5 | paper | 0% (0%) | – | 0.0% |" in (out / "scores.md").read_text()

    calls.clear()
    mod.score(root, "twin-straights", out, ["paper"], 2, 0, r"iter_(\d+)_model\.pkl", quiet=True)
    assert calls == []  # everything scored already
    torch.save(_Agent(3.0).state_dict(), root / "fast" / "0.5" / "iter_200_model.pkl")
    mod.score(root, "twin-straights", out, ["paper"], 2, 0, r"iter_(\d+)_model\.pkl", quiet=True)
    assert calls == ["fast/0.5 at 200"]


def test_unknown_rules_and_an_empty_root_are_refused(tmp_path):
    mod = _script()
    with pytest.raises(SystemExit):
        mod.main([str(tmp_path), "--track", "twin-straights", "--out", str(tmp_path / "o"),
                  "--rule", "bogus"])
    with pytest.raises(SystemExit, match="no file matches"):
        mod.score(tmp_path, "twin-straights", tmp_path / "o", ["paper"], 2, 0, r"iter_(\d+)_model\.pkl")
