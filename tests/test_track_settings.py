"""Per-track settings (megadagger.tracks.settings): a settings file beside a track, the shipped
values for the paper's maps, protocol overrides, and that every value reaches the units and the
report."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

from megadagger.cli.evaluate import track_expert_settings
from megadagger.experiments import load_protocol, plan_units, reproduce
from megadagger.experiments.report import write_report
from megadagger.experiments.runner import track_settings_manifest
from megadagger.experiments.units import expert_params
from megadagger.scenarios import make_expert
from megadagger.tracks import TrackError, export_track, generate_track, load_track
from megadagger.tracks.settings import SETTINGS_FILE, lane_fingerprint, track_settings
from tests.conftest import shared_path

SETTINGS = """\
settings:
  training.filter_threshold: {value: -0.25, reason: "lanes hug the wall here"}
  experts.slowdown_buffer: {value: 3, reason: "short straights"}
"""


@pytest.fixture(scope="module")
def tiny_dir(tmp_path_factory) -> Path:
    """A small generated track in F1TENTH form with its own settings file."""
    d = tmp_path_factory.mktemp("tracks") / "tiny"
    export_track(generate_track(seed=3, length=150.0, name="tiny"), d)
    (d / SETTINGS_FILE).write_text(SETTINGS)
    return d


def test_settings_file_is_read_and_typed(tiny_dir: Path) -> None:
    sts = track_settings(load_track(tiny_dir))
    assert sts["training.filter_threshold"].value == -0.25
    assert sts["experts.slowdown_buffer"].value == 3 and isinstance(sts["experts.slowdown_buffer"].value, int)
    assert sts["training.filter_threshold"].default == 0.0  # the paper's value, reported beside it
    assert sts["experts.slowdown_buffer"].source.endswith(SETTINGS_FILE)
    assert sts["experts.slowdown_buffer"].reason == "short straights"
    # protocol overrides win over the file, key by key
    over = track_settings(load_track(tiny_dir), {"training.filter_threshold": -0.05})
    assert over["training.filter_threshold"].value == -0.05 and over["experts.slowdown_buffer"].value == 3


@pytest.mark.parametrize(("text", "fragment"), [
    ("settings:\n  training.lr: {value: 0.1}\n", "unknown per-track setting 'training.lr'"),
    ("settings:\n  experts.slowdown_buffer: {value: 2.5}\n", "experts.slowdown_buffer: expected a whole number"),
    ("settings:\n  training.filter_threshold: {reason: x}\n", "training.filter_threshold: missing 'value'"),
    ("settings: [1, 2]\n", "expected a mapping"),
])
def test_bad_settings_file_names_file_and_key(tmp_path: Path, tiny_dir: Path, text: str, fragment: str) -> None:
    d = tmp_path / "bad"
    export_track(load_track(tiny_dir), d)
    (d / SETTINGS_FILE).write_text(text)
    with pytest.raises(TrackError, match="megadagger-track.yaml") as exc:
        track_settings(load_track(d))
    assert fragment in str(exc.value)


def test_settings_reach_every_unit_and_the_experts(tiny_dir: Path) -> None:
    p = load_protocol("experts-table", "tiny", {"tracks": [str(tiny_dir)]})
    units = [pu.unit for pu in plan_units(p)]
    assert units
    for u in units:
        assert u.spec["experts"]["slowdown_buffer"] == 3
        if "training" in u.spec:
            assert u.spec["training"]["filter_threshold"] == -0.25
    ex = next(u for u in units if u.kind == "expert").spec["experts"]
    expert = make_expert(load_track(tiny_dir), 0.5, 5392, **expert_params(ex))
    assert expert.params.slowdown_buffer == 3
    # a track without settings plans with the protocol's own values
    plain = [pu.unit for pu in plan_units(load_protocol("experts-table", "tiny"))]
    assert all("slowdown_buffer" not in u.spec["experts"] for u in plain)
    assert all(u.spec["training"]["filter_threshold"] == 0.0 for u in plain if "training" in u.spec)
    man = track_settings_manifest([p])["experts-table"][str(tiny_dir)]
    assert {(s["key"], s["value"]) for s in man} == {("training.filter_threshold", -0.25),
                                                    ("experts.slowdown_buffer", 3)}


def test_reproduce_records_and_reports_the_track_settings(tmp_path: Path, tiny_dir: Path) -> None:
    out = tmp_path / "run"
    reproduce(["experts-table"], profile="tiny", tracks=[str(tiny_dir)], out=out, workers=1, quiet=True,
              overrides={"experts.count": 2, "evaluation.rollouts": 2})
    man = json.loads((out / "manifest.json").read_text())
    recorded = man["track_settings"]["experts-table"][str(tiny_dir)]
    assert {s["key"]: s["value"] for s in recorded} == {"training.filter_threshold": -0.25,
                                                       "experts.slowdown_buffer": 3}
    text = write_report(out).read_text()
    assert "Per-track setting, tiny:** `training.filter_threshold = -0.25` (project default 0" in text
    assert "`experts.slowdown_buffer = 3`" in text and "short straights" in text
    # the experts table was also counted the authors' way
    assert "authors' counting" in text


def test_paper_map_1_settings_are_built_in() -> None:
    g1 = load_track(shared_path("tracks", "General1"))
    sts = track_settings(g1)
    assert sts["training.filter_threshold"].value == -0.1
    assert "built-in" in sts["training.filter_threshold"].source
    assert sts["experts.min_lookahead"].value == 1.0
    assert sts["experts.beside_min_angle"].value == pytest.approx(math.radians(100.0))
    p = load_protocol("experts-table", "quick", {"tracks": [str(shared_path("tracks", "General1"))]})
    units = [pu.unit for pu in plan_units(p)]
    assert units and all(u.spec["experts"]["min_lookahead"] == 1.0 for u in units)
    assert all(u.spec["training"]["filter_threshold"] == -0.1 for u in units if "training" in u.spec)
    # evaluate / train build their experts with the same values
    kw, shown = track_expert_settings(g1)
    expert = make_expert(g1, 0.5, 5392, **kw)
    assert expert.params.pure_pursuit.min_l == 1.0
    assert expert.params.beside_min_angle == pytest.approx(math.radians(100.0))
    assert {st.key for st in shown} == {"experts.min_lookahead", "experts.beside_min_angle"}


def test_known_tracks_are_matched_by_content_not_name(tmp_path: Path, tiny_dir: Path) -> None:
    g1 = load_track(shared_path("tracks", "General1"))
    impostor = tmp_path / "General1"
    export_track(load_track(tiny_dir), impostor)
    (impostor / SETTINGS_FILE).unlink(missing_ok=True)
    assert lane_fingerprint(load_track(impostor)) != lane_fingerprint(g1)
    assert track_settings(load_track(impostor)) == {}


def test_track_settings_for_no_track_of_the_protocol_are_refused_before_any_work(tmp_path) -> None:
    from megadagger.experiments.protocol import ProtocolError
    from megadagger.experiments.runner import reproduce

    out = tmp_path / "out"
    with pytest.raises(ProtocolError, match=r"track_settings for \['twin-straightz'\] match none of its tracks"):
        reproduce(["method-comparison"], profile="tiny", out=out, workers=1, quiet=True,
                  overrides={"track_settings": {"twin-straightz": {"training.filter_threshold": -0.1}}})
    assert not out.exists()


@pytest.mark.parametrize("key", ["seed", "evaluation.seed"])
def test_negative_seeds_are_refused_when_the_protocol_is_read(key) -> None:
    from megadagger.experiments.protocol import ProtocolError, load_protocol

    with pytest.raises(ProtocolError, match=re.escape(key) + ": Input should be greater than or equal to 0"):
        load_protocol("method-comparison", "tiny", overrides={key: -5})
