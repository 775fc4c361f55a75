"""``docs/results/leaders-first.yaml`` schedules method-comparison's paper-profile units of the
human-gated methods first: it must plan exactly those units (same ids, so a method-comparison
run's ``--resume`` skips what it finished), trial by trial."""

from __future__ import annotations

from pathlib import Path

import pytest

from megadagger.experiments.protocol import load_protocol
from megadagger.experiments.runner import plan_units

LEADERS = Path(__file__).resolve().parents[1] / "docs" / "results" / "leaders-first.yaml"
GATED = ("mega-dagger", "hg-dagger-filter", "hg-dagger")


@pytest.mark.parametrize("fidelity", ["paper", "authors-code"])
@pytest.mark.parametrize("track", ["default", "hairpin-loop"])
def test_leaders_first_plans_method_comparisons_gated_units(fidelity: str, track: str) -> None:
    ov = {"fidelity": fidelity, "tracks": [track]}
    leaders = [pu.unit for pu in plan_units(load_protocol(str(LEADERS), "paper", ov))]
    paper = {pu.unit.uid: pu.unit for pu in plan_units(load_protocol("method-comparison", "paper", ov))}
    want = {uid for uid, u in paper.items() if u.kind == "train" and u.method in GATED}
    assert len(want) == 15  # 3 methods x 5 trials
    assert {u.uid for u in leaders} == want
    # trial by trial: every gated method of trial t before any of trial t + 1
    assert [(u.trial, u.method) for u in leaders] == [(t, m) for t in range(5) for m in GATED]
