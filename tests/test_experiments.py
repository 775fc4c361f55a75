"""Experiment protocols, the runner (process pool, Ray, kill + resume) and the report."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from megadagger.experiments import (
    ProtocolError,
    UnitFailed,
    builtin_protocols,
    load_protocol,
    plan_units,
    reproduce,
)
from megadagger.experiments.report import write_report
from megadagger.experiments.results import headline_table, load_results, training_log
from megadagger.experiments.rolloutlog import trim_rollout_log

ALL = ["filter-study", "method-comparison", "experts-table", "collision-map", "beta-sweep", "epsilon-sweep",
       "decline-ablation", "method-zoo", "sanity-rows", "table3-novices"]


def test_every_paper_result_has_a_protocol_that_validates_in_every_profile() -> None:
    assert builtin_protocols() == ALL
    for name in ALL:
        for profile in ("paper", "quick", "tiny"):
            p = load_protocol(name, profile)
            assert p.name == name and p.profile == profile
    paper = load_protocol("method-comparison", "paper")
    assert paper.training.rollouts == 1000 and paper.trials == 5 and paper.evaluation.rollouts == 100
    assert set(paper.methods) == {"mega-dagger", "hg-dagger-filter", "hg-dagger", "dagger", "bc"}
    fs = load_protocol("filter-study", "paper")
    assert fs.parameter is not None and fs.parameter.values == tuple(round(0.1 * k, 1) for k in range(1, 11))


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("name: x\nkind: method-comparison\nmethods: [mega-dagger]\ntrials: 0\n", "trials"),
        ("name: x\nkind: method-comparison\nmethods: [magic-dagger]\n", "methods"),
        ("name: x\nkind: filter-study\nmethods: [hg-dagger-filter]\n", "parameter"),
        ("name: x\nkind: method-comparison\nmethods: [bc]\ntraining: {rollouts: 10, batchsize: 3}\n", "training.batchsize"),
        ("name: x\nkind: method-comparison\nmethods: [bc]\nexperts: {p_undesired: 1.5}\n", "experts.p_undesired"),
        ("name: x\nkind: lap-time\n", "kind"),
        ("name: x\nkind: method-comparison\nmethods: [bc]\ntraining: {rollouts: 10, checkpoint_every: 20}\n", "checkpoint_every"),
        ("name: x\nkind: beta-sweep\nmethods: [hg-dagger-filter]\nparameter: {name: filter_beta, values: [-5, 7.5]}\n",
         "filter_beta value -5"),
        ("name: x\nkind: filter-study\nmethods: [hg-dagger-filter]\nparameter: {name: p_undesired, values: [0.5, 1.5]}\n",
         "p_undesired value 1.5"),
        ("name: x\nkind: epsilon-sweep\nmethods: [mega-dagger]\nparameter: {name: epsilon, values: [1.2]}\n", "epsilon value 1.2"),
        ("name: x\nkind: beta-sweep\nmethods: [hg-dagger-filter]\nparameter: {name: epsilon, values: [0.9]}\n",
         "sweeps parameter 'filter_beta'"),
        ("name: x\nkind: experts-table\nsource_method: mega-daggr\nevaluation: {seed: 10}\n", "source_method"),
        ("name: x\nkind: experts-table\ntrials: 3\nevaluation: {seed: 0}\n", "source_evaluation.seed"),
        ("name: x\nkind: experts-table\ntrials: 3\nevaluation: {seed: -2}\n", "evaluation.seed: Input should be greater than or equal to 0"),
        ("name: x\nkind: method-comparison\nmethods: [bc]\nprofiles: {paper2: {training.rollouts.x: 3}}\n"
         "training: {rollouts: 10}\n", "profile paper2"),
    ],
)
def test_bad_protocols_give_field_level_errors(tmp_path: Path, text: str, fragment: str) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ProtocolError) as exc:
        load_protocol(f, "paper2" if "paper2" in text else "paper")
    assert str(f) in str(exc.value) and fragment in str(exc.value)


def test_unknown_profile_and_experiment() -> None:
    with pytest.raises(ProtocolError, match="no profile 'huge'"):
        load_protocol("method-comparison", "huge")
    with pytest.raises(ProtocolError, match="unknown experiment"):
        load_protocol("fig-99")


def test_shared_units_are_planned_once() -> None:
    mc = plan_units(load_protocol("method-comparison", "quick"))
    et = plan_units(load_protocol("experts-table", "quick"))
    mc_ids = {p.unit.uid for p in mc if p.unit.method == "mega-dagger"}
    et_src = {p.unit.uid for p in et if p.role == "source"}
    assert et_src and et_src <= mc_ids  # Table III reuses Fig. 6's MEGA-DAgger training runs
    assert len(mc) == 5 * 2 and len({p.unit.uid for p in mc}) == 10
    # Table III scores the chosen checkpoint on episodes it was not chosen on
    pol = [p.unit for p in et if p.role == "policy"]
    src = load_protocol("experts-table", "quick").source_evaluation
    assert pol and all(u.spec["evaluation"]["seed"] != src.seed for u in pol)
    # expert evaluations do not depend on training settings
    ex = [p.unit for p in et if p.role == "expert"]
    et2 = plan_units(load_protocol("experts-table", "quick", {"training.updates_per_round": 7}))
    assert {u.uid for u in ex} == {p.unit.uid for p in et2 if p.role == "expert"}
    # the tiny profile shares its training runs too (what the tests exercise)
    tiny_src = {p.unit.uid for p in plan_units(load_protocol("experts-table", "tiny")) if p.role == "source"}
    assert tiny_src <= {p.unit.uid for p in plan_units(load_protocol("method-comparison", "tiny"))}


def _rows_without_timing(out: Path, table: str = "results") -> list[dict]:
    """A saved table (results by default) with NaN made comparable (NaN != NaN)."""
    rows = pq.read_table(out / f"{table}.parquet").to_pylist()
    rows = [{k: ("nan" if isinstance(v, float) and v != v else v) for k, v in r.items()} for r in rows]
    return sorted(rows, key=lambda r: json.dumps(r, sort_keys=True, default=str))


def test_tiny_profile_end_to_end_in_a_process_pool_and_report(tmp_path: Path) -> None:
    out = tmp_path / "run"
    tables = reproduce(["method-comparison", "experts-table"], profile="tiny", out=out, workers=2, quiet=True)
    assert tables["missing_units"] == 0
    metrics = {r["metric"] for r in tables["results"]}
    assert {"overtake_rate", "collision_rate", "dataset_removal_ratio"} <= metrics
    for r in tables["results"]:
        if r["metric"].endswith("_rate"):
            assert 0.0 <= r["value"] <= 1.0
    runs = load_results(out)["runs"]
    in_git = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True,
                            cwd=Path(__file__).parent).returncode == 0
    for r in runs:
        assert json.loads(r["versions"])["numpy"] and r["wall_time_s"] > 0 and r["config"]
        if in_git:
            assert len(r["git_commit"].split("+")[0]) == 40
    head = headline_table(tables["results"])
    assert {h["method"] for h in head} == {"mega-dagger", "hg-dagger"}
    # resuming a finished run recomputes nothing and gives the same table
    before = _rows_without_timing(out)
    t0 = time.time()
    reproduce(["method-comparison", "experts-table"], profile="tiny", out=out, workers=2, resume=True, quiet=True)
    assert time.time() - t0 < 20 and _rows_without_timing(out) == before
    # without --resume an existing run is refused, nothing overwritten
    with pytest.raises(FileExistsError, match="--resume"):
        reproduce(["method-comparison", "experts-table"], profile="tiny", out=out, workers=1, quiet=True)
    # resuming only one of the experiments keeps the other in the manifest and the tables
    t_sub = reproduce(["method-comparison"], profile="tiny", out=out, workers=1, resume=True, quiet=True)
    assert {r["experiment"] for r in t_sub["results"]} == {"method-comparison", "experts-table"}
    assert _rows_without_timing(out) == before
    assert json.loads((out / "manifest.json").read_text())["experiments"] == ["experts-table", "method-comparison"]
    # ... but a different profile on the same directory is refused
    with pytest.raises(FileExistsError, match="'tiny'-profile run"):
        reproduce(["method-comparison"], profile="quick", out=out, workers=1, resume=True, quiet=True)
    md = write_report(out)
    text = md.read_text()
    assert "Method comparison (paper Fig. 6)" in text and "Table III" in text
    training = load_results(out)["training"]
    n_rollouts = {(r["method"], r["trial"]): r["rollout"] for r in training if r["experiment"] == "method-comparison"}
    assert n_rollouts and all(n == max(r["rollout"] for r in training) for n in n_rollouts.values())
    assert "Training diagnostics" in text and (out / "figures" / "training_twin_straights.png").exists()
    assert (out / "report.html").exists() and list((out / "figures").glob("*.png"))


def test_a_failing_unit_is_reported_and_the_finished_ones_are_kept(tmp_path: Path, monkeypatch) -> None:
    import megadagger.experiments.runner as runner

    out = tmp_path / "run"
    real = runner.run_unit
    calls = []

    def flaky(unit_json, out_dir):
        calls.append(unit_json["method"])
        if len(calls) == 2:
            raise RuntimeError("disk full")
        return real(unit_json, out_dir)

    monkeypatch.setattr(runner, "run_unit", flaky)
    with pytest.raises(UnitFailed, match="disk full") as exc:
        reproduce(["method-comparison"], profile="tiny", out=out, workers=1, quiet=True)
    assert exc.value.unit.method == "hg-dagger"
    assert len(list(out.glob("units/*/result.json"))) == 1
    assert "failed: RuntimeError: disk full" in (out / "runner.log").read_text()
    monkeypatch.setattr(runner, "run_unit", real)
    tables = reproduce(["method-comparison"], profile="tiny", out=out, workers=1, resume=True, quiet=True)
    assert tables["missing_units"] == 0


def test_a_bad_track_fails_before_any_work(tmp_path: Path) -> None:
    from megadagger.tracks import TrackError

    out = tmp_path / "run"
    with pytest.raises(TrackError):
        reproduce(["method-comparison"], profile="tiny", tracks=[str(tmp_path / "no-such-track")], out=out,
                  workers=1, quiet=True)
    assert not (out / "units").exists()


def test_report_renders_from_saved_tables_only(tmp_path: Path) -> None:
    out = tmp_path / "run"
    reproduce(["filter-study"], profile="tiny", out=out, workers=1, quiet=True)
    # delete everything but the saved tables and the manifest: the report must still render
    import shutil

    shutil.rmtree(out / "units")
    text = write_report(out).read_text()
    assert "r_β paper | 0.34" in text


def test_local_ray_instance_runs_the_tiny_profile(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    out = tmp_path / "ray"
    tables = reproduce(["method-comparison"], profile="tiny", out=out, workers=2, ray_address="local", quiet=True)
    assert tables["missing_units"] == 0
    ref = tmp_path / "pool"
    reproduce(["method-comparison"], profile="tiny", out=ref, workers=1, quiet=True)
    assert _rows_without_timing(out) == _rows_without_timing(ref)


def test_kill_dash_nine_then_resume_equals_an_uninterrupted_run(tmp_path: Path) -> None:
    ref = tmp_path / "ref"
    overrides = {"training.rollouts": 8, "training.checkpoint_every": 2}
    reproduce(["method-comparison"], profile="tiny", out=ref, workers=1, quiet=True, overrides=overrides)

    out = tmp_path / "killed"
    code = (
        "from megadagger.experiments import reproduce\n"
        f"reproduce(['method-comparison'], profile='tiny', out={str(out)!r}, workers=1, quiet=True, "
        f"overrides={overrides!r})\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    # kill once the first unit has evaluated a checkpoint but has not finished
    while time.time() < deadline:
        evals = list(out.glob("units/*/evals/*.json"))
        if evals and not list(out.glob("units/*/result.json")):
            break
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run finished before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not list(out.glob("units/*/result.json"))
    tables = reproduce(["method-comparison"], profile="tiny", out=out, workers=1, resume=True, quiet=True,
                       overrides=overrides)
    assert tables["missing_units"] == 0
    assert _rows_without_timing(out) == _rows_without_timing(ref)
    # the killed unit's log was trimmed back to its checkpoint before it went on: no repeats
    for log in out.glob("units/*/log.jsonl"):
        assert [json.loads(x)["rollout"] for x in log.read_text().splitlines()] == list(range(8))
    assert _rows_without_timing(out, "training") == _rows_without_timing(ref, "training")


def test_training_log_is_one_based_and_keeps_the_resumed_record(tmp_path: Path) -> None:
    lines = [{"rollout": 0, "outcome": "overtake", "num_steps": 10, "expert_steps": 4, "num_kept": 4,
              "dataset_kept": 4, "loss": 0.5},
             {"rollout": 1, "outcome": "collision_wall", "num_steps": 8, "expert_steps": 8, "num_kept": 3,
              "dataset_kept": 7, "loss": 0.25},
             # resumed from the checkpoint after rollout 1: rollout 1 is logged again
             {"rollout": 1, "outcome": "overtake", "num_steps": 9, "expert_steps": 2, "num_kept": 2,
              "dataset_kept": 6, "loss": None, "resolver": {"old_replaced": 3, "new_replaced": 1}}]
    (tmp_path / "log.jsonl").write_text("\n".join(json.dumps(r) for r in lines) + "\n")
    recs = training_log(tmp_path)
    assert [r["rollout"] for r in recs] == [1, 2]
    assert recs[1]["outcome"] == "overtake" and recs[1]["dataset_kept"] == 6 and recs[1]["num_steps"] == 9
    assert recs[1]["loss"] != recs[1]["loss"]  # None (no update) becomes NaN
    assert [r["relabelled"] for r in recs] == [0, 3]  # stored labels the resolver replaced
    assert training_log(tmp_path / "missing") == []
    # a record cut by a kill: skipped with a warning that names the file and line
    (tmp_path / "log.jsonl").write_text(json.dumps(lines[0]) + "\n" + json.dumps(lines[1])[:20] + "\n")
    with pytest.warns(UserWarning, match=r"log\.jsonl: line 2"):
        assert [r["rollout"] for r in training_log(tmp_path)] == [1]


def test_trim_rollout_log_drops_what_a_resumed_run_writes_again(tmp_path: Path) -> None:
    log = tmp_path / "log.jsonl"
    recs = [json.dumps({"rollout": r, "loss": 0.1 * r}) for r in range(5)]
    log.write_text("\n".join(recs) + "\n" + recs[0][:9])  # last line cut by a kill
    assert trim_rollout_log(log, 3) == 3
    assert log.read_text() == "".join(r + "\n" for r in recs[:3])
    assert trim_rollout_log(tmp_path / "none.jsonl", 3) == 0 and not (tmp_path / "none.jsonl").exists()


def test_report_checkpoint_swing_against_hand_computed_values(tmp_path: Path) -> None:
    from megadagger.experiments.results import (
        COLLISIONS_SCHEMA,
        RESULTS_SCHEMA,
        RUNS_SCHEMA,
        TRAINING_SCHEMA,
        _write_table,
    )

    base = {"experiment": "method-comparison", "method": "hg-dagger", "track": "twin-straights", "trial": 0,
            "parameter": "", "parameter_value": None}
    rows = []
    for ck, ov in ((1, 0.5), (2, 0.7), (3, 0.4)):
        rows += [{**base, "checkpoint": ck, "metric": "overtake_rate", "value": ov},
                 {**base, "checkpoint": ck, "metric": "collision_rate", "value": 1 - ov},
                 {**base, "checkpoint": ck, "metric": "n", "value": 100.0}]
    training = [{**{k: base[k] for k in ("experiment", "method", "track", "trial", "parameter", "parameter_value")},
                 "rollout": r, "outcome": "overtake", "num_steps": 10, "expert_steps": 5, "num_kept": 5,
                 "dataset_kept": 5 * r, "relabelled": 0, "loss": 0.1 * r} for r in (1, 2, 3)]
    mega = {**training[0], "method": "mega-dagger"}
    # stored before rollout r: 10 * (r - 1); rewritten: 4 of 10 after rollout 2, 5 of 20 after rollout 3
    training += [{**mega, "rollout": r, "num_kept": 10, "dataset_kept": 10 * r, "relabelled": rw}
                 for r, rw in ((1, 0), (2, 4), (3, 5))]
    _write_table(rows, tmp_path / "results", RESULTS_SCHEMA)
    _write_table([], tmp_path / "runs", RUNS_SCHEMA)
    _write_table([], tmp_path / "collisions", COLLISIONS_SCHEMA)
    _write_table(training, tmp_path / "training", TRAINING_SCHEMA)
    text = write_report(tmp_path).read_text()
    # |0.7-0.5| and |0.4-0.7| -> 25.0%; noise: sqrt(2/pi) * sqrt(2 p (1-p) / 100) at p = 0.6, 0.55 -> 5.6%
    diagnostics = text[text.index("### Training diagnostics"):]
    line = next(x for x in diagnostics.splitlines() if x.startswith("| twin-straights | HG-DAgger | 1 |"))
    assert line.endswith("| 25.0% / 5.6% |"), line
    assert "| 0.100 / 0.300 | 15 | 50.0% | – |" in line  # loss first/last tenth (1 rollout each), size, share
    line = next(x for x in diagnostics.splitlines() if x.startswith("| twin-straights | MEGA-DAgger | 1 |"))
    assert "| 30 | 50.0% | – / 25.0% |" in line, line  # nothing stored before rollout 1: no share


def test_saved_manifests_stay_readable_after_new_checks() -> None:
    from pydantic import ValidationError

    from megadagger.experiments import Protocol

    old = load_protocol("experts-table", "quick").model_dump(mode="json")
    old["evaluation"]["seed"] = 0  # written before Table III was scored on held-out episodes
    with pytest.raises(ValidationError, match="source_evaluation.seed"):
        Protocol.model_validate(old)
    p = Protocol.from_manifest(old)
    assert p.evaluation.seed == 0 and plan_units(p)


def test_rolling_mean_of_the_training_curves_skips_rounds_without_an_update() -> None:
    import numpy as np

    from megadagger.experiments.report import _rolling_nanmean

    y = np.array([np.nan, 1.0, 3.0, np.nan, 5.0, np.nan, np.nan])
    np.testing.assert_allclose(_rolling_nanmean(y, 2), [np.nan, 1.0, 2.0, 3.0, 5.0, 5.0, np.nan])


def test_git_commit_is_dirty_only_when_the_package_source_changed(tmp_path: Path) -> None:
    from megadagger.experiments.provenance import _git_commit

    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True, text=True).stdout

    (tmp_path / "pkg").mkdir()
    (tmp_path / "results").mkdir()
    (tmp_path / "pkg" / "code.py").write_text("x = 1\n")
    (tmp_path / "results" / "runner.log").write_text("start\n")
    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@example.org", "commit", "-qm", "init")
    head = git("rev-parse", "HEAD").strip()
    assert _git_commit(tmp_path / "pkg") == head
    (tmp_path / "results" / "runner.log").write_text("start\ndone\n")  # a run's own output
    assert _git_commit(tmp_path / "pkg") == head
    (tmp_path / "pkg" / "code.py").write_text("x = 2\n")
    assert _git_commit(tmp_path / "pkg") == head + "+dirty"
    assert _git_commit(tmp_path / "results") == head + "+dirty"


def test_report_regathers_the_tables_of_a_partial_run(tmp_path: Path) -> None:
    # `megadagger report DIR` rebuilds the tables from the finished units alone, as for a long run
    # that is still going or was interrupted, and says that the run is partial
    from typer.testing import CliRunner

    from megadagger.cli.main import app

    out = tmp_path / "run"
    reproduce(["method-comparison"], profile="tiny", out=out, workers=1, quiet=True)
    full = _rows_without_timing(out)
    units = sorted((out / "units").glob("train-*"))
    assert len(units) == 2
    (units[0] / "result.json").unlink()  # one training unit unfinished, the other done
    for t in ("results", "runs", "training", "collisions"):
        for ext in ("parquet", "csv"):
            (out / f"{t}.{ext}").unlink(missing_ok=True)
    r = CliRunner().invoke(app, ["report", str(out)])
    assert r.exit_code == 0, r.output
    part = _rows_without_timing(out)
    gone = units[0].name.split("-t")[0].removeprefix("train-")
    assert part and part == [row for row in full if row["method"] != gone]
    assert "**Partial run:** 1 of 2 planned units" in (out / "report.md").read_text()
