"""Data composition of a training unit, on a hand-made log."""

from __future__ import annotations

import json

import pytest

from megadagger.experiments.composition import data_composition


def _unit(tmp_path, p_u: float, records: list[tuple[int, int]]):
    d = tmp_path / f"u{p_u}"
    d.mkdir()
    spec = {"kind": "train", "parameter": "", "parameter_value": None,
            "spec": {"experts": {"p_undesired": p_u, "seeds": [5392, 6313]}}}
    (d / "unit.json").write_text(json.dumps(spec))
    with open(d / "log.jsonl", "w") as f:
        for r, (recorded, kept) in enumerate(records):
            f.write(json.dumps({"rollout": r, "expert_id": r % 2, "seed": r, "num_recorded": recorded,
                                "num_kept": kept}) + "\n")
    return d


def test_composition_counts_whole_cut_and_empty_rollouts(tmp_path) -> None:
    # rollouts: whole (100 of 100), cut (30 of 100), empty (0 of 50), nothing recorded (0 of 0)
    recs = [(100, 100), (100, 30), (50, 0), (0, 0)]
    c = data_composition(_unit(tmp_path, 0.0, recs))
    assert c["rollouts"] == 4
    assert c["recorded_per_rollout"] == pytest.approx(250 / 4) and c["kept_per_rollout"] == pytest.approx(130 / 4)
    assert (c["uncut_share"], c["cut_share"], c["empty_share"]) == (0.25, 0.25, 0.5)
    assert c["kept_share_uncut"] == pytest.approx(100 / 130)
    assert c["r_beta"] == pytest.approx(1 - 130 / 250)
    assert c["kept_share_undesired"] == 0.0  # P(U) = 0: no episode is undesired
    assert data_composition(_unit(tmp_path, 1.0, recs))["kept_share_undesired"] == 1.0  # P(U) = 1: all are


def test_composition_of_a_unit_without_a_log_is_none(tmp_path) -> None:
    assert data_composition(tmp_path) is None
