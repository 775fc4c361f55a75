"""The ``method-zoo`` protocol (every registered method, paired by trial) and the report of a
method comparison under a name other than the paper's ``method-comparison``: its curves, headline
table, ranking with paired differences and human-effort rows, on hand-made tables whose means
and intervals are computed by hand below."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from megadagger.experiments.protocol import load_protocol
from megadagger.experiments.report import METHOD_LABELS, write_report
from megadagger.experiments.report._format import COLORS
from megadagger.experiments.results import (
    COLLISIONS_SCHEMA,
    RESULTS_SCHEMA,
    RUNS_SCHEMA,
    TRAINING_SCHEMA,
    _write_table,
    comparison_experiments,
    headline_table,
    ranking_table,
)
from megadagger.experiments.runner import plan_units
from megadagger.experiments.units import unit_dir
from megadagger.il.methods import METHODS
from megadagger.tracks import DEFAULT_TRACK

T_975_DF2 = 4.302652729749462  # Student t quantile 0.975 with 2 degrees of freedom (tables: 4.303)
HALF = T_975_DF2 / math.sqrt(3)  # an interval's half width over 3 trials is HALF * sample sd

# ------------------------------------------------------------------------------------ protocol


def test_method_zoo_lists_every_registered_method_once() -> None:
    """Fails when a method is added to METHODS but not to the zoo (or listed twice)."""
    for profile in ("paper", "quick", "tiny"):
        p = load_protocol("method-zoo", profile)
        assert p.kind == "method-comparison"
        assert sorted(p.methods) == sorted(METHODS), profile
        assert len(set(p.methods)) == len(p.methods)


@pytest.mark.parametrize("fidelity", ["paper", "authors-code"])
def test_paper_leaders_reuses_the_paper_comparisons_units(fidelity: str) -> None:
    """The leaders' paper-scale run shares MEGA-DAgger's and HG-DAgger + filter's units with
    method-comparison at the paper profile (same ids), so it can run into that folder and be
    paired with it trial by trial; it fails when the profile changes a size of the runs."""
    ov = {"fidelity": fidelity}
    leaders = {pu.unit.uid: pu.unit for pu in plan_units(load_protocol("method-zoo", "paper-leaders", ov))}
    paper = {pu.unit.uid for pu in plan_units(load_protocol("method-comparison", "paper", ov))}
    tracks = {u.track for u in leaders.values()}
    assert len(tracks) == 2  # the paper profile's two tracks
    shared = {(u.method, u.track, u.trial) for uid, u in leaders.items() if uid in paper}
    assert shared == {(m, tr, t) for m in ("mega-dagger", "hg-dagger-filter") for tr in tracks for t in range(3)}
    assert {u.method for u in leaders.values()} == {"mega-dagger", "hg-dagger-filter", "ensemble-dagger",
                                                    "thrifty-dagger"}
    assert sorted({u.trial for u in leaders.values()}) == [0, 1, 2]


def test_every_registered_method_has_a_label_and_a_colour() -> None:
    assert set(METHODS) <= set(METHOD_LABELS)
    assert set(METHODS) <= set(COLORS)
    assert len(set(METHOD_LABELS.values())) == len(METHOD_LABELS)  # no two methods read the same


def test_method_zoo_quick_profile_pairs_three_trials_by_seed_on_twin_straights() -> None:
    p = load_protocol("method-zoo", "quick")
    assert p.trials >= 3
    units = [pu.unit for pu in plan_units(p)]
    assert {u.track for u in units} == {DEFAULT_TRACK} == {"twin-straights"}
    assert len(units) == len(METHODS) * p.trials
    for t in range(p.trials):
        of_trial = [u for u in units if u.trial == t]
        assert sorted(u.method for u in of_trial) == sorted(METHODS)
        assert {u.seed for u in of_trial} == {p.seed + t}  # the same seed in every method
    # the same sizes as method-comparison's quick profile (comparable numbers), more trials
    mc = load_protocol("method-comparison", "quick")
    assert (p.training, p.evaluation, p.experts) == (mc.training, mc.evaluation, mc.experts)
    assert p.trials > mc.trials
    # the paper profile is method-comparison's paper scale
    pz, pm = load_protocol("method-zoo"), load_protocol("method-comparison")
    assert (pz.training, pz.evaluation, pz.experts, pz.trials, pz.tracks) == \
        (pm.training, pm.evaluation, pm.experts, pm.trials, pm.tracks)


def test_method_zoo_tracks_are_overridable_like_every_protocol() -> None:
    p = load_protocol("method-zoo", "quick", {"tracks": ["twin-straights", "hairpin-loop"]})
    assert {pu.unit.track for pu in plan_units(p)} == {"twin-straights", "hairpin-loop"}


# ------------------------------------------------------------------------------------ tables

#: overtake rate of trial t at checkpoints 2 and 4; the collision rate is 1 - overtake.
#: Per-trial means over checkpoints: mega-dagger 0.5, 0.6, 0.7; hg-dagger-filter 0.4, 0.3, 0.6;
#: iwr 1.0, 0.9, 1.0.
CURVES = {"mega-dagger": [[0.4, 0.6], [0.5, 0.7], [0.6, 0.8]],
          "hg-dagger-filter": [[0.3, 0.5], [0.3, 0.3], [0.6, 0.6]],
          "iwr": [[1.0, 1.0], [0.8, 1.0], [1.0, 1.0]]}


def _rows(experiment: str, curves: dict[str, list[list[float]]], track: str = "twin-straights",
          checkpoints: tuple[int, ...] = (2, 4)) -> list[dict]:
    rows = []
    for m, trials in curves.items():
        for t, ovs in enumerate(trials):
            base = {"experiment": experiment, "method": m, "track": track, "trial": t,
                    "parameter": "", "parameter_value": None}
            for ck, ov in zip(checkpoints, ovs, strict=True):
                rows += [{**base, "checkpoint": ck, "metric": "overtake_rate", "value": ov},
                         {**base, "checkpoint": ck, "metric": "collision_rate", "value": 1.0 - ov},
                         {**base, "checkpoint": ck, "metric": "n", "value": 100.0}]
    return rows


def test_ranking_table_sorts_by_mean_over_checkpoints_with_t_intervals_and_paired_differences() -> None:
    ranked = ranking_table(_rows("method-zoo", CURVES), "method-zoo", "twin-straights")
    assert [r["method"] for r in ranked] == ["iwr", "mega-dagger", "hg-dagger-filter"]
    assert [r["rank"] for r in ranked] == [1, 2, 3]
    by = {r["method"]: r for r in ranked}
    # mega-dagger: mean 0.6, sample sd 0.1
    assert by["mega-dagger"]["mean_overtake"] == pytest.approx(0.6)
    assert by["mega-dagger"]["mean_overtake_lo"] == pytest.approx(0.6 - HALF * 0.1)
    assert by["mega-dagger"]["mean_overtake_hi"] == pytest.approx(0.6 + HALF * 0.1)
    # hg-dagger-filter: mean 1.3 / 3, squared deviations sum to 0.14 / 3, sd = sqrt(0.07 / 3)
    sd = math.sqrt(0.07 / 3)
    assert by["hg-dagger-filter"]["mean_overtake"] == pytest.approx(1.3 / 3)
    assert by["hg-dagger-filter"]["mean_overtake_lo"] == pytest.approx(1.3 / 3 - HALF * sd)
    # iwr: mean 2.9 / 3, sd = sqrt(0.01 / 3); the upper bound 1.110 is clipped to a rate's 1
    sd = math.sqrt(0.01 / 3)
    assert by["iwr"]["mean_overtake_lo"] == pytest.approx(2.9 / 3 - HALF * sd)
    assert by["iwr"]["mean_overtake_hi"] == 1.0
    assert by["mega-dagger"]["mean_collision"] == pytest.approx(0.4)
    # paired by trial: iwr - mega-dagger = 0.5, 0.3, 0.3 (mean 1.1 / 3, sd = sqrt(0.04 / 3));
    # mega-dagger - filter = 0.1, 0.3, 0.1 (mean 0.5 / 3, the same sd)
    sd = math.sqrt(0.04 / 3)
    d = by["iwr"]["diff"]["mega-dagger"]
    assert (d["n"], d["mean"]) == (3, pytest.approx(1.1 / 3))
    assert (d["lo"], d["hi"]) == (pytest.approx(1.1 / 3 - HALF * sd), pytest.approx(1.1 / 3 + HALF * sd))
    d = by["mega-dagger"]["diff"]["hg-dagger-filter"]
    assert (d["mean"], d["lo"]) == (pytest.approx(0.5 / 3), pytest.approx(0.5 / 3 - HALF * sd))
    assert by["hg-dagger-filter"]["diff"]["mega-dagger"]["mean"] == pytest.approx(-0.5 / 3)
    assert "mega-dagger" not in by["mega-dagger"]["diff"]  # no difference to itself
    # without the references on the track there are no differences
    alone = ranking_table(_rows("method-zoo", {"iwr": CURVES["iwr"]}), "method-zoo", "twin-straights")
    assert alone[0]["diff"] == {}


def test_ranking_ties_go_to_fewer_collisions_then_the_given_order() -> None:
    rows = _rows("z", {"bc": [[0.5, 0.5]] * 3, "dagger": [[0.5, 0.5]] * 3})
    # bc collides in every episode it does not overtake; dagger half as often (the rest time out)
    for r in rows:
        if r["method"] == "dagger" and r["metric"] == "collision_rate":
            r["value"] = 0.25
    assert [r["method"] for r in ranking_table(rows, "z", "twin-straights")] == ["dagger", "bc"]
    rows = _rows("z", {"bc": [[0.5, 0.5]] * 3, "dagger": [[0.5, 0.5]] * 3})
    assert [r["method"] for r in ranking_table(rows, "z", "twin-straights", methods=["dagger", "bc"])] == \
        ["dagger", "bc"]


def test_comparison_experiments_by_kind_paper_experiment_first() -> None:
    rows = _rows("method-zoo", CURVES) + _rows("method-comparison", CURVES) + _rows("sanity-rows", CURVES)
    manifest = {"protocols": {"method-zoo": {"kind": "method-comparison"}, "sanity-rows": {"kind": "ablation"},
                              "method-comparison": {"kind": "method-comparison"}}}
    assert comparison_experiments(rows, manifest) == ["method-comparison", "method-zoo"]
    assert comparison_experiments(rows, {}) == ["method-comparison"]  # no manifest: the name alone
    assert comparison_experiments(_rows("method-zoo", CURVES), {}) == []
    # the headline table reads the experiment it is given
    assert {r["method"] for r in headline_table(rows, "method-zoo")} == set(CURVES)
    assert headline_table(_rows("method-zoo", CURVES)) == []  # the default stays the paper's


# ------------------------------------------------------------------------------------ report

def _log(path: Path, recs: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps({"rollout": i, **r}) + "\n" for i, r in enumerate(recs)))


def _zoo_dir(out: Path, rows: list[dict], names: tuple[str, ...] = ("method-zoo",)) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    _write_table(rows, out / "results", RESULTS_SCHEMA)
    # training records of iwr in the last experiment: two rollouts per trial
    training = [{"experiment": names[-1], "method": "iwr", "track": "twin-straights", "trial": t, "parameter": "",
                 "parameter_value": None, "rollout": k, "outcome": "overtake", "num_steps": 10, "expert_steps": 5,
                 "num_kept": 5, "dataset_kept": 5 * k, "relabelled": 0, "loss": 0.1 * k}
                for t in range(3) for k in (1, 2)]
    _write_table(training, out / "training", TRAINING_SCHEMA)
    _write_table([], out / "runs", RUNS_SCHEMA)
    _write_table([], out / "collisions", COLLISIONS_SCHEMA)
    protocols = {}
    for name in names:
        p = load_protocol("method-zoo", "tiny", {"methods": list(CURVES), "trials": 3, "name": name})
        protocols[name] = p.model_dump(mode="json")
        units = {(pu.unit.method, pu.unit.trial): pu.unit.uid for pu in plan_units(p)}
    # human effort of the last protocol's units: iwr's trials drove 6 and 2 expert steps per rollout
    _log(unit_dir(out, units["iwr", 0]) / "log.jsonl",
         [{"expert_steps": 6, "takeovers": 2, "context_switches": 3}] * 2)
    _log(unit_dir(out, units["iwr", 1]) / "log.jsonl",
         [{"expert_steps": 2, "takeovers": 1, "context_switches": 1}] * 2)
    (out / "manifest.json").write_text(json.dumps({"profile": "tiny", "experiments": list(names),
                                                   "protocols": protocols}))
    return out


def test_report_of_a_method_comparison_named_otherwise(tmp_path: Path) -> None:
    out = _zoo_dir(tmp_path / "zoo", _rows("method-zoo", CURVES))
    text = write_report(out).read_text()
    assert "## Method comparison: method-zoo\n" in text
    assert "(paper Fig. 6)" not in text  # the paper's section is only the paper's experiment
    assert "3 methods, 3 trials each" in text
    # the headline table: mega-dagger's mean over checkpoints 60.0% [35, 85] (0.6 -+ 0.248)
    assert "| twin-straights | MEGA-DAgger | 3 |" in text and "60.0% [35, 85]" in text
    # the ranking, best first, with the t intervals and the paired differences in points
    lines = text.splitlines()
    top = lines.index("### twin-straights: ranking (method-zoo)")
    table = [ln for ln in lines[top:] if ln.startswith("| ")][:4]
    assert table[0] == ("| rank | method | trials | mean over checkpoints: overtakes | collisions "
                        "| overtakes vs MEGA-DAgger | overtakes vs HG-DAgger + filter |")
    # iwr: 96.7% [82, 100] (clipped); vs MEGA-DAgger 0.367 -+ 0.287; vs the filter 0.533 -+ 0.287
    assert table[1] == "| 1 | IWR | 3 | 96.7% [82, 100] | 3.3% [0, 18] | +36.7 pp [+8.0, +65.4] | +53.3 pp [+24.6, +82.0] |"
    assert table[2] == "| 2 | MEGA-DAgger | 3 | 60.0% [35, 85] | 40.0% [15, 65] | — | +16.7 pp [-12.0, +45.4] |"
    assert table[3].startswith("| 3 | HG-DAgger + filter | 3 | 43.3% [5, 81] | 56.7% [19, 95] | -16.7 pp [-45.4, +12.0] | — |")
    # the curves' figure under the experiment's own name
    assert (out / "figures" / "method_zoo_twin_straights.png").exists()
    assert "figures/method_zoo_twin_straights.png" in text
    assert not (out / "figures" / "fig6_twin_straights.png").exists()
    # its training diagnostics: iwr's checkpoint swing |0 - 0|, |1.0 - 0.8|, |0| -> 6.7%; the noise
    # sqrt(2/pi) * sqrt(2 p (1 - p) / 100) at p = 1, 0.9, 1 -> 0.0339 / 3 = 1.1%
    diagnostics = text[text.index("### Training diagnostics (method-zoo)\n"):]
    line = next(x for x in diagnostics.splitlines() if x.startswith("| twin-straights | IWR | 3 |"))
    assert line.endswith("| 6.7% / 1.1% |"), line
    assert (out / "figures" / "training_method_zoo_twin_straights.png").exists()
    # the human-effort table: iwr's two trials, (6 + 6 + 2 + 2) / 4 = 4.0 expert steps per rollout
    assert "| method-zoo | — | twin-straights | IWR | 2 | 4 | 4.0 | 1.50 | 2.00 |" in text
    # the paper's Fig. 6 verdicts are checked on the zoo's rows too, named by the experiment
    assert "Fig. 6, twin-straights (method-zoo), mean over checkpoints:" in text


def test_report_with_the_paper_comparison_and_another_keeps_them_apart(tmp_path: Path) -> None:
    other = {m: [[v * 0.5 for v in t] for t in trials] for m, trials in CURVES.items()}
    rows = _rows("method-comparison", CURVES) + _rows("method-zoo", other)
    out = _zoo_dir(tmp_path / "both", rows, names=("method-comparison", "method-zoo"))
    text = write_report(out).read_text()
    paper_at, zoo_at = text.index("## Method comparison (paper Fig. 6)"), text.index("## Method comparison: method-zoo")
    assert paper_at < zoo_at
    # the paper's section has no ranking; the zoo's reads only its own rows (means halved: 30.0%)
    assert "ranking (method-comparison)" not in text
    zoo = text[zoo_at:]
    assert "| 2 | MEGA-DAgger | 3 | 30.0% [18, 42] |" in zoo
    assert (out / "figures" / "fig6_twin_straights.png").exists()
    assert (out / "figures" / "method_zoo_twin_straights.png").exists()
    # training records of the zoo only: its diagnostics, none under the paper's title
    assert "### Training diagnostics (method-zoo)\n" in zoo and "### Training diagnostics\n" not in text


def test_cli_headline_prints_every_method_comparison_under_its_name() -> None:
    import io

    from rich.console import Console

    from megadagger.cli.reproduce import _headline

    rows = _rows("method-comparison", CURVES) + _rows("method-zoo", CURVES)
    manifest = {"protocols": {"method-zoo": {"kind": "method-comparison"},
                              "method-comparison": {"kind": "method-comparison"}}}
    buf = io.StringIO()
    _headline(rows, Console(file=buf, width=200, color_system=None), manifest)
    titles = [ln for ln in buf.getvalue().splitlines() if "overtake rate, mean of" in ln]
    assert [t.split(":")[0] for t in titles] == ["twin-straights", "method-zoo, twin-straights"]
    assert buf.getvalue().count("0.60 [0.35, 0.85]") == 2  # MEGA-DAgger's mean over checkpoints, twice
    buf = io.StringIO()
    _headline(rows, Console(file=buf, width=200, color_system=None))  # no manifest: the paper's only
    assert "method-zoo" not in buf.getvalue() and "0.60 [0.35, 0.85]" in buf.getvalue()
