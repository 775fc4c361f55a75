"""File-system faults: a full disk, an unreadable folder, non-finite sensor data.

Each test plants the fault (a device that is always full, a write that fails half way, a denied
listing, NaN odometry) and checks the promise: an ``error:`` line naming the path instead of
"wrote ...", the target left as it was, a listing error that says so, a bad message skipped and
counted. The tests run as root, where ``chmod 000`` does not stop reading, so the denied listing is
simulated (and also tried for real where the tests run as another user).
"""

from __future__ import annotations

import copy
import errno
import os
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from megadagger.cli.main import app
from megadagger.tracks import io as track_io
from megadagger.tracks import load_track
from megadagger.tracks.errors import TrackError

SRC = Path(__file__).resolve().parents[1] / "src" / "megadagger"


def _cli(*args: str):
    return CliRunner().invoke(app, list(args))


def _snapshot(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


# ----------------------------------------------------------------------------- figures

@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full on this system")
def test_a_figure_written_to_a_full_device_is_an_error_not_wrote() -> None:
    r = _cli("tracks", "show", "twin-straights", "--out", "/dev/full", "--dpi", "20")
    assert r.exit_code == 1, r.output
    assert "wrote" not in r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: /dev/full:"), r.output
    assert "No space left on device" in lines[0]
    assert Path("/dev/full").is_char_device()  # written in place, never replaced by a file


class _HalfWrittenFigure:
    """A figure whose PNG writer fails half way, as a full disk does."""

    def savefig(self, f, **kwargs) -> None:
        f.write(b"\x89PNG half")
        raise OSError(errno.ENOSPC, "No space left on device")


def test_a_failed_figure_write_keeps_the_previous_file_and_names_the_path(tmp_path) -> None:
    from megadagger.io.figures import save_figure

    target = tmp_path / "plot.png"
    target.write_bytes(b"the previous figure")
    with pytest.raises(OSError) as info:
        save_figure(_HalfWrittenFigure(), target)
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(target)
    assert target.read_bytes() == b"the previous figure"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plot.png"]  # no temporary left


def test_a_figure_is_written_whole_and_readable(tmp_path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    from megadagger.io.figures import save_figure

    fig, ax = plt.subplots(figsize=(2, 1))
    ax.plot([0, 1], [1, 0])
    out = save_figure(fig, tmp_path / "sub" / "a.png", dpi=50)
    plt.close(fig)
    assert out == tmp_path / "sub" / "a.png"
    with Image.open(out) as im:
        assert im.format == "PNG" and im.size == (100, 50)
    assert oct(out.stat().st_mode & 0o777) == "0o644"
    assert sorted(p.name for p in out.parent.iterdir()) == ["a.png"]


def test_every_figure_goes_through_the_one_atomic_writer() -> None:
    """No command or report calls ``savefig`` on a path of its own (which loses a write error)."""
    offenders = [f"{p.relative_to(SRC)}:{i + 1}" for p in SRC.rglob("*.py")
                 if p.name != "figures.py"
                 for i, line in enumerate(p.read_text().splitlines())
                 if re.search(r"\.savefig\(", line)]
    assert not offenders, f"savefig outside megadagger.io.figures.save_figure: {offenders}"


# ----------------------------------------------------------------------------- track export

def _fail_on_second_lane(monkeypatch) -> None:
    real, calls = track_io._write_tum, []

    def flaky(path, *a, **kw):
        calls.append(path)
        if len(calls) == 2:
            Path(path).write_text("# half a lane")
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(path, *a, **kw)

    monkeypatch.setattr(track_io, "_write_tum", flaky)


def test_a_failed_track_export_leaves_the_folder_as_it_was(tmp_path, monkeypatch) -> None:
    d = tmp_path / "tracks"
    track_io.export_track(load_track("twin-straights"), d)
    (d / "notes.txt").write_text("mine")
    before = _snapshot(d)
    assert any(k.startswith("lane_") for k in before)
    other = copy.copy(load_track("twin-straights"))  # built-in tracks are cached: never rename the shared one
    other.name = "renamed"
    _fail_on_second_lane(monkeypatch)
    with pytest.raises(OSError, match="No space left"):
        track_io.export_track(other, d)
    assert _snapshot(d) == before
    assert sorted(p.name for p in d.iterdir()) == sorted(before)  # no staging folder left


def test_a_failed_export_into_a_new_folder_creates_nothing(tmp_path, monkeypatch) -> None:
    _fail_on_second_lane(monkeypatch)
    with pytest.raises(OSError):
        track_io.export_track(load_track("twin-straights"), tmp_path / "new")
    assert list(tmp_path.iterdir()) == []


def test_a_track_export_replaces_a_previous_one_in_full(tmp_path) -> None:
    d = tmp_path / "t"
    track_io.export_track(load_track("twin-straights"), d)
    (d / "lane_9_optim.csv").write_text("# a lane of an older track")
    track_io.export_track(load_track("twin-straights"), d)
    assert not (d / "lane_9_optim.csv").exists()
    again = load_track(d)
    np.testing.assert_allclose(again.lane(0).xy, load_track("twin-straights").lane(0).xy, atol=1e-5)


def test_tracks_generate_that_fails_leaves_the_target_as_it_was(tmp_path, monkeypatch) -> None:
    d = tmp_path / "gen"
    d.mkdir()
    (d / "keep.txt").write_text("mine")
    _fail_on_second_lane(monkeypatch)
    r = _cli("tracks", "generate", "--seed", "3", "--out", str(d))
    assert r.exit_code == 1, r.output
    assert "No space left on device" in r.output and "Traceback" not in r.output
    assert "wrote" not in r.output
    assert sorted(p.name for p in d.iterdir()) == ["keep.txt"]


# ----------------------------------------------------------------------------- unreadable folder

def test_an_unreadable_track_folder_is_one_line_naming_it(tmp_path, monkeypatch) -> None:
    d = tmp_path / "t"
    track_io.export_track(load_track("twin-straights"), d)
    real = os.access
    monkeypatch.setattr(track_io.os, "access",
                        lambda p, mode, *a, **kw: False if Path(p) == d else real(p, mode, *a, **kw))
    with pytest.raises(TrackError, match=f"cannot list the track directory {re.escape(str(d))}: "
                                         "Permission denied"):
        load_track(d)
    with pytest.raises(TrackError, match="cannot list the track directory"):
        load_track(next(d.glob("*_map.yaml")))  # the files beside a map YAML are listed too
    r = _cli("tracks", "show", str(d), "--out", str(tmp_path / "x.png"))
    assert r.exit_code == 1
    assert r.output.strip() == f"error: cannot list the track directory {d}: Permission denied"


def test_a_listing_error_is_reported_not_taken_for_an_empty_folder(tmp_path, monkeypatch) -> None:
    d = tmp_path / "t"
    track_io.export_track(load_track("twin-straights"), d)
    real = os.scandir

    def denied(p="."):
        if Path(p) == d:
            raise PermissionError(errno.EACCES, "Permission denied", str(p))
        return real(p)

    monkeypatch.setattr(track_io.os, "scandir", denied)
    with pytest.raises(TrackError, match="cannot list the track directory .*: Permission denied"):
        load_track(d)


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0,
                    reason="as root, chmod 000 does not stop listing a folder")
def test_chmod_000_track_folder(tmp_path) -> None:  # pragma: no cover (the tests run as root here)
    d = tmp_path / "t"
    track_io.export_track(load_track("twin-straights"), d)
    d.chmod(0)
    try:
        with pytest.raises(TrackError, match="cannot list the track directory"):
            load_track(d)
    finally:
        d.chmod(0o755)


# ----------------------------------------------------------------------------- bag odometry

def test_non_finite_odometry_in_a_bag_is_skipped_counted_and_named(tmp_path) -> None:
    pytest.importorskip("rosbags")
    from megadagger.io.bags import load_bag, write_rollout_mcap

    n = 20
    t = np.arange(n) * 0.1
    rng = np.random.default_rng(0)
    scans = rng.uniform(0.5, 10.0, (n, 1080)).astype(np.float32)
    drive = np.stack([np.zeros(n), np.full(n, 2.0)], 1)
    odom = np.stack([np.arange(n) * 0.2, np.zeros(n), np.zeros(n), np.full(n, 2.0), np.zeros(n)], 1)
    odom[5, 0] = np.nan  # x
    odom[9, 3] = np.inf  # speed
    bag = write_rollout_mcap(tmp_path / "bag", t, scans, drive, odom, None,
                             np.linspace(-2.35, 2.35, 1080))
    with pytest.warns(UserWarning, match=r"2 of 20 odometry messages on '/ego_racecar/odom'.*"
                                         r"skipped \(dropped_nonfinite_odom\)") as w:
        data = load_bag(bag)
    assert str(bag) in str(w[0].message)
    assert w[0].filename == __file__  # the warning points at the caller of load_bag
    assert data.report.dropped_nonfinite_odom == 2
    assert np.isfinite(data.pose).all() and np.isfinite(data.speed).all()
    assert np.isfinite(data.progress).all()
    # the scans at steps 5 and 9 take the latest finite odometry before them (steps 4 and 8)
    np.testing.assert_allclose(data.pose[[4, 5, 6, 8, 9, 10], 0],
                               [0.8, 0.8, 1.2, 1.6, 1.6, 2.0], atol=1e-5)


def test_a_bag_with_finite_odometry_counts_no_drop(tmp_path) -> None:
    pytest.importorskip("rosbags")
    import warnings

    from megadagger.io.bags import load_bag, write_rollout_mcap

    n = 10
    odom = np.stack([np.arange(n) * 0.2, np.zeros(n), np.zeros(n), np.full(n, 2.0), np.zeros(n)], 1)
    bag = write_rollout_mcap(tmp_path / "bag", np.arange(n) * 0.1,
                             np.full((n, 1080), 5.0, np.float32),
                             np.stack([np.zeros(n), np.ones(n)], 1), odom, None,
                             np.linspace(-2.35, 2.35, 1080))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        data = load_bag(bag)
    assert data.report.dropped_nonfinite_odom == 0 and data.report.without_pose == 0
