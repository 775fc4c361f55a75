"""A report that is true for the tracks it ran: names instead of paths, the paper's maps
recognised, track-dependent caveats only where they apply, ours beside the authors' curves on
Map 1 / Map 2, and a CLI headline table whose numbers survive a 100-column terminal."""

from __future__ import annotations

import io
import json
import re
import shutil
from pathlib import Path

import pytest
from rich.console import Console

from megadagger.experiments import paper
from megadagger.experiments.paper import paper_map, track_label, track_labels
from megadagger.experiments.report import track_caveats, write_report
from megadagger.experiments.results import headline_table, load_results

from .test_report_verdicts import write_tables

SHARED_TRACKS = Path(__file__).resolve().parents[1] / ".." / "shared" / "tracks"
GENERATED = "the project's own generated track"
DIFFERENT = "a different track"


def test_paper_maps_are_recognised_by_name_and_other_tracks_are_not() -> None:
    for t in ("General1", "../tracks/General1", "/data/x/General1/", "/data/General1/General1_map.yaml",
              "example_map"):
        assert paper_map(t) == "Map 1", t
    for t in ("map0", "some/where/map0", "maps/map0/map0_map.yaml"):
        assert paper_map(t) == "Map 2", t
    for t in ("twin-straights", "my_map0", "General1_copy", "/tmp/nothing/here"):
        assert paper_map(t) is None, t
    assert track_label("../shared/tracks/General1") == "General1 (Map 1)"
    assert track_label("/d/map0/map0_map.yaml") == "map0 (Map 2)"
    assert track_label("/data/my_track/my_track_map.yaml") == "my_track"
    assert track_label("twin-straights") == "twin-straights"
    # two tracks with the same name stay apart
    assert track_labels(["a/ring", "b/ring", "twin-straights"]) == {
        "a/ring": "a/ring", "b/ring": "b/ring", "twin-straights": "twin-straights"}


def test_a_renamed_copy_of_map_1_is_recognised_by_its_content(tmp_path: Path) -> None:
    src = SHARED_TRACKS / "General1"
    if not src.is_dir():
        pytest.skip(f"the paper's maps are not available at {SHARED_TRACKS} (read-only shared data)")
    dst = tmp_path / "renamed_track"
    shutil.copytree(src, dst)
    paper._paper_map_by_content.cache_clear()
    assert paper_map(str(dst)) == "Map 1"
    assert paper_map(str(SHARED_TRACKS / "map0")) == "Map 2"
    # the same directory with lane 0 moved by 5 cm is another track (for the report as for the
    # per-track settings), and so is a directory that is called General1 but holds it
    lane = dst / "lane_1_optim.csv"
    out = []
    for ln in lane.read_text().splitlines():  # "s_m; x_m; y_m; ..." rows under '#' comments
        if ln.startswith("#") or not ln.strip():
            out.append(ln)
        else:
            cols = ln.split(";")
            out.append(";".join([cols[0], f"{float(cols[1]) + 0.05:.6f}", *cols[2:]]))
    lane.write_text("\n".join(out) + "\n")
    named = tmp_path / "General1"
    shutil.copytree(dst, named)
    paper._paper_map_by_content.cache_clear()
    assert paper_map(str(dst)) is None
    assert paper_map(str(named)) is None
    assert track_label(str(named)) == "General1"


def test_track_caveats_apply_only_to_the_tracks_that_ran() -> None:
    ours = " ".join(track_caveats(["twin-straights"]))
    assert GENERATED in ours and DIFFERENT in ours and "twin-straights is" in ours
    theirs = " ".join(track_caveats(["../shared/tracks/General1", "x/map0"]))
    assert GENERATED not in theirs and DIFFERENT not in theirs
    assert "General1 (Map 1) is the paper's Map 1 (f1tenth_gym's example map)" in theirs and "Map 2" in theirs
    mixed = track_caveats(["twin-straights", "x/map0"])
    assert len(mixed) == 2 and GENERATED in mixed[0] and "map0 (Map 2) is the paper's Map 2" in mixed[1]


CURVES = {"mega-dagger": [[0.4 + 0.02 * k for k in range(10)], [0.5] * 10],
          "hg-dagger-filter": [[0.3] * 10, [0.35] * 10],
          "hg-dagger": [[0.2] * 10, [0.1] * 10]}
ROLLOUTS = list(paper.FIG6_ROLLOUTS)


def test_report_on_map_1_shows_the_authors_curves_as_the_same_track(tmp_path: Path) -> None:
    track = "/data/paper-maps/General1"  # as a user would pass it; the files need not be here
    text = write_report(write_tables(tmp_path, CURVES, ROLLOUTS, track=track)).read_text()
    assert track not in text and "/data/paper-maps" not in text  # names, never paths
    assert GENERATED not in text and DIFFERENT not in text
    assert "authors' published curves on the same track (Map 1" in text
    assert "### General1 (Map 1): ours beside the authors' published curves (same track)" in text
    rows = {int(m.group(1)): m.group(0) for m in re.finditer(r"^\| (\d+) \| .*$", text, re.M)}
    assert sorted(rows) == ROLLOUTS  # every checkpoint 100 ... 1000, once
    # at 300: ours (trial means 0.44 and 0.5 -> 0.47; two trials: Wilson over 200 episodes) and the authors'
    mega, filt, hg = (paper.FIG6["Map 1"][m][2] for m in ("mega-dagger", "hg-dagger-filter", "hg-dagger"))
    assert rows[300].startswith("| 300 | 0.47 [0.40, 0.54] / 0.53 | ")
    assert (f"| {mega[0]:.2f} / {mega[1]:.2f} |" in rows[300] and f"| {filt[0]:.2f} / {filt[1]:.2f} |" in rows[300]
            and rows[300].endswith(f"| {hg[0]:.2f} / {hg[1]:.2f} |"))
    assert "Our run evaluated checkpoints" not in text  # same checkpoints on both sides
    assert "- **Tracks.** General1 (Map 1) is the paper's Map 1" in text
    assert (tmp_path / "figures" / "fig6_General1.png").exists()


def test_report_on_a_generated_track_keeps_its_caveats_and_quick_checkpoints_are_marked(tmp_path: Path) -> None:
    text = write_report(write_tables(tmp_path / "ours", CURVES, ROLLOUTS)).read_text()
    assert GENERATED in text and "the authors' published Map 1 curves (a different track)" in text
    assert "ours beside the authors'" not in text
    # a quick-profile run on Map 2: checkpoints 50, 100, 150 beside the authors' 100 ... 1000
    quick = {m: [v[:3] for v in trials] for m, trials in CURVES.items()}
    text = write_report(write_tables(tmp_path / "q", quick, [50, 100, 150], track="maps/map0/map0_map.yaml")).read_text()
    assert "Our run evaluated checkpoints 50, 100, 150; the authors' every 100 rollouts to 1000: only 100 is in both" in text
    rows = {int(m.group(1)): m.group(0) for m in re.finditer(r"^\| (\d+) \| .*$", text, re.M)}
    assert sorted(rows) == sorted({50, 150, *ROLLOUTS})
    assert rows[50].count("| – ") == 3 and rows[1000].startswith("| 1000 | – | 0.58 / 0.42 | – |")
    assert "Our summaries cover rollouts 50–150, the authors' 100–1000" in text
    assert GENERATED not in text and DIFFERENT not in text


def test_cli_headline_names_tracks_and_keeps_every_number_at_100_columns(tmp_path: Path) -> None:
    from megadagger.cli.reproduce import _headline

    track = "/a/rather/long/path/to/the/paper/maps/General1"
    out = write_tables(tmp_path, {**CURVES, "dagger": [[0.1] * 10] * 2, "bc": [[0.05] * 10] * 2}, ROLLOUTS,
                       track=track)
    rows = load_results(out)["results"]
    buf = io.StringIO()
    _headline(rows, Console(file=buf, width=100, color_system=None))
    shown = buf.getvalue()
    assert "General1 (Map 1)" in shown and "/a/rather" not in shown
    assert max(len(x) for x in shown.splitlines()) <= 100
    for r in headline_table(rows):
        for key in ("overtake", "mean_overtake", "final_overtake"):
            cell = f"{r[key]:.2f} [{r[key + '_lo']:.2f}, {r[key + '_hi']:.2f}]"
            assert cell in shown, (cell, shown)
        assert f"{r['collision']:.2f}" in shown
    assert "HG-DAgger + filter" in shown
    # narrower than that the cells wrap, but no digit is cut off
    buf = io.StringIO()
    _headline(rows, Console(file=buf, width=60, color_system=None))
    assert max(len(x) for x in buf.getvalue().splitlines()) <= 60
    # every number of every row is still there whole (a cell may wrap between its numbers)
    tokens = re.findall(r"\d\.\d\d", buf.getvalue())
    for r in headline_table(rows):
        for key in ("overtake", "mean_overtake", "final_overtake"):
            for part in (key, key + "_lo", key + "_hi"):
                assert f"{r[part]:.2f}" in tokens
    want = [f"{r[k]:.2f}" for r in headline_table(rows) for k in
            ("overtake", "overtake_lo", "overtake_hi", "collision", "mean_overtake", "mean_overtake_lo",
             "mean_overtake_hi", "final_overtake", "final_overtake_lo", "final_overtake_hi")]
    assert sorted(tokens) == sorted(want)


def _sweep_rows(experiment: str, method: str, parameter: str, values: list[float], track: str,
                overtakes: dict[float, float], removal: dict[float, float] | None = None) -> list[dict]:
    """One trial of a parameter study on one track: the final (and only other) checkpoint's
    overtake rate is ``overtakes[value]``, the first checkpoint's is 0.1 less."""
    rows: list[dict] = []
    for v in values:
        base = {"experiment": experiment, "method": method, "track": track, "trial": 0,
                "parameter": parameter, "parameter_value": v}
        for ck, ov in ((50, overtakes[v] - 0.1), (100, overtakes[v])):
            rows += [{**base, "checkpoint": ck, "metric": "overtake_rate", "value": ov},
                     {**base, "checkpoint": ck, "metric": "collision_rate", "value": 1.0 - ov},
                     {**base, "checkpoint": ck, "metric": "n", "value": 100.0}]
            if removal is not None:
                rows.append({**base, "checkpoint": ck, "metric": "dataset_removal_ratio", "value": removal[v]})
    return rows


def test_filter_study_and_sweeps_report_every_track_they_ran(tmp_path: Path) -> None:
    from megadagger.experiments.results import (
        COLLISIONS_SCHEMA,
        RESULTS_SCHEMA,
        RUNS_SCHEMA,
        _write_table,
    )

    map1, map2 = "/data/maps/General1", "/data/maps/map0"
    pus = [0.2, 1.0]
    rows: list[dict] = []
    # Map 1: the filter wins at both P(U); Map 2: it loses at P(U) = 1.0, and its r_β differ
    for track, filt, trunc, rb in ((map1, {0.2: 0.6, 1.0: 0.4}, {0.2: 0.5, 1.0: 0.3}, {0.2: 0.11, 1.0: 0.44}),
                                   (map2, {0.2: 0.6, 1.0: 0.2}, {0.2: 0.5, 1.0: 0.3}, {0.2: 0.13, 1.0: 0.66})):
        rows += _sweep_rows("filter-study", "hg-dagger-filter", "p_undesired", pus, track, filt, rb)
        rows += _sweep_rows("filter-study", "hg-dagger-random-trunc", "p_undesired", pus, track, trunc)
    # the beta sweep's best value is 70 on Map 1 (the paper's) and 30 on Map 2
    rows += _sweep_rows("beta-sweep", "hg-dagger-filter", "filter_beta", [30.0, 70.0], map1, {30.0: 0.3, 70.0: 0.5})
    rows += _sweep_rows("beta-sweep", "hg-dagger-filter", "filter_beta", [30.0, 70.0], map2, {30.0: 0.45, 70.0: 0.35})
    _write_table(rows, tmp_path / "results", RESULTS_SCHEMA)
    _write_table([], tmp_path / "runs", RUNS_SCHEMA)
    _write_table([], tmp_path / "collisions", COLLISIONS_SCHEMA)
    proto = {"tracks": [map1, map2], "trials": 1, "evaluation": {"rollouts": 100},
             "training": {"rollouts": 100, "updates_per_round": 150, "train_every": "rollout"}}
    (tmp_path / "manifest.json").write_text(json.dumps({
        "profile": "test", "experiments": ["filter-study", "beta-sweep"],
        "protocols": {"filter-study": proto, "beta-sweep": proto}}))
    text = write_report(tmp_path).read_text()

    assert "| r_β ours | 0.11 | 0.44 |" in text and "| r_β ours | 0.13 | 0.66 |" in text
    assert text.index("| r_β ours | 0.11 |") < text.index("| r_β ours | 0.13 |")  # protocol order
    assert "Fig. 5, General1 (Map 1): the filter overtakes more than random truncation at 2 of 2" in text
    assert "Fig. 5, map0 (Map 2): the filter overtakes more than random truncation at 1 of 2" in text
    assert "Table II, map0 (Map 2): r_β grows with P(U) — **agrees** (ours 0.13→0.66" in text
    assert "Fig. 8), General1 (Map 1): best β by final overtakes = 70 (paper: 70) — **agrees**" in text
    assert "Fig. 8), map0 (Map 2): best β by final overtakes = 30 (paper: 70) — **differs**" in text
    assert "| β (map0 (Map 2)) | 30 | 70 |" in text
    for name in ("fig5_filter_study_General1", "fig5_filter_study_map0", "beta-sweep_General1", "beta-sweep_map0"):
        assert (tmp_path / "figures" / f"{name}.png").exists(), name
    assert "/data/maps" not in text


def test_every_figure_and_the_header_name_the_cpu_models_that_made_the_units(tmp_path: Path) -> None:
    from megadagger.experiments.results import RUNS_SCHEMA, _write_table

    out = write_tables(tmp_path / "r", CURVES, ROLLOUTS)
    cpus = ["AMD EPYC", "Intel(R) Xeon(R) Processor", "AMD EPYC", None]  # None: made before it was recorded
    runs = [{"uid": f"u{i}", "kind": "train", "experiments": "method-comparison", "method": "bc",
             "track": "twin-straights", "trial": i, "seed": i, "parameter": "", "parameter_value": None,
             "config": "{}", "git_commit": "abc", "versions": "{}", "wall_time_s": 1.0, "finished": "x",
             "cpu_model": c} for i, c in enumerate(cpus)]
    _write_table(runs, out / "runs", RUNS_SCHEMA)
    text = write_report(out).read_text()
    expected = "CPU: AMD EPYC (2 units), Intel(R) Xeon(R) Processor (1 unit), not recorded (1 unit)."
    header = text.split("\n## ", 1)[0]
    assert expected in header
    figures = re.findall(r"^!\[.*\]\(figures/(\w+)\.png\)$", text, re.M)
    assert figures  # the comparison's curves at least
    for name in figures:  # the caption line after each figure ends with the CPU models
        caption = text.split(f"(figures/{name}.png)\n\n", 1)[1].split("\n", 1)[0]
        assert caption.endswith(expected), (name, caption)
    # one CPU kind: just its name
    _write_table(runs[:1], out / "runs", RUNS_SCHEMA)
    assert "; CPU: AMD EPYC.\n" in write_report(out).read_text()
    # units that recorded their numerics platform name it: one model name covers AVX2 and AVX-512
    plats = ["AuthenticAMD-AVX512-mkl", "AuthenticAMD-AVX2-mkl", "AuthenticAMD-AVX512-mkl"]
    _write_table([r | {"cpu_model": "AMD EPYC", "numerics_platform": pl} for r, pl in zip(runs[:3], plats, strict=True)],
                 out / "runs", RUNS_SCHEMA)
    assert ("CPU: AMD EPYC [AuthenticAMD-AVX512-mkl] (2 units), AMD EPYC [AuthenticAMD-AVX2-mkl] "
            "(1 unit).") in write_report(out).read_text()
