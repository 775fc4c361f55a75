"""The ablation protocol kind: validation, unit plan (pairing, order, reuse of the baseline's units),
the paired difference, the ``relabel_stored`` option and the tiny profile end to end."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from megadagger.experiments.ablation import arm_grid, paired_difference, per_trial
from megadagger.experiments.protocol import ProtocolError, load_protocol, parse_protocol
from megadagger.experiments.runner import link_baseline_units, plan_units, reproduce
from megadagger.il import METHODS, CorridorTask, run_training

REPO = Path(__file__).resolve().parents[1]
FAST = dict(updates_per_round=20, max_steps=60, hidden=(32, 32))


def _raw(**kw):
    raw = {"name": "abl", "kind": "ablation", "tracks": ["default"], "trials": 2,
           "arms": [{"name": "baseline", "methods": ["mega-dagger"]},
                    {"name": "eps", "methods": ["mega-dagger"], "training": {"epsilon": 0.9995}}]}
    raw.update(kw)
    return raw


# ----------------------------------------------------------------------------------- protocol
def test_builtin_profiles_load():
    paper = load_protocol("decline-ablation", "paper")
    assert [a.name for a in paper.arms] == ["baseline", "eps-0.9995", "stored-labels-final", "updates-100",
                                            "filter-0.1"]
    assert paper.trials == 5 and paper.training.rollouts == 1000 and paper.training.updates_per_round == 1000
    assert paper.baseline_from is None  # computed at this code (see the YAML)
    arms = {a.name: a for a in paper.arms}
    assert paper.arm_training(arms["eps-0.9995"]).epsilon == 0.9995
    assert paper.arm_training(arms["updates-100"]).updates_per_round == 100
    assert paper.arm_training(arms["filter-0.1"]).filter_threshold == -0.1
    assert set(arms["filter-0.1"].methods) == {"mega-dagger", "hg-dagger-filter"}
    assert paper.arm_training(arms["stored-labels-final"]).relabel_stored is False
    quick = load_protocol("decline-ablation", "quick", {"tracks": ["hairpin-loop"]})
    assert quick.baseline_from is None and quick.tracks == ("hairpin-loop",)
    assert {m for a in quick.arms for m in a.methods} == {"mega-dagger", "hg-dagger-filter"}
    assert load_protocol("decline-ablation", "tiny").training.rollouts == 4


@pytest.mark.parametrize("change, match", [
    ({"arms": [{"name": "baseline", "methods": ["mega-dagger"], "training": {"epsilonn": 0.9}}]},
     r"arms\.0\.training.*unknown training field.*epsilonn"),
    ({"arms": [{"name": "baseline", "methods": ["mega-dagger"]},
               {"name": "bad", "methods": ["mega-dagger"], "training": {"epsilon": 2.0}}]},
     r"arms\.1 \(bad\)\.training: epsilon"),
    ({"arms": [{"name": "baseline", "methods": ["mega-dagger"]},
               {"name": "same", "methods": ["mega-dagger"], "training": {"batch_size": 64}}]},
     r"'baseline' and 'same' train mega-dagger with the same settings"),
    ({"baseline_arm": "control"}, r"baseline_arm 'control' is not one of the arms"),
    ({"arms": [{"name": "baseline", "methods": ["megadagger"]}]}, r"arms\.0\.methods.*unknown method"),
    ({"arms": []}, r"needs at least one entry in 'arms'"),
    ({"arms": [{"name": "baseline", "methods": ["mega-dagger"]},
               {"name": "bad", "methods": ["mega-dagger"], "experts": {"steer_limit": -1}}]},
     r"arms\.1 \(bad\)\.experts: steer_limit"),
    ({"arms": [{"name": "baseline", "methods": ["mega-dagger"], "evaluation": {"rulez": "authors"}}]},
     r"arms\.0\.evaluation.*unknown evaluation field.*rulez"),
])
def test_bad_arms_name_the_field(change, match):
    with pytest.raises(ProtocolError, match=match) as e:
        parse_protocol(_raw(**change), "abl.yaml")
    assert str(e.value).startswith("abl.yaml: invalid protocol")


def test_arms_only_for_ablations():
    raw = {"name": "mc", "kind": "method-comparison", "methods": ["bc"], "arms": _raw()["arms"]}
    with pytest.raises(ProtocolError, match="'arms' is only for kind 'ablation'"):
        parse_protocol(raw, "mc.yaml")


# ----------------------------------------------------------------------------------- plan
def test_paper_plan_is_trial_major_paired_and_reuses_method_comparison_ids():
    p = load_protocol("decline-ablation", "paper")
    plan = plan_units(p)
    per_trial_units = sum(len(a.methods) for a in p.arms)
    assert len(plan) == per_trial_units * p.trials == 35
    # trial-major: all arms' trial 0, then trial 1, ...; arms in protocol order inside a trial
    assert [pu.unit.trial for pu in plan] == [t for t in range(5) for _ in range(per_trial_units)]
    assert [pu.arm for pu in plan[:per_trial_units]] == ["baseline", "baseline", "eps-0.9995",
                                                         "stored-labels-final", "updates-100",
                                                         "filter-0.1", "filter-0.1"]
    # paired: trial t has seed t in every arm
    assert all(pu.unit.seed == pu.unit.trial for pu in plan)
    assert len({pu.unit.uid for pu in plan}) == len(plan)
    # the baseline arm is exactly method-comparison's paper units on twin-straights
    mc = {(pu.unit.method, pu.unit.trial): pu.unit.uid
          for pu in plan_units(load_protocol("method-comparison", "paper", {"tracks": ["twin-straights"]}))}
    base = [pu for pu in plan if pu.arm == "baseline"]
    assert len(base) == 10
    assert all(pu.unit.uid == mc[(pu.unit.method, pu.unit.trial)] for pu in base)
    # ... and the id of the committed unit (a new TrainingSpec field must not change old ids)
    assert base[0].unit.uid == "train-mega-dagger-t0-23540117f9ad"
    others = [pu for pu in plan if pu.arm != "baseline"]
    assert not {pu.unit.uid for pu in others} & set(mc.values())


def test_committed_baseline_units_are_found():
    units = REPO / "docs" / "results" / "paper" / "units"
    if not units.is_dir():
        pytest.skip(f"no committed paper-profile units at {units}")
    base = [pu for pu in plan_units(load_protocol("decline-ablation", "paper")) if pu.arm == "baseline"]
    missing = [pu.unit.uid for pu in base if not (units / pu.unit.uid / "result.json").is_file()]
    assert not missing


def test_link_baseline_units(tmp_path):
    src, out = tmp_path / "src", tmp_path / "out"
    p = load_protocol("decline-ablation", "tiny", {"baseline_from": str(src)})
    plan = plan_units(p)
    done, unfinished = plan[0].unit.uid, plan[1].unit.uid
    (src / "units" / done).mkdir(parents=True)
    (src / "units" / done / "result.json").write_text("{}")
    (src / "units" / unfinished).mkdir(parents=True)  # started there, not finished: not reused
    assert link_baseline_units(out, [p], plan) == [done]
    link = out / "units" / done
    assert link.is_symlink() and not os.path.isabs(os.readlink(link))
    assert (link / "result.json").read_text() == "{}"
    assert not (out / "units" / unfinished).exists()
    assert link_baseline_units(out, [p], plan) == []  # already there
    absent = load_protocol("decline-ablation", "tiny", {"baseline_from": str(tmp_path / "nowhere")})
    assert link_baseline_units(tmp_path / "out2", [absent], plan_units(absent)) == []


# ----------------------------------------------------------------------------------- paired difference
def _rows(arm, values):
    """Results rows of one arm: {trial: [overtake rate per checkpoint 100, 200, 300]}, trials shuffled."""
    rows = []
    for t in reversed(sorted(values)):
        for ck, v in zip((100, 200, 300), values[t], strict=True):
            rows.append({"experiment": "abl", "parameter": arm, "method": "mega-dagger", "track": "x",
                         "trial": t, "checkpoint": ck, "metric": "overtake_rate", "value": v})
    return rows


def test_paired_difference_against_hand_computed_values():
    # baseline trials 0..3, the arm only 0..2 (partial): trial 3 must be left out
    base = _rows("baseline", {0: [0.8, 0.5, 0.4], 1: [0.6, 0.5, 0.5], 2: [0.9, 0.4, 0.3], 3: [0.1, 0.1, 0.9]})
    arm = _rows("eps", {1: [0.6, 0.5, 0.5], 0: [0.8, 0.7, 0.6], 2: [0.9, 0.6, 0.7]})
    rows = base + arm
    tb, cb, gb = arm_grid(rows, "abl", "baseline", "mega-dagger", "x", "overtake_rate")
    ta, ca, ga = arm_grid(rows, "abl", "eps", "mega-dagger", "x", "overtake_rate")
    assert tb == [0, 1, 2, 3] and ta == [0, 1, 2] and cb == ca == [100, 200, 300]
    assert per_trial(ta, ga, "final") == {0: 0.6, 1: 0.5, 2: 0.7}
    final = paired_difference(per_trial(ta, ga, "final"), per_trial(tb, gb, "final"))
    # per trial: 0.6-0.4, 0.5-0.5, 0.7-0.3 = 0.2, 0.0, 0.4; mean 0.2; sd 0.2; se 0.2/sqrt(3);
    # t(0.975, 2) = 4.302653 -> half width 0.496827
    assert final["trials"] == [0, 1, 2] and final["n"] == 3
    np.testing.assert_allclose(final["diffs"], [0.2, 0.0, 0.4], atol=1e-12)
    assert final["mean"] == pytest.approx(0.2)
    assert final["lo"] == pytest.approx(0.2 - 0.496827, abs=1e-5)
    assert final["hi"] == pytest.approx(0.2 + 0.496827, abs=1e-5)
    mean = paired_difference(per_trial(ta, ga, "mean"), per_trial(tb, gb, "mean"))
    # trial means: arm 0.7, 0.5333.., 0.7333..; baseline 0.5667, 0.5333, 0.5333 -> 0.1333, 0, 0.2
    np.testing.assert_allclose(mean["diffs"], [0.4 / 3, 0.0, 0.2], atol=1e-12)
    sd = np.std([0.4 / 3, 0.0, 0.2], ddof=1)
    assert mean["mean"] == pytest.approx(1 / 9)
    assert mean["hi"] - mean["mean"] == pytest.approx(4.302653 * sd / math.sqrt(3), abs=1e-5)


def test_paired_difference_edge_cases():
    one = paired_difference({0: 0.5, 1: 0.7}, {1: 0.4})
    assert one["n"] == 1 and one["mean"] == pytest.approx(0.3) and math.isnan(one["lo"])
    none = paired_difference({0: 0.5}, {1: 0.4})
    assert none["n"] == 0 and math.isnan(none["mean"])
    with pytest.raises(ValueError, match="'final' or 'mean'"):
        per_trial([0], np.zeros((1, 1)), "best")


# ----------------------------------------------------------------------------------- relabel_stored
def test_relabel_stored_off_never_rewrites_stored_labels():
    on = run_training(CorridorTask(), METHODS["mega-dagger"].with_(**FAST), 6, seed=2)
    off = run_training(CorridorTask(), METHODS["mega-dagger"].with_(**FAST, relabel_stored=False), 6, seed=2)

    def later(ds):  # rows relabelled in a rollout after the one that collected them
        changed = np.flatnonzero(ds.column("replaced_by") >= 0)
        return changed[ds.column("replaced_at")[changed] > ds.column("rollout_id")[changed]]

    assert later(on.dataset).size > 0  # the default rewrites stored labels (so the check means something)
    assert later(off.dataset).size == 0
    changed = np.flatnonzero(off.dataset.column("replaced_by") >= 0)
    assert changed.size > 0  # new samples still take their group winner's label
    assert all(h["resolver"].get("old_replaced", 0) == 0 for h in off.history)
    assert any(h["resolver"].get("old_replaced_skipped", 0) > 0 for h in off.history)


def test_resume_accepts_a_checkpoint_written_before_relabel_stored(tmp_path):
    cfg = METHODS["mega-dagger"].with_(**FAST, train_every="rollout")
    run_training(CorridorTask(), cfg, 2, seed=1, checkpoint_dir=tmp_path, checkpoint_every=2)
    state_f = tmp_path / "rollout-0000002" / "state.json"
    state = json.loads(state_f.read_text())
    del state["config"]["relabel_stored"]
    state_f.write_text(json.dumps(state))
    run_training(CorridorTask(), cfg, 3, seed=1, checkpoint_dir=tmp_path, checkpoint_every=3)
    with pytest.raises(ValueError, match="relabel_stored"):
        run_training(CorridorTask(), cfg.with_(relabel_stored=False), 4, seed=1, checkpoint_dir=tmp_path,
                     checkpoint_every=4)


# ----------------------------------------------------------------------------------- end to end
def test_tiny_profile_end_to_end_with_reused_baseline_and_report(tmp_path):
    from megadagger.experiments.report import write_report

    # a finished method-comparison unit that the ablation's baseline plans identically
    mc_dir, out = tmp_path / "mc", tmp_path / "abl"
    reproduce(["method-comparison"], profile="tiny", out=mc_dir, workers=1, quiet=True,
              overrides={"methods": ["mega-dagger"]})
    reused = next((mc_dir / "units").iterdir()).name
    tables = reproduce(["decline-ablation"], profile="tiny", out=out, workers=1, quiet=True,
                       overrides={"baseline_from": str(mc_dir)})
    assert tables["missing_units"] == 0
    assert (out / "units" / reused).is_symlink()
    plan = plan_units(load_protocol("decline-ablation", "tiny"))
    assert {pu.unit.uid for pu in plan if pu.arm == "baseline" and pu.unit.method == "mega-dagger"} == {reused}
    arms = {r["parameter"] for r in tables["results"]}
    assert arms == {"baseline", "eps-0.9995", "stored-labels-final", "updates-100", "filter-0.1"}
    churn = [r for r in tables["training"] if r["parameter"] == "stored-labels-final"]
    assert churn and all(r["relabelled"] == 0 for r in churn)
    md = write_report(out).read_text()
    assert "## Ablation: decline-ablation" in md
    assert "| filter-0.1 | HG-DAgger + filter | 1 |" in md  # paired against the baseline's HG-DAgger + filter
    assert (out / "figures" / "decline_ablation_twin_straights.png").is_file()
    # partial results: an arm without a finished trial is listed, the others still shown
    eps = next(pu.unit.uid for pu in plan if pu.arm == "eps-0.9995")
    (out / "units" / eps / "result.json").rename(out / "result.json.aside")
    md = write_report(out).read_text()
    assert "no finished trial yet (0 of 1): eps-0.9995 (MEGA-DAgger)" in md and "Partial run" in md
    assert "| updates-100 | MEGA-DAgger | 1 |" in md
    (out / "result.json.aside").rename(out / "units" / eps / "result.json")
    # resume: nothing recomputed
    before = {str(p): p.stat().st_mtime for p in (out / "units").glob("*/result.json")}
    reproduce(["decline-ablation"], profile="tiny", out=out, workers=1, quiet=True, resume=True,
              overrides={"baseline_from": str(mc_dir)})
    assert {str(p): p.stat().st_mtime for p in (out / "units").glob("*/result.json")} == before


# ------------------------------------------------------------------- filter_truncate_on_outcomes
def test_an_arm_can_cut_after_collisions_as_the_authors_code_did():
    from megadagger.experiments.units import _method_config

    cut = ["collision_wall", "collision_opponent"]
    p = parse_protocol(_raw(arms=[{"name": "baseline", "methods": ["hg-dagger-filter"]},
                                  {"name": "cut", "methods": ["hg-dagger-filter"],
                                   "training": {"filter_truncate_on_outcomes": cut}}]), "test")
    plan = plan_units(p)
    base, arm = ([pu.unit for pu in plan if pu.arm == a and pu.unit.trial == 0] for a in ("baseline", "cut"))
    assert base[0].uid != arm[0].uid
    assert _method_config(arm[0]).filter_truncate_on_outcomes == tuple(cut)
    assert _method_config(base[0]).filter_truncate_on_outcomes == ()  # the paper: no cut after outcomes
    # the baseline keeps method-comparison's id (the new field is left out at its default)
    mc = plan_units(load_protocol("method-comparison", "paper"))
    assert base[0].uid in {pu.unit.uid for pu in mc}
    # every outcome the racing scenario can end with is accepted (one list of outcomes)
    from megadagger.experiments.protocol import TrainingSpec
    from megadagger.scenarios.overtaking import OUTCOMES

    assert TrainingSpec(filter_truncate_on_outcomes=OUTCOMES).filter_truncate_on_outcomes == OUTCOMES
    with pytest.raises(ProtocolError, match="filter_truncate_on_outcomes"):
        parse_protocol(_raw(arms=[{"name": "baseline", "methods": ["hg-dagger-filter"]},
                                  {"name": "cut", "methods": ["hg-dagger-filter"],
                                   "training": {"filter_truncate_on_outcomes": ["crash"]}}]), "test")
