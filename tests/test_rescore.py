"""Re-scoring a results directory's checkpoints under other evaluation rules."""

from __future__ import annotations

import json
import shutil

import pytest

from megadagger.experiments.rescore import (
    RULE_ORDER,
    RULES,
    rescore,
    rescore_table,
    write_rescore_report,
)
from megadagger.experiments.runner import reproduce


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny")
    reproduce(["method-comparison"], profile="tiny", out=out, workers=1, quiet=True, keep_checkpoints=True)
    return out


def test_paper_rule_reproduces_the_runs_own_evaluations_and_authors_rules_differ(tiny_run, tmp_path) -> None:
    files = rescore(tiny_run, tmp_path / "rs", ("paper", "authors"))
    assert len(files) == 2 * 2 and all(f.is_file() for f in files)  # 2 units (tiny: 2 methods) x 2 rules
    for unit in (tiny_run / "units").glob("train-*"):
        own = json.loads((unit / "result.json").read_text())["checkpoints"]
        again = json.loads((tmp_path / "rs" / "units" / unit.name / "paper.json").read_text())["checkpoints"]
        assert [(c["checkpoint"], c["overtake_rate"], c["collision_rate"]) for c in own] == \
               [(c["checkpoint"], c["overtake_rate"], c["collision_rate"]) for c in again]
        authors = json.loads((tmp_path / "rs" / "units" / unit.name / "authors.json").read_text())
        assert authors["rule_kwargs"] == RULES["authors"] and all(c["counting"] == "authors" for c in authors["checkpoints"])
    rows = rescore_table(tmp_path / "rs")
    assert {r["rule"] for r in rows} == {"paper", "authors"} and len(rows) == 2 * 2 * 2  # units x rules x checkpoints
    md = write_rescore_report(tmp_path / "rs").read_text()
    assert "| mega-dagger | authors |" in md and (tmp_path / "rs" / "rescore.png").is_file()
    # resumable: nothing is recomputed (the files stay as they are)
    stamp = [f.stat().st_mtime_ns for f in files]
    rescore(tiny_run, tmp_path / "rs", ("paper", "authors"))
    assert [f.stat().st_mtime_ns for f in files] == stamp


def test_rescore_refuses_unknown_rules_and_missing_policies(tiny_run, tmp_path) -> None:
    with pytest.raises(ValueError, match="unknown evaluation rule 'nope'"):
        rescore(tiny_run, tmp_path / "rs", ("nope",))
    slim = tmp_path / "slim"
    shutil.copytree(tiny_run, slim)
    victim = sorted((slim / "units").glob("train-*"))[0] / "policies"
    shutil.rmtree(victim / sorted(p.name for p in victim.iterdir())[0])
    with pytest.raises(ValueError, match="has no policy"):
        rescore(slim, tmp_path / "rs2", ("paper",))
    assert RULE_ORDER[0] == "paper" and RULE_ORDER[-1] == "authors"
