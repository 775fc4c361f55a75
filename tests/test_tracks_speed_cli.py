"""Speed profile model (hand cases, pass constraints) and the ``megadagger tracks`` CLI."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from megadagger.tracks import (
    DEFAULT_TRACK,
    Lane,
    SpeedProfileParams,
    builtin_names,
    load_track,
    speed_profile,
)


def _circle(r: float, n: int) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([r * np.cos(t), r * np.sin(t)], axis=-1)


def test_constant_curvature_gives_sqrt_alat_r() -> None:
    p = SpeedProfileParams(a_lat=8.0, v_max=8.0)
    lane = Lane.from_points(_circle(4.0, 400), speed_params=p)
    np.testing.assert_allclose(lane.speed, np.sqrt(8.0 * 4.0), rtol=1e-3)
    big = Lane.from_points(_circle(40.0, 1200), speed_params=p)
    np.testing.assert_allclose(big.speed, 8.0)  # capped


def test_passes_respect_acceleration_limits() -> None:
    tr = load_track(DEFAULT_TRACK)
    p = SpeedProfileParams()
    for ln in tr.lanes:
        v, ds = ln.speed, ln.seg_len
        dv2 = np.roll(v, -1) ** 2 - v**2
        assert np.all(dv2 <= 2 * p.a_accel * ds + 1e-9)
        assert np.all(-dv2 <= 2 * p.a_brake * ds + 1e-9)
        assert v.max() <= p.v_max and v.min() >= p.v_min
    # brake-limited approach to a slow point on a synthetic profile
    kappa = np.zeros(200)
    kappa[100] = 8.0 / 2.0**2  # v_lim = 2 m/s there
    v = speed_profile(kappa, np.full(200, 0.2), SpeedProfileParams(smoothing_window=0.0))
    assert v[100] == 2.0
    np.testing.assert_allclose(v[99], np.sqrt(4.0 + 2 * 5.0 * 0.2))
    np.testing.assert_allclose(v[101], np.sqrt(4.0 + 2 * 3.0 * 0.2))


def test_cli_list_show_generate(tmp_path: Path) -> None:
    from megadagger.cli.main import app

    runner = CliRunner()
    res = runner.invoke(app, ["tracks", "list"])
    assert res.exit_code == 0, res.output
    for n in builtin_names():
        assert n in res.output
    png = tmp_path / "t.png"
    res = runner.invoke(app, ["tracks", "show", DEFAULT_TRACK, "--out", str(png), "--dpi", "40"])
    assert res.exit_code == 0, res.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out = tmp_path / "gen"
    res = runner.invoke(app, ["tracks", "generate", "--seed", "3", "--length", "180", "--out", str(out)])
    assert res.exit_code == 0, res.output
    tr = load_track(out)
    assert abs(tr.length - 180.0) < 0.05
    res = runner.invoke(app, ["tracks", "show", str(tmp_path / "missing")])
    assert res.exit_code == 1
    assert "built-in track" in " ".join(res.output.split())
