"""F1TENTH import/export: the paper's tracks, map-only derivation, round trips, bad input."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from megadagger.tracks import DEFAULT_TRACK, MapError, TrackError, export_track, load_track
from megadagger.tracks.speed_profile import SpeedProfileParams

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
PAPER = SHARED / "tracks"


def _paper_dir(name: str) -> Path:
    d = PAPER / name
    if not d.is_dir():
        print(f"skipping: the paper's track directory {d} is absent")
        pytest.skip(f"paper track {name} not available at {d}")
    return d


def _tum(path: Path) -> np.ndarray:
    return np.loadtxt(path, delimiter=";", comments="#")


@pytest.mark.parametrize("name", ["General1", "map0"])
def test_paper_tracks_load_and_match_files(name: str) -> None:
    d = _paper_dir(name)
    tr = load_track(d)
    assert tr.n_lanes == 2
    for k, fname in enumerate(["lane_1_optim.csv", "lane_2_optim.csv"]):
        rows = _tum(d / fname)[:-1]  # the last row repeats the first
        lane = tr.lane(k)
        np.testing.assert_array_equal(lane.xy, rows[:, 1:3])
        np.testing.assert_array_equal(lane.speed, rows[:, 5])
        np.testing.assert_allclose(lane.s, rows[:, 0], rtol=1e-3, atol=1e-3)  # chord vs spline arc
        # the file's psi is heading - pi/2; ours is derived from the points
        dpsi = np.angle(np.exp(1j * (lane.heading - (rows[:, 3] + np.pi / 2))))
        assert np.median(np.abs(dpsi)) < 0.01
        assert tr.map.distance(lane.xy).min() > 0.35
    # centerline: inside the free corridor, same direction as the lanes, widths from the file
    cl = tr.centerline
    assert not tr.map.is_occupied(cl.xy).any()
    assert tr.map.distance(cl.xy).min() > 1.0
    raw = np.loadtxt(d / "centerline.csv", delimiter=",", comments="#")
    assert abs(np.mean(cl.w_left) - raw[:, 3].mean()) < 0.02
    _, d0 = tr.frenet(tr.lane(0).xy)
    _, d1 = tr.frenet(tr.lane(1).xy)
    assert np.mean(d0) > 0.1 and np.mean(d1) < -0.1  # lane 0 on the left (inside of the ccw loop)
    assert 150 < tr.length < 180
    assert tr.raceline is not None and len(tr.raceline) == len(_tum(d / "traj_race_cl.csv")) - 1


def test_yaml_path_and_relative_path() -> None:
    d = _paper_dir("General1")
    tr = load_track(d / "General1_map.yaml")
    assert tr.name == "General1"
    np.testing.assert_array_equal(tr.lane(0).xy, load_track(d).lane(0).xy)


def test_speed_profile_on_paper_lanes_resembles_the_files() -> None:
    d = _paper_dir("General1")
    from megadagger.tracks import Lane

    for fname in ("lane_1_optim.csv", "lane_2_optim.csv"):
        rows = _tum(d / fname)[:-1]
        mine = Lane.from_points(rows[:, 1:3], speed_params=SpeedProfileParams())
        assert abs(np.mean(mine.speed) - np.mean(rows[:, 5])) < 0.2
        assert abs(mine.speed.min() - rows[:, 5].min()) < 0.7
        assert np.sqrt(np.mean((mine.speed - rows[:, 5]) ** 2)) < 0.4


def test_map_only_derives_a_centerline(tmp_path: Path) -> None:
    d = _paper_dir("General1")
    shutil.copy(d / "General1_map.yaml", tmp_path / "General1_map.yaml")
    shutil.copy(d / "General1_map.png", tmp_path / "General1_map.png")
    tr = load_track(tmp_path)
    assert tr.meta["centerline_source"] == "derived"
    ref = np.loadtxt(d / "centerline.csv", delimiter=",", comments="#")[:, :2]
    _, dev = tr.frenet(ref)
    assert np.abs(dev).max() < 0.3  # the derived medial line follows the file's centerline
    assert abs(tr.length - 163.5) < 3.0
    assert all(tr.map.distance(ln.xy).min() >= 0.37 for ln in tr.lanes)


def test_map_without_corridor_asks_for_centerline(tmp_path: Path) -> None:
    from megadagger.tracks import OccupancyMap

    occ = np.zeros((50, 60), dtype=bool)
    occ[10:20, 10:20] = True  # a block, no closed corridor
    OccupancyMap(occ, 0.1).to_yaml(tmp_path / "blob_map.yaml")
    with pytest.raises(TrackError, match="centerline.csv"):
        load_track(tmp_path)


def test_export_round_trip(tmp_path: Path) -> None:
    tr = load_track(DEFAULT_TRACK)
    out = export_track(tr, tmp_path / "t")
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted([f"{DEFAULT_TRACK}_map.png", f"{DEFAULT_TRACK}_map.yaml", "centerline.csv",
                            "lane_1_optim.csv", "lane_2_optim.csv"])
    back = load_track(out)
    np.testing.assert_array_equal(back.map.occupied, tr.map.occupied)
    np.testing.assert_allclose(back.map.origin, tr.map.origin)
    for a, b in zip(tr.lanes, back.lanes, strict=True):
        np.testing.assert_allclose(b.xy, a.xy, atol=1e-6)
        np.testing.assert_allclose(b.speed, a.speed, atol=1e-6)
    _, dev = tr.frenet(back.centerline.xy)
    assert np.abs(dev).max() < 1e-3
    assert abs(back.length - tr.length) < 0.01
    rows = _tum(out / "lane_1_optim.csv")
    np.testing.assert_array_equal(rows[-1, 1:], rows[0, 1:])  # first row repeated at the end
    assert rows[-1, 0] == pytest.approx(tr.lane(0).length, abs=1e-6)


# ------------------------------------------------------------------------------------ bad input

@pytest.fixture()
def track_dir(tmp_path: Path) -> Path:
    return export_track(load_track(DEFAULT_TRACK), tmp_path / "bad")


def _write_centerline(d: Path, rows: list[str]) -> Path:
    p = d / "centerline.csv"
    p.write_text("# x_m, y_m, w_tr_right_m, w_tr_left_m\n" + "\n".join(rows) + "\n")
    for lane in d.glob("lane_*.csv"):
        lane.unlink()
    return p


def _good_rows(d: Path) -> list[str]:
    return [ln for ln in (d / "centerline.csv").read_text().splitlines() if not ln.startswith("#")]


def test_wrong_column_count(track_dir: Path) -> None:
    rows = _good_rows(track_dir)
    rows[4] = "1.0, 2.0, 3.0"
    _write_centerline(track_dir, rows)
    with pytest.raises(TrackError, match=r"centerline\.csv: line 6: expected 4 columns, got 3"):
        load_track(track_dir)


def test_nan_value(track_dir: Path) -> None:
    rows = _good_rows(track_dir)
    rows[9] = "nan, 2.0, 1.0, 1.0"
    _write_centerline(track_dir, rows)
    with pytest.raises(TrackError, match=r"centerline\.csv: line 11: non-finite"):
        load_track(track_dir)


def test_too_few_points(track_dir: Path) -> None:
    _write_centerline(track_dir, _good_rows(track_dir)[:3])
    with pytest.raises(TrackError, match="fewer than 4"):
        load_track(track_dir)


def test_duplicate_consecutive_points(track_dir: Path) -> None:
    rows = _good_rows(track_dir)
    rows.insert(21, rows[20])
    _write_centerline(track_dir, rows)
    with pytest.raises(TrackError, match=r"line 23: duplicate consecutive point \(same as line 22\)"):
        load_track(track_dir)


def test_not_closed(track_dir: Path) -> None:
    rows = _good_rows(track_dir)
    _write_centerline(track_dir, rows[: len(rows) // 2])
    with pytest.raises(TrackError, match="not closed"):
        load_track(track_dir)


def test_self_intersecting(track_dir: Path) -> None:
    rows = _good_rows(track_dir)
    rows[100], rows[300] = rows[300], rows[100]
    _write_centerline(track_dir, rows)
    with pytest.raises(TrackError, match="self-intersecting: the segment from line"):
        load_track(track_dir)


def test_centerline_through_walls(track_dir: Path) -> None:
    tr = load_track(DEFAULT_TRACK)
    xy = tr.centerline.xy.copy()
    xy[200:220] += 2.0 * np.stack([-np.sin(tr.centerline.heading[200:220]),
                                   np.cos(tr.centerline.heading[200:220])], axis=-1)
    _write_centerline(track_dir, [f"{x}, {y}, 1.0, 1.0" for x, y in xy])
    with pytest.raises(TrackError, match=r"centerline\.csv: the centerline runs through a wall .* from line"):
        load_track(track_dir)


def test_bad_lane_file(track_dir: Path) -> None:
    p = track_dir / "lane_2_optim.csv"
    lines = p.read_text().splitlines()
    lines[5] = "0.0; 1.0; 2.0"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(TrackError, match=r"lane_2_optim\.csv: line 6: expected 7 columns"):
        load_track(track_dir)


def test_missing_files(tmp_path: Path, track_dir: Path) -> None:
    with pytest.raises(TrackError, match="no such track directory|not a built-in"):
        load_track(tmp_path / "nothing")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(TrackError, match="no map YAML"):
        load_track(empty)
    (track_dir / f"{DEFAULT_TRACK}_map.png").unlink()
    with pytest.raises(MapError, match="map image not found"):
        load_track(track_dir)
    with pytest.raises(TrackError, match="map image not found"):
        load_track(track_dir)


# ------------------------------------------------------------ wrong kind / partly bad input

def _write_tum_rows(path: Path, xy: np.ndarray, v: float = 3.0) -> None:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    rows = [f"{si:.6f}; {x:.6f}; {y:.6f}; 0.0; 0.0; {v}; 0.0" for si, (x, y) in zip(s, xy, strict=True)]
    rows.append(rows[0])
    path.write_text("# s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2\n" + "\n".join(rows) + "\n")


def _through_wall(xy: np.ndarray, heading: np.ndarray, lo: int, hi: int) -> np.ndarray:
    xy = xy.copy()
    xy[lo:hi] += 2.0 * np.stack([-np.sin(heading[lo:hi]), np.cos(heading[lo:hi])], axis=-1)
    return xy


def test_a_raceline_through_a_wall_is_ignored_with_a_warning(track_dir: Path) -> None:
    from megadagger.tracks import TrackWarning

    tr = load_track(DEFAULT_TRACK)
    cl = tr.centerline
    # control: a raceline on the centerline is kept
    _write_tum_rows(track_dir / "traj_race_cl.csv", cl.xy)
    assert load_track(track_dir).raceline is not None
    reference = load_track(track_dir)
    _write_tum_rows(track_dir / "traj_race_cl.csv", _through_wall(cl.xy, cl.heading, 200, 220))
    with pytest.warns(TrackWarning, match=r"traj_race_cl\.csv: the raceline runs through a wall.*"
                                          r"raceline is ignored"):
        got = load_track(track_dir)
    assert got.raceline is None and got.meta["ignored"] == ["raceline"]
    for a, b in zip(reference.lanes, got.lanes, strict=True):
        np.testing.assert_array_equal(a.xy, b.xy)
        np.testing.assert_array_equal(a.speed, b.speed)


def test_a_lane_file_through_a_wall_falls_back_to_centerline_lanes(track_dir: Path) -> None:
    from megadagger.tracks import TrackWarning

    only_map_and_cl = track_dir.parent / "no_lanes"
    shutil.copytree(track_dir, only_map_and_cl)
    for p in only_map_and_cl.glob("lane_*.csv"):
        p.unlink()
    expected = load_track(only_map_and_cl)  # lanes are offsets of the centerline
    lane = load_track(track_dir).lane(1)
    _write_tum_rows(track_dir / "lane_2_optim.csv", _through_wall(lane.xy, lane.heading, 100, 130))
    with pytest.warns(TrackWarning, match=r"lane_2_optim\.csv: the lane runs through a wall.*"
                                          r"lanes are offsets of the centerline"):
        got = load_track(track_dir)
    assert got.meta["ignored"] == ["lane files"]
    assert got.n_lanes == expected.n_lanes
    for a, b in zip(expected.lanes, got.lanes, strict=True):
        np.testing.assert_array_equal(a.xy, b.xy)


def test_a_yaml_that_does_not_parse_is_named_with_its_line(track_dir: Path) -> None:
    y = next(track_dir.glob("*_map.yaml"))
    y.write_text("image: x.png\nresolution: 0.05\norigin: [0, 0\n  a: : b\n")
    with pytest.raises(TrackError, match=rf"{y.name} does not parse as YAML \(line 4"):
        load_track(track_dir)
    with pytest.raises(MapError, match=r"does not parse as YAML \(line 4.*expected a ROS map_server"):
        load_track(y)
