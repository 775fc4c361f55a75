"""Generator: determinism, constraints over many seeds, rejection rules, built-in tracks, lanes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import cdist

from megadagger.tracks import (
    DEFAULT_TRACK,
    TrackError,
    builtin_names,
    export_track,
    generate_track,
    load_track,
)
from megadagger.tracks.builtin import make_builtin
from megadagger.tracks.generator import GeneratorParams, find_self_contact, generate_centerline
from megadagger.tracks.geometry import signed_area


def _circumradius(xy: np.ndarray) -> np.ndarray:
    """Radius of the circle through each point and its two neighbours (independent of vertex_curvature)."""
    a, b, c = np.roll(xy, 1, axis=0), xy, np.roll(xy, -1, axis=0)
    ab, bc, ca = (np.linalg.norm(u - v, axis=1) for u, v in ((a, b), (b, c), (c, a)))
    cross = np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
    with np.errstate(divide="ignore"):
        return ab * bc * ca / (2.0 * cross)


def _loop_length(xy: np.ndarray) -> float:
    return float(np.linalg.norm(np.roll(xy, -1, axis=0) - xy, axis=1).sum())


@pytest.mark.parametrize("length", [150.0, 160.0, 300.0, 500.0])
def test_constraints_over_many_seeds(length: float) -> None:
    p = GeneratorParams(length=length)
    d_min = p.width + p.contact_gap
    for seed in range(8):
        xy, _ = generate_centerline(seed, p)
        assert abs(_loop_length(xy) - length) < 1e-6 * length
        assert _circumradius(xy).min() >= 0.98 * p.min_radius
        assert signed_area(xy) > 0  # ccw
        # brute force self-contact: points far apart along the loop must be far apart in space
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
        sep = np.abs(s[:, None] - s[None, :])
        sep = np.minimum(sep, length - sep)
        dist = cdist(xy, xy)
        assert dist[sep > 0.5 * np.pi * d_min].min() >= d_min


def test_determinism_and_direction(tmp_path) -> None:
    a, b = generate_track(7), generate_track(7)
    np.testing.assert_array_equal(a.centerline.xy, b.centerline.xy)
    np.testing.assert_array_equal(a.map.occupied, b.map.occupied)
    export_track(a, tmp_path / "a")
    export_track(b, tmp_path / "b")
    for f in sorted((tmp_path / "a").iterdir()):
        assert f.read_bytes() == (tmp_path / "b" / f.name).read_bytes(), f.name
    assert not np.array_equal(generate_track(8).centerline.xy[:10], a.centerline.xy[:10])
    cw = generate_track(7, direction="cw")
    assert signed_area(cw.centerline.xy) < 0
    assert signed_area(cw.lane(0).xy) < 0


@pytest.mark.parametrize("seed", [0, 5])
def test_corridor_width_and_lane_clearance_on_map(seed: int) -> None:
    tr = generate_track(seed, width=3.0)
    res = tr.map.resolution
    # EDT at the centerline ~ half the wall-to-wall width (cell-centre discretisation: ~1 px)
    half = tr.map.distance(tr.centerline.xy)
    assert np.all(np.abs(half - 1.5) <= 1.5 * res)
    # walking left/right along the normal, the first wall is ~1.5 m away on both sides
    for ln in tr.lanes:
        assert tr.map.distance(ln.xy).min() >= 0.37
        assert not tr.map.is_occupied(ln.xy).any()
    # lane spacing: lane 1 lies ~0.7 m right of lane 0
    _, d = tr.lane(0).frenet(tr.lane(1).xy)
    assert abs(np.mean(d) + 0.7) < 0.02
    # the map's free corridor is a ring: the centerline's component does not touch the border
    from scipy import ndimage

    lab, _ = ndimage.label(~tr.map.occupied)
    r, c, _ = tr.map.world_to_cell(tr.centerline.xy)
    comp = np.unique(lab[r, c])
    assert len(comp) == 1
    border = np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]])
    assert comp[0] not in border


def test_rejection_rules() -> None:
    with pytest.raises(TrackError, match="length"):
        generate_track(0, length=100.0)
    with pytest.raises(TrackError, match="direction"):
        generate_track(0, direction="up")
    # a 5:1 ellipse scaled to 160 m has end radius b^2/a ~ 1.5 m < 2 m -> radius rule
    th = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    ellipse = np.stack([10 * np.cos(th), 2 * np.sin(th)], axis=-1)
    with pytest.raises(TrackError, match="radius"):
        generate_track(control_points=ellipse)
    generate_centerline(0, GeneratorParams(min_radius=1.0), control_points=ellipse)  # accepted
    # self-contact: a thin U whose two legs are 3 m apart (< width + gap) far apart along the loop
    t = np.linspace(0, 40, 201)
    leg1 = np.stack([t, np.zeros_like(t)], axis=-1)
    leg2 = np.stack([t[::-1], np.full_like(t, 3.0)], axis=-1)
    loop = np.vstack([leg1, leg2[1:-1]])
    hit = find_self_contact(loop, width=3.0, gap=0.6)
    assert hit is not None and hit[2] < 3.6
    ok = np.vstack([leg1, leg2[1:-1] + [0.0, 2.0]])
    assert find_self_contact(ok, width=3.0, gap=0.6) is None
    # a demanding radius makes every random attempt fail -> clear error after max_attempts
    with pytest.raises(TrackError, match="no acceptable track"):
        generate_centerline(0, GeneratorParams(min_radius=60.0, max_attempts=3))


def test_builtin_tracks() -> None:
    names = builtin_names()
    assert len(names) >= 2 and names[0] == DEFAULT_TRACK
    for n in names:
        tr = load_track(n)
        assert tr is load_track(n)  # cached
        s = tr.summary()
        assert 150 <= s["length_m"] <= 170
        assert abs(s["width_mean_m"] - 3.0) < 1e-9
        assert s["min_radius_m"] >= 2.0
        assert tr.n_lanes == 2
        for k in range(2):
            assert 7.0 <= s[f"lane{k}_speed_mean"] <= 8.0
            assert s[f"lane{k}_speed_max"] <= 8.0 + 1e-12
            assert s[f"lane{k}_min_wall_clearance_m"] >= 0.37
        # two long straights: at least two stretches of >= 12 m with |kappa| < 0.02 (R > 50 m)
        k = np.abs(tr.centerline.curvature) < 0.02
        k = np.roll(k, -int(np.argmin(k)))  # start inside a curve
        lengths = []
        cur = 0
        for v in k:
            if v:
                cur += 1
            elif cur:
                lengths.append(cur)
                cur = 0
        lengths.append(cur)
        assert sum(1 for L in lengths if L * 0.2 >= 12.0) >= 2, (n, sorted(lengths)[-4:])
    with pytest.raises(TrackError, match="not a built-in"):
        load_track("no-such-track")


def test_builtin_regeneration_is_byte_identical(tmp_path) -> None:
    name = DEFAULT_TRACK
    export_track(load_track(name), tmp_path / "cached")
    export_track(make_builtin(name), tmp_path / "fresh")
    files = sorted(p.name for p in (tmp_path / "cached").iterdir())
    assert files == sorted(p.name for p in (tmp_path / "fresh").iterdir())
    for f in files:
        assert (tmp_path / "cached" / f).read_bytes() == (tmp_path / "fresh" / f).read_bytes()
