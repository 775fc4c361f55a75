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
    # the filter emptied one rollout; the other had nothing labelled, which is no filter's doing
    assert (c["uncut_share"], c["cut_share"], c["empty_share"], c["unlabelled_share"]) == (0.25, 0.25, 0.25, 0.25)
    assert c["kept_share_uncut"] == pytest.approx(100 / 130)
    assert c["r_beta"] == pytest.approx(1 - 130 / 250)
    assert c["kept_share_undesired"] == 0.0  # P(U) = 0: no episode is undesired
    assert data_composition(_unit(tmp_path, 1.0, recs))["kept_share_undesired"] == 1.0  # P(U) = 1: all are


def test_composition_of_a_unit_without_a_log_is_none(tmp_path) -> None:
    assert data_composition(tmp_path) is None


def test_unlabelled_novice_steps_are_named_under_the_table_not_passed_off_as_filter_cuts(tmp_path) -> None:
    from megadagger.experiments.composition import composition_lines
    from megadagger.experiments.protocol import load_protocol
    from megadagger.experiments.runner import plan_units

    p = load_protocol("method-comparison", "tiny", {"methods": ["thrifty-dagger", "hg-dagger"], "trials": 1})
    manifest = {"protocols": {p.name: p.model_dump(mode="json")}}
    for pu in plan_units(p):
        d = tmp_path / "units" / pu.unit.uid
        d.mkdir(parents=True)
        (d / "unit.json").write_text(json.dumps(pu.unit.to_json()))
        thrifty = pu.unit.method == "thrifty-dagger"
        # thrifty: 100 recorded, 25 labelled by the expert; hg-dagger: 40 recorded, all kept
        (d / "log.jsonl").write_text(json.dumps({"rollout": 0, "expert_id": 0, "seed": 0,
                                                 "num_recorded": 100 if thrifty else 40,
                                                 "num_kept": 25 if thrifty else 40}) + "\n")
        ds = {"collected": 100, "status_not_labelled": 75} if thrifty else {"collected": 40, "kept": 40}
        (d / "result.json").write_text(json.dumps({"dataset": ds}))
    text = "\n".join(composition_lines(tmp_path, manifest, lambda t: "TRACK"))
    assert "thrifty-dagger on TRACK: 75% of the recorded samples are the novice's own steps" in text
    assert "no filter cut them" in text and "hg-dagger on TRACK" not in text


def test_a_log_that_counts_unlabelled_steps_leaves_them_out_of_recorded_and_needs_no_note(tmp_path) -> None:
    from megadagger.experiments.composition import composition_lines
    from megadagger.experiments.protocol import load_protocol
    from megadagger.experiments.runner import plan_units

    p = load_protocol("method-comparison", "tiny", {"methods": ["thrifty-dagger"], "trials": 1})
    manifest = {"protocols": {p.name: p.model_dump(mode="json")}}
    (pu,) = plan_units(p)
    d = tmp_path / "units" / pu.unit.uid
    d.mkdir(parents=True)
    (d / "unit.json").write_text(json.dumps(pu.unit.to_json()))
    # 100 recorded, 75 of them the novice's own unlabelled steps, 25 answered and kept: nothing cut
    (d / "log.jsonl").write_text(json.dumps({"rollout": 0, "expert_id": 0, "seed": 0, "num_recorded": 100,
                                             "num_not_labelled": 75, "num_kept": 25}) + "\n")
    (d / "result.json").write_text(json.dumps({"dataset": {"collected": 100, "status_not_labelled": 75}}))
    c = data_composition(d)
    assert c["unlabelled_counted"] and c["recorded_per_rollout"] == 25 and c["kept_per_rollout"] == 25
    assert (c["uncut_share"], c["cut_share"], c["r_beta"]) == (1.0, 0.0, 0.0)
    text = "\n".join(composition_lines(tmp_path, manifest, lambda t: "TRACK"))
    assert "the novice's own steps" not in text
    assert "| thrifty-dagger | TRACK | 1 | 25 | 25 | 100% | 0% | 0% |" in text


def test_a_log_resumed_across_the_count_subtracts_nothing(tmp_path) -> None:
    """A unit resumed after the count existed has records with and without it: recorded stays
    the raw count for every rollout (the report's note applies), never a mix."""
    d = tmp_path / "u"
    d.mkdir()
    (d / "unit.json").write_text(json.dumps({"kind": "train", "parameter": "", "parameter_value": None,
                                             "spec": {"experts": {"p_undesired": 0.0, "seeds": [1]}}}))
    recs = [{"rollout": 0, "expert_id": 0, "seed": 0, "num_recorded": 100, "num_kept": 25},
            {"rollout": 1, "expert_id": 0, "seed": 1, "num_recorded": 100, "num_not_labelled": 75,
             "num_kept": 25}]
    (d / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    c = data_composition(d)
    assert not c["unlabelled_counted"]
    assert c["recorded_per_rollout"] == 100 and c["r_beta"] == pytest.approx(0.75)


def test_a_unit_shared_by_two_experiments_is_one_row_naming_both(tmp_path) -> None:
    from megadagger.experiments.composition import composition_lines
    from megadagger.experiments.protocol import Protocol, load_protocol
    from megadagger.experiments.runner import plan_units

    p = load_protocol("method-comparison", "tiny", {"methods": ["hg-dagger"], "trials": 1})
    copy = p.model_dump(mode="json") | {"name": "mc-copy"}  # same units, another experiment
    manifest = {"protocols": {p.name: p.model_dump(mode="json"), "mc-copy": copy}}
    (pu,) = plan_units(Protocol.from_manifest(copy))
    d = tmp_path / "units" / pu.unit.uid
    d.mkdir(parents=True)
    (d / "unit.json").write_text(json.dumps(pu.unit.to_json()))
    (d / "log.jsonl").write_text(json.dumps({"rollout": 0, "expert_id": 0, "seed": 0, "num_recorded": 40,
                                             "num_not_labelled": 0, "num_kept": 30}) + "\n")
    (d / "result.json").write_text(json.dumps({"dataset": {"collected": 40, "kept": 30}}))
    rows = [ln for ln in composition_lines(tmp_path, manifest, lambda t: "TRACK") if "| hg-dagger |" in ln]
    assert len(rows) == 1
    assert rows[0].startswith("| mc-copy, method-comparison | – | hg-dagger | TRACK | 1 | 40 | 30 |")
