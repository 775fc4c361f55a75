"""Which checkpoint policies a results folder keeps (final, held-out best, own best) and pruning the rest."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from megadagger.experiments.units import atomic_write_json
from megadagger.experiments.weights import kept_checkpoints, prune_checkpoint_policies

CKS = (10, 20, 30)


def _unit(out: Path, uid: str, method: str, trial: int, overtake: list[float] | None,
          collision: list[float] | None = None, finished: bool = True) -> Path:
    d = out / "units" / uid
    unit = {"kind": "train", "track": "t", "method": method, "trial": trial, "seed": 7 + trial,
            "expert_index": -1, "parameter": "", "parameter_value": None, "source": "", "spec": {"x": 1}}
    for ck in CKS:
        (d / "policies" / f"{ck:07d}").mkdir(parents=True)
        (d / "policies" / f"{ck:07d}" / "policy.safetensors").write_bytes(b"\0" * 100)
    if finished:
        co = collision or [1.0 - o for o in overtake]
        evals = [{"checkpoint": ck, "overtake_rate": o, "collision_rate": c}
                 for ck, o, c in zip(CKS, overtake, co, strict=True)]
        atomic_write_json(d / "result.json", {"uid": uid, "unit": unit, "checkpoints": evals})
    return d


@pytest.fixture
def results(tmp_path: Path) -> Path:
    # one curve of three trials. Held out (mean of the other two trials):
    #   t0: t1,t2 -> [0.75, 0.45, 0.65] -> 10;  t1: t0,t2 -> [0.70, 0.60, 0.55] -> 10;
    #   t2: t0,t1 -> [0.55, 0.55, 0.70] -> 30.   Own best: t0 20, t1 30, t2 10.  Final: 30.
    _unit(tmp_path, "train-a-t0", "a", 0, [0.5, 0.7, 0.6])
    _unit(tmp_path, "train-a-t1", "a", 1, [0.6, 0.4, 0.8])
    _unit(tmp_path, "train-a-t2", "a", 2, [0.9, 0.5, 0.5])
    # a curve of one trial: no held-out pick; own best 20 (tie on overtakes broken by fewer collisions)
    _unit(tmp_path, "train-b-t0", "b", 0, [0.2, 0.9, 0.9], collision=[0.1, 0.05, 0.1])
    # an unfinished unit: a resumed run needs every file it has
    _unit(tmp_path, "train-c-t0", "c", 0, None, finished=False)
    return tmp_path


def test_kept_checkpoints_are_final_held_out_best_and_own_best_computed_by_hand(results: Path) -> None:
    assert kept_checkpoints(results) == {
        "train-a-t0": [10, 20, 30], "train-a-t1": [10, 30], "train-a-t2": [10, 30], "train-b-t0": [20, 30]}


def test_prune_removes_only_the_others_and_leaves_unfinished_units(results: Path) -> None:
    dry = prune_checkpoint_policies(results, dry_run=True)
    assert sorted(p.relative_to(results).as_posix() for p in dry.removed) == [
        "units/train-a-t1/policies/0000020", "units/train-a-t2/policies/0000020",
        "units/train-b-t0/policies/0000010"]
    assert dry.bytes_removed == 300
    assert all(p.is_dir() for p in dry.removed)  # a dry run removes nothing
    done = prune_checkpoint_policies(results)
    assert [p for p in done.removed] == dry.removed and not any(p.exists() for p in done.removed)
    left = sorted(p.relative_to(results).as_posix() for p in results.glob("units/*/policies/*"))
    assert len(left) == 15 - 3
    assert all((results / "units" / "train-c-t0" / "policies" / f"{ck:07d}").is_dir() for ck in CKS)
    assert prune_checkpoint_policies(results).removed == []  # idempotent


def test_trials_of_other_curves_do_not_vote(results: Path) -> None:
    # a unit that differs in its spec (another arm) is another curve, even with the same method
    # (pooled with t1 and t2 it would move t0's held-out pick from 10 to 20)
    d = _unit(results, "train-a-t3", "a", 3, [0.0, 1.0, 0.0])
    r = json.loads((d / "result.json").read_text())
    r["unit"]["spec"] = {"x": 2}
    (d / "result.json").write_text(json.dumps(r))
    kept = kept_checkpoints(results)
    assert kept["train-a-t0"] == [10, 20, 30] and kept["train-a-t3"] == [20, 30]


def test_a_finished_run_keeps_only_those_and_keep_checkpoints_keeps_all(tmp_path: Path) -> None:
    from megadagger.experiments.runner import reproduce

    overrides = {"training.rollouts": 8, "training.checkpoint_every": 2, "trials": 2}
    pruned, full = tmp_path / "pruned", tmp_path / "full"
    tables = reproduce(["method-comparison"], profile="tiny", out=pruned, workers=1, quiet=True,
                       overrides=overrides)
    reproduce(["method-comparison"], profile="tiny", out=full, workers=1, quiet=True, overrides=overrides,
              keep_checkpoints=True)
    kept = kept_checkpoints(full)
    assert len(kept) == 4  # two methods x two trials
    for uid, cks in kept.items():
        assert sorted(int(p.name) for p in (full / "units" / uid / "policies").iterdir()) == [2, 4, 6, 8]
        assert sorted(int(p.name) for p in (pruned / "units" / uid / "policies").iterdir()) == cks
        assert 8 in cks and len(cks) <= 3
    # the report's held-out folds are among the kept policies
    from megadagger.experiments.results import headline_table

    trial_of = {uid: json.loads((full / "units" / uid / "unit.json").read_text()) for uid in kept}
    for row in headline_table(tables["results"]):
        for trial, ck in enumerate(row["fold_checkpoints"]):
            (uid,) = [u for u, j in trial_of.items() if j["method"] == row["method"] and j["trial"] == trial]
            assert ck in kept[uid]
    for table in ("results.csv", "training.csv"):  # pruning changes no number
        assert (pruned / table).read_text() == (full / table).read_text()
