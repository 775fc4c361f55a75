"""Frenet projection: hand cases, brute force agreement, round trips, unwrapping, lane helpers."""

from __future__ import annotations

import numpy as np
import pytest

from megadagger.tracks import DEFAULT_TRACK, Lane, load_track, progress, unwrap_s


def brute_project(poly: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest point on every segment of the closed polyline, by exhaustive numpy search."""
    a = poly
    u = np.roll(poly, -1, axis=0) - poly
    ln = np.linalg.norm(u, axis=1)
    s0 = np.concatenate([[0.0], np.cumsum(ln[:-1])])
    rel = pts[:, None, :] - a[None]
    t = np.clip((rel * u).sum(-1) / ln**2, 0.0, 1.0)
    foot = a + t[..., None] * u
    dist = np.linalg.norm(pts[:, None, :] - foot, axis=-1)
    k = dist.argmin(axis=1)
    rows = np.arange(len(pts))
    cross = u[k, 0] * rel[rows, k, 1] - u[k, 1] * rel[rows, k, 0]
    s = np.mod(s0[k] + t[rows, k] * ln[k], ln.sum())
    return s, np.where(cross >= 0, 1.0, -1.0) * dist[rows, k]


SQUARE = np.array([(0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)])


def test_hand_cases_on_a_square() -> None:
    lane = Lane.from_points(SQUARE, speed=np.full(4, 5.0))
    assert lane.length == 40.0
    np.testing.assert_allclose(lane.s, [0, 10, 20, 30])
    np.testing.assert_allclose(lane.heading, [0, np.pi / 2, np.pi, -np.pi / 2])
    pts = np.array([(5, 1), (5, -2), (1, 0.5), (0.5, 2), (12, 5), (11, 11), (0, 0)], dtype=float)
    s, d = lane.frenet(pts)
    np.testing.assert_allclose(s, [5, 5, 1, 38, 15, 20, 0], atol=1e-12)
    np.testing.assert_allclose(d, [1, -2, 0.5, 0.5, -2, -np.sqrt(2), 0], atol=1e-12)
    np.testing.assert_allclose(lane.to_xy(38.0, 0.5), [0.5, 2.0])
    np.testing.assert_allclose(lane.to_xy(-2.0), [0.0, 2.0])  # s taken modulo the length
    np.testing.assert_array_equal(lane.nearest_index(np.array([(9, 1), (0.2, 9)])), [1, 3])
    np.testing.assert_allclose(lane.speed_at([0.0, 39.0]), [5.0, 5.0])


def test_shapes_are_kept() -> None:
    lane = load_track(DEFAULT_TRACK).lane(0)
    pts = lane.to_xy(np.linspace(0, 50, 12).reshape(3, 4), 0.3)
    s, d = lane.frenet(pts)
    assert s.shape == d.shape == (3, 4)
    assert lane.nearest_index(pts).shape == (3, 4)
    assert lane.nearest_index(pts).dtype == np.int64


@pytest.mark.parametrize("which", ["centerline", "lane0", "lane1"])
def test_agrees_with_brute_force(which: str) -> None:
    tr = load_track(DEFAULT_TRACK)
    path = tr.centerline if which == "centerline" else tr.lane(int(which[-1]))
    rng = np.random.default_rng(1)
    lo, hi = path.xy.min(axis=0) - 15, path.xy.max(axis=0) + 15  # includes points outside the grid
    pts = np.vstack([rng.uniform(lo, hi, (1500, 2)),
                     path.to_xy(rng.uniform(0, path.length, 1500), rng.uniform(-1.5, 1.5, 1500))])
    s, d = path.frenet(pts)
    sb, db = brute_project(path.xy, pts)
    np.testing.assert_allclose(np.abs(d), np.abs(db), atol=1e-9)
    # s and the sign agree except at exact ties between two branches (none expected here)
    ds = np.abs(np.mod(s - sb + path.length / 2, path.length) - path.length / 2)
    assert np.mean(ds < 1e-9) > 0.999
    assert np.all((s >= 0) & (s < path.length))


def test_round_trips() -> None:
    tr = load_track(DEFAULT_TRACK)
    cl = tr.centerline
    rng = np.random.default_rng(2)
    s = rng.uniform(0, cl.length, 20000)
    d = rng.uniform(-1.4, 1.4, 20000)
    xy = tr.to_xy(s, d)
    s2, d2 = tr.frenet(xy)
    # xy -> (s, d) -> xy is exact
    np.testing.assert_allclose(tr.to_xy(s2, d2), xy, atol=1e-9)
    # (s, d) -> xy -> (s, d): exact away from the vertex folds on the inside of bends; bounded there
    err_s = np.abs(np.mod(s2 - s + cl.length / 2, cl.length) - cl.length / 2)
    assert np.mean(err_s < 1e-9) > 0.9
    turn = np.abs(np.diff(np.unwrap(cl.heading))).max()
    assert err_s.max() <= 1.4 * np.tan(turn) + 1e-9
    assert np.abs(np.abs(d2) - np.abs(d)).max() <= 1e-9 + 1.4 * (1 - np.cos(turn)) + 1e-3


def test_unwrap_and_progress() -> None:
    L = 100.0
    s = np.array([90.0, 95.0, 99.0, 2.0, 7.0])
    np.testing.assert_allclose(unwrap_s(s, L), [90, 95, 99, 102, 107])
    np.testing.assert_allclose(unwrap_s(s[::-1], L), [7, 2, -1, -5, -10])
    np.testing.assert_allclose(progress(95.0, 5.0, L), 10.0)
    np.testing.assert_allclose(progress(5.0, 95.0, L), -10.0)
    np.testing.assert_allclose(progress(0.0, 50.0, L), 50.0)  # half a lap counts as ahead
    tr = load_track(DEFAULT_TRACK)
    traj = np.stack([np.mod(np.linspace(0, 2.5 * tr.length, 400), tr.length)] * 2)
    u = tr.unwrap(traj, axis=1)
    np.testing.assert_allclose(u[:, -1] - u[:, 0], 2.5 * tr.length, rtol=1e-9)
    assert tr.progress(tr.length - 1.0, 1.0) == pytest.approx(2.0)
