"""``megadagger evaluate`` / ``render`` through typer's CliRunner (small n)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from megadagger.cli.main import app

runner = CliRunner()


def invoke(*args: str):
    return runner.invoke(app, list(args))


def test_evaluate_expert_json_keys_and_counts():
    r = invoke("evaluate", "--policy", "expert", "--track", "twin-straights", "--rollouts", "6",
               "--seed", "0", "--json")
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    for key in ("overtake_rate", "collision_rate", "collision_wall_rate",
                "collision_opponent_rate", "timeout_rate", "n"):
        assert key in d
    assert d["n"] == 6
    assert d["overtake_rate"] == 1.0  # the perfect expert on twin-straights (measured 100/100)
    assert d["policy"] == "expert P(U)=0 seed=5392"
    total = sum(d[f"{k}_rate"] for k in ("overtake", "collision_wall", "collision_opponent",
                                         "timeout"))
    assert total == pytest.approx(1.0)


def test_evaluate_matches_the_library_call():
    from megadagger.scenarios import ExpertController, evaluate, make_expert
    from megadagger.tracks import load_track

    tr = load_track("twin-straights")
    lib = evaluate(ExpertController(make_expert(tr, 0.5, seed=6313)), tr, n=8, seed=2)
    r = invoke("evaluate", "--policy", "expert:0.5:6313", "--rollouts", "8", "--seed", "2",
               "--json")
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["counts"] == lib.counts
    assert d["policy"] == "expert P(U)=0.5 seed=6313"


@pytest.mark.parametrize(("spec", "needle"), [
    ("expert:abc", "P(U) must be a number"),
    ("expert:1.5", "P(U) must be in [0, 1]"),
    ("expert:0.5:xyz", "seed must be an integer"),
    ("expert:0.5:-3", "seed must be >= 0"),
    ("expert:0.5:1:2", "expected expert[:P(U)[:seed]]"),
    ("no/such/dir", "neither 'expert[:P(U)[:seed]]' nor an existing policy directory"),
])
def test_bad_policy_specs_name_the_field(spec, needle):
    r = invoke("evaluate", "--policy", spec, "--rollouts", "2")
    assert r.exit_code != 0
    flat = " ".join(r.output.replace("│", " ").split())
    assert needle in flat, r.output


def test_bad_track_is_a_clear_error():
    r = invoke("evaluate", "--track", "no-such-track", "--rollouts", "2")
    assert r.exit_code == 1
    assert "not a built-in track" in " ".join(r.output.split())


def test_evaluate_a_saved_policy_and_plot(tmp_path):
    import torch

    from megadagger.il import MLPPolicy

    torch.manual_seed(0)
    pol = MLPPolicy(108, 2, (16,))
    with torch.no_grad():  # a "policy" that stands still: steer 0, speed 0 -> timeouts
        for p in pol.parameters():
            p.zero_()
    pol.save(tmp_path / "pol")
    png = tmp_path / "coll.png"
    r = invoke("evaluate", "--policy", str(tmp_path / "pol"), "--rollouts", "3", "--json",
               "--plot", str(png))
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["timeout_rate"] == 1.0 and d["collisions"] == []
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a card without a layout gets the one rule for old cards (step = 1080 // 10), with a
    # warning, as the ROS node and export read it
    from megadagger.car import ObservationSpec

    MLPPolicy(10, 2, (4,)).save(tmp_path / "small")
    r = invoke("evaluate", "--policy", str(tmp_path / "small"), "--rollouts", "2")
    assert r.exit_code == 0, r.output
    assert "no observation layout recorded" in r.output and "step = 1080 // 10 = 108" in r.output
    # a card whose recorded layout does not give the policy's inputs is refused with a message
    MLPPolicy(10, 2, (4,), obs_spec=ObservationSpec(step=20).to_json()).save(tmp_path / "bad")
    r = invoke("evaluate", "--policy", str(tmp_path / "bad"), "--rollouts", "2")
    assert r.exit_code == 1 and "dim 54 != the policy's obs_dim 10" in r.output


def test_table_output():
    r = invoke("evaluate", "--policy", "expert:0.5", "--rollouts", "4")
    assert r.exit_code == 0, r.output
    assert "collision_wall" in r.output and "95% CI" in r.output


def test_render_gif(tmp_path):
    out = tmp_path / "r.gif"
    r = invoke("render", "--policy", "expert", "--track", "twin-straights", "--episode", "1",
               "--seconds", "0.6", "--fps", "5", "--dpi", "30", "--hold", "0",
               "--out", str(out))
    assert r.exit_code == 0, r.output
    data = out.read_bytes()
    assert data[:6] in (b"GIF89a", b"GIF87a")
    from PIL import Image

    with Image.open(out) as im:
        assert im.n_frames == 4  # t = 0, 0.2, 0.4, 0.6 s
        frame = np.asarray(im.convert("RGB"))
    assert frame.std() > 0  # not blank
    r = invoke("render", "--out", str(tmp_path / "r.png"))
    assert r.exit_code != 0 and ".gif or .mp4" in " ".join(r.output.replace("│", " ").split())
