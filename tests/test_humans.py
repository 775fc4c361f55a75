"""People as experts: ``drive`` (headless, virtual operators), ``train --dataset``, Minari export.

The main test records two virtual operators (3 episodes each, the second with ``--append`` and a
novice to take over from), then checks the recording against independent expectations: the
takeover rule replayed from the recorded commands gives exactly the recorded intervention flags,
and re-simulating every episode with "the person's command where flagged, else the novice's"
reproduces the recorded observations step for step (so the flag marks exactly who drove, the
first correction step included). Then it trains offline from the file and round-trips Minari.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from megadagger.cli.main import app
from megadagger.humans import TakeoverRule, takeovers
from megadagger.il import Dataset, SafetyFilter, Status
from megadagger.il.offline import offline_filter, recorded_rollouts

runner = CliRunner()
K, U, B = Status.KEPT, Status.FILTERED_UNSAFE, Status.FILTERED_BETA


def cli(*args: str):
    return runner.invoke(app, [str(a) for a in args])


# ------------------------------------------------------------------ pieces, hand-computed
def test_takeover_rule_reacts_late_and_holds():
    rule = TakeoverRule(thresholds=(0.1, 1.0), reaction_steps=2, release_steps=3)
    rule.reset()
    dis = [1, 0, 0, 0, 0, 0, 0, 1, 1, 0, 0, 0, 0, 0]
    got = [rule(np.array([0.5 * d, 0.0]), np.zeros(2)) for d in dis]
    want = [0, 0, 1, 1, 1, 0, 0, 0, 0, 1, 1, 1, 0, 0]
    assert got == [bool(w) for w in want]


def test_takeovers_and_offline_filter_hand_cases():
    assert takeovers(np.array([0, 1, 1, 0, 1], bool)) == 2
    assert takeovers(np.array([1, 0], bool)) == 1
    assert takeovers(np.zeros(0, bool)) == 0
    sig = np.array([1, 1, 1, -1, 1, 1, -1.0])
    assert offline_filter(sig, SafetyFilter(0.0, 1)).tolist() == [K, K, B, U, K, B, U]
    assert offline_filter(sig, SafetyFilter(0.0, 2)).tolist() == [K, B, B, U, B, B, U]
    assert offline_filter(np.array([np.nan, 1.0]), SafetyFilter(0.0, 5)).tolist() == [K, K]


def test_recorded_rollouts_keep_only_labelled_rows_in_recording_order():
    ds = Dataset(3, 2)
    flag = np.array([False, True, True])
    ds.append(np.ones((3, 3)), np.arange(6).reshape(3, 2), expert_id=1, rollout_id=7,
              step=np.arange(3), safety=np.zeros(3), progress=np.ones(3),
              status=np.where(flag, K, Status.NOT_LABELLED), expert_in_control=flag)
    ds.append(np.ones((2, 3)), np.zeros((2, 2)), expert_id=0, rollout_id=2, step=np.arange(2),
              safety=np.zeros(2), progress=np.ones(2))
    ds.add_rollout({"rollout_id": 7, "expert_id": 1})
    ds.add_rollout({"rollout_id": 2, "expert_id": 0})
    ros = recorded_rollouts(ds)
    assert [r.meta["rollout_id"] for r in ros] == [7, 2]
    assert ros[0].action.tolist() == [[2, 3], [4, 5]] and ros[0].step.tolist() == [1, 2]
    assert len(ros[1]) == 2


# ------------------------------------------------------------------ the whole loop, headless
@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    d = tmp_path_factory.mktemp("drive")
    rec = d / "team.parquet"
    r1 = cli("drive", "--track", "twin-straights", "--operator", "alice", "--input",
             "virtual:0.1", "--episodes", 3, "--out", rec)
    assert r1.exit_code == 0, r1.output
    r2 = cli("train", "--dataset", rec, "--method", "bc", "--out", d / "bc",
             "--updates-per-round", 150)
    assert r2.exit_code == 0, r2.output
    r3 = cli("drive", "--track", "twin-straights", "--policy", d / "bc" / "policy",
             "--operator", "bob", "--input", "virtual:0.5", "--episodes", 3, "--out", rec,
             "--append")
    assert r3.exit_code == 0, r3.output
    return d, rec


def test_drive_records_operators_and_person_only_mode(recorded):
    _, rec = recorded
    ds = Dataset.load(rec)
    recs = ds.rollouts
    assert [r["operator"] for r in recs] == ["alice"] * 3 + ["bob"] * 3  # --append kept alice
    assert [r["expert_id"] for r in recs] == [0, 0, 0, 1, 1, 1]
    assert [r["mode"] for r in recs] == ["person"] * 3 + ["takeover"] * 3
    assert [r["p_undesired"] for r in recs] == [0.1] * 3 + [0.5] * 3
    assert len({r["seed"] for r in recs}) == 6
    rid = ds.column("rollout_id")
    for r in recs:
        rows = np.flatnonzero(rid == r["rollout_id"])
        assert rows.size == r["num_steps"] and r["outcome"] is not None
        assert (ds.column("expert_id")[rows] == r["expert_id"]).all()
        if r["mode"] == "person":
            assert ds.column("expert_in_control")[rows].all()
            assert np.isnan(ds.column("novice_action")[rows]).all()
            assert (ds.column("status")[rows] == K).all()


def _bob_rows(ds, r):
    rows = np.flatnonzero(ds.column("rollout_id") == r["rollout_id"])
    return rows[np.argsort(ds.column("step")[rows])]


def test_intervention_flag_is_the_takeover_rule_on_the_recorded_commands(recorded):
    _, rec = recorded
    ds = Dataset.load(rec)
    total_tk = 0
    for r in ds.rollouts[3:]:
        rows = _bob_rows(ds, r)
        flag = ds.column("expert_in_control")[rows]
        nov, person = ds.column("novice_action")[rows], ds.column("action")[rows]
        assert np.isfinite(nov).all()
        rule = TakeoverRule()
        rule.reset()
        replay = np.array([rule(n, p) for n, p in zip(nov, person, strict=True)])
        np.testing.assert_array_equal(flag, replay)
        st = ds.column("status")[rows]
        assert ((st == Status.NOT_LABELLED) == ~flag).all()
        assert r["person_steps"] == int(flag.sum()) and r["takeovers"] == takeovers(flag)
        total_tk += r["takeovers"]
        assert not flag[:20].any()  # the novice drives until the person reacts (0.2 s)
    assert total_tk >= 1


def test_resimulating_with_the_flagged_driver_reproduces_the_recording(recorded):
    from megadagger.scenarios.task import RacingTask
    from megadagger.tracks.builtin import load_track

    _, rec = recorded
    ds = Dataset.load(rec)
    task = RacingTask(load_track("twin-straights"), 0.0, (1,))
    for r in ds.rollouts:
        rows = _bob_rows(ds, r)
        obs, flag = ds.column("obs")[rows], ds.column("expert_in_control")[rows]
        applied = np.where(flag[:, None], ds.column("action")[rows],
                           ds.column("novice_action")[rows])
        o = task.reset(r["seed"], 0)
        np.testing.assert_allclose(o, obs[0], atol=1e-5)
        for t in range(len(rows) - 1):
            o = task.step(applied[t], bool(flag[t])).obs
            np.testing.assert_allclose(o, obs[t + 1], atol=1e-4,
                                       err_msg=f"rollout {r['rollout_id']} step {t + 1}")


def test_train_from_the_recording_and_export_to_minari(recorded, monkeypatch):
    d, rec = recorded
    ds = Dataset.load(rec)
    out = d / "mega"
    r = cli("train", "--dataset", rec, "--method", "mega-dagger", "--out", out,
            "--updates-per-round", 50, "--track", "twin-straights", "--eval-episodes", 4)
    assert r.exit_code == 0, r.output
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert [x["recorded_rollout_id"] if "recorded_rollout_id" in x else x["rollout_id"]
            for x in log] == [x["rollout_id"] for x in ds.rollouts]
    assert [x["num_recorded"] for x in log] == [x["person_steps"] for x in ds.rollouts]
    trained = Dataset.load(out / "dataset.parquet")
    assert len(trained) == int(ds.column("expert_in_control").sum())
    assert (trained.column("status") != K).any()  # the filter acted on recorded σ
    ev = json.loads((out / "evaluation.json").read_text())
    assert ev["n"] == 4 and (out / "policy" / "policy.json").exists()

    minari = pytest.importorskip("minari")
    root = d / "minari"
    r = cli("export-dataset", rec, "--format", "minari", "--out", root)
    assert r.exit_code == 0, r.output
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    mds = minari.load_dataset("megadagger/overtaking/team-v0")
    assert mds.total_episodes == 6 and mds.total_steps == len(ds)
    eps = list(mds.iterate_episodes())
    for ep, rr in zip(eps, ds.rollouts, strict=True):
        rows = _bob_rows(ds, rr)
        np.testing.assert_array_equal(ep.actions, ds.column("action")[rows])
        np.testing.assert_array_equal(ep.observations[:-1], ds.column("obs")[rows])
        np.testing.assert_allclose(ep.rewards, ds.column("progress")[rows], rtol=1e-6)
        np.testing.assert_array_equal(ep.infos["intervention"][:-1, 0],
                                      ds.column("expert_in_control")[rows])
        assert (ep.infos["operator_id"][:, 0] == rr["expert_id"]).all()
        np.testing.assert_allclose(ep.infos["p_undesired"][:, 0], rr["p_undesired"])
        assert bool(ep.terminations[-1] or ep.truncations[-1])
    back = d / "back.parquet"
    r = cli("import-dataset", root, "--dataset-id", "megadagger/overtaking/team-v0", "--out",
            back)
    assert r.exit_code == 0, r.output
    ds2 = Dataset.load(back)
    for col in ("obs", "action", "original_action", "expert_id", "rollout_id", "step",
                "status", "expert_in_control", "safety", "progress"):
        np.testing.assert_array_equal(ds2.column(col), ds.column(col), err_msg=col)
    np.testing.assert_array_equal(np.isnan(ds2.column("novice_action")),
                                  np.isnan(ds.column("novice_action")))
    assert [x["operator"] for x in ds2.rollouts] == [x["operator"] for x in ds.rollouts]


# ------------------------------------------------------------------ bad input
def test_drive_refuses_existing_file_without_append_and_bad_input(recorded, tmp_path):
    _, rec = recorded
    r = cli("drive", "--input", "virtual:0.1", "--operator", "x", "--out", rec)
    assert r.exit_code == 1 and "--append" in r.output
    r = cli("drive", "--input", "virtual:abc", "--operator", "x", "--out", tmp_path / "a.parquet")
    assert r.exit_code == 1 and "virtual:" in r.output
    r = cli("drive", "--input", "virtual:0.1", "--rounds", 2, "--out", tmp_path / "b.parquet")
    assert r.exit_code == 1 and "--method" in r.output


def test_train_reads_a_datasets_layout_by_the_one_rule(tmp_path):
    from megadagger.car import ObservationSpec

    def recording(name, record):
        ds = Dataset(54, 2)
        ds.append(np.ones((2, 54)), np.zeros((2, 2)), expert_id=0, rollout_id=0,
                  step=np.arange(2), safety=np.ones(2), progress=np.ones(2))
        ds.add_rollout({"rollout_id": 0, **record})
        ds.save(tmp_path / name)
        return tmp_path / name

    # no layout recorded: the rule for old policy cards (step = 1080 // 54), with its warning,
    # and the trained policy's card records the layout it was evaluated with
    r = cli("train", "--dataset", recording("half.parquet", {}), "--method", "bc", "--out",
            tmp_path / "o", "--track", "twin-straights", "--eval-episodes", 1,
            "--updates-per-round", 1)
    assert r.exit_code == 0, r.output
    assert "step = 1080 // 54 = 20" in r.output
    card = json.loads((tmp_path / "o" / "policy" / "policy.json").read_text())
    assert card["observation"] == ObservationSpec(step=20).to_json()
    # a recorded layout that does not give the samples' values is refused
    r = cli("train", "--dataset", recording("bad.parquet", {"observation": ObservationSpec()
                                                            .to_json()}),
            "--method", "bc", "--out", tmp_path / "o2", "--track", "twin-straights")
    assert r.exit_code == 1 and "54" in r.output and "108" in r.output


def test_empty_recording_writes_nothing(tmp_path, monkeypatch):
    import megadagger.humans as humans
    from megadagger.humans.operators import OperatorInput

    class Quitter:
        interactive = True
        kind = "keyboard"

        def reset(self):
            pass

        def poll(self, dt, speed):
            return OperatorInput(np.zeros(2, np.float32), False, quit=True)

    monkeypatch.setattr(humans, "make_operator", lambda *a, **k: Quitter())
    out = tmp_path / "none.parquet"
    r = cli("drive", "--input", "virtual:0.1", "--operator", "q", "--episodes", 2, "--out", out)
    assert r.exit_code == 0, r.output
    assert "nothing recorded" in r.output and not out.exists()


def test_missing_pygame_names_the_extra(monkeypatch):
    import sys

    from megadagger.humans.window import WindowError, require_pygame

    monkeypatch.setitem(sys.modules, "pygame", None)
    with pytest.raises(WindowError, match=r"megadagger\[humans\]"):
        require_pygame()


def test_window_that_cannot_open_names_sdl(tmp_path, monkeypatch):
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "no-such-driver")
    r = cli("drive", "--input", "virtual:0.1", "--operator", "x", "--show", "--out",
            tmp_path / "w.parquet")
    assert r.exit_code == 1 and "SDL" in r.output and not (tmp_path / "w.parquet").exists()


def test_no_gamepad_falls_back_to_keyboard(monkeypatch):
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setenv("SDL_JOYSTICK_DEVICE", os.devnull)
    from megadagger.humans.operators import KeyboardOperator
    from megadagger.humans.session import make_operator

    said: list[str] = []
    op = make_operator("gamepad", None, log=said.append)
    if not isinstance(op, KeyboardOperator):
        pytest.skip("a gamepad is connected")
    assert said and "no gamepad" in said[0] and "keyboard" in said[0]


def test_effort_counts_takeovers_and_person_share(recorded):
    from megadagger.humans import effort

    _, rec = recorded
    ds = Dataset.load(rec)
    alone = effort(ds, [r["rollout_id"] for r in ds.rollouts[:3]])
    assert alone["takeovers_per_episode"] == 0 and alone["person_share"] == 1.0
    bob = ds.rollouts[3:]
    e = effort(ds, [r["rollout_id"] for r in bob])
    assert e["takeovers_per_episode"] == pytest.approx(sum(r["takeovers"] for r in bob) / 3)
    assert e["person_share"] == pytest.approx(sum(r["person_steps"] for r in bob)
                                              / sum(r["num_steps"] for r in bob))


def test_rounds_retrain_and_end_with_the_offline_novice(tmp_path):
    from safetensors.numpy import load_file

    rec = tmp_path / "r.parquet"
    r = cli("drive", "--operator", "cy", "--input", "virtual:0.2", "--operator", "di", "--input",
            "virtual:0.4", "--episodes", 1, "--rounds", 2, "--method", "mega-dagger",
            "--updates-per-round", 20, "--out", rec)
    assert r.exit_code == 0, r.output
    ds = Dataset.load(rec)
    assert [x["round"] for x in ds.rollouts] == [0, 0, 1, 1]
    assert [x["mode"] for x in ds.rollouts] == ["person", "person", "takeover", "takeover"]
    rounds = json.loads((tmp_path / "r-rounds" / "rounds.json").read_text())
    assert [x["round"] for x in rounds] == [0, 1] and rounds[0]["person_share"] == 1.0
    assert ds.rollouts[2]["policy"] == rounds[0]["trained_policy"]
    assert list(ds.extras) == ["pose"] and np.isfinite(ds.column("pose")).all()
    r = cli("train", "--dataset", rec, "--method", "mega-dagger", "--updates-per-round", 20,
            "--out", tmp_path / "off")
    assert r.exit_code == 0, r.output
    # both record the racing gate thresholds, as an online run does
    card = json.loads((tmp_path / "r-rounds" / "round-2" / "policy" / "policy.json").read_text())
    assert card["training"]["gate_thresholds"] == [0.1, 1.0]
    off_cfg = json.loads((tmp_path / "off" / "config.json").read_text())
    assert off_cfg["method_config"]["gate_thresholds"] == [0.1, 1.0]
    a = load_file(str(tmp_path / "r-rounds" / "round-2" / "policy" / "policy.safetensors"))
    b = load_file(str(tmp_path / "off" / "policy" / "policy.safetensors"))
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_keyboard_operator_takeover_steer_ramp_and_speed(monkeypatch):
    pygame = pytest.importorskip("pygame")
    from megadagger.humans.operators import MAX_STEER, KeyboardOperator

    held: set[int] = set()

    class Pressed:
        def __getitem__(self, k):
            return k in held

    monkeypatch.setattr(pygame.key, "get_pressed", lambda: Pressed())
    monkeypatch.setattr(pygame.event, "get", lambda: [])
    op = KeyboardOperator(steer_rate=3.0, accel=4.0)
    dt = 0.01
    assert op.poll(dt, 2.0).takeover is False
    held.update({pygame.K_UP, pygame.K_LEFT})
    first = op.poll(dt, 2.0)  # takeover starts from the car's speed (2.0), then accelerates
    assert first.takeover and first.command[1] == pytest.approx(2.0 + 4.0 * dt)
    assert first.command[0] == pytest.approx(3.0 * dt)  # steering ramps at 3 rad/s
    for _ in range(30):
        inp = op.poll(dt, 9.9)  # the car's speed no longer matters while held
    assert inp.command[0] == pytest.approx(MAX_STEER) and inp.command[1] == pytest.approx(
        2.0 + 4.0 * dt * 31)
    held.clear()
    held.add(pygame.K_SPACE)  # SPACE alone holds control; steering returns to straight
    inp = op.poll(dt, 3.0)
    assert inp.takeover and inp.command[0] == pytest.approx(MAX_STEER - 3.0 * dt)
    held.clear()
    assert op.poll(dt, 3.0).takeover is False


def test_drive_with_an_offscreen_window(tmp_path, monkeypatch):
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    out = tmp_path / "w.parquet"
    r = cli("drive", "--input", "virtual:0.1", "--operator", "x", "--show", "--fast",
            "--episodes", 1, "--out", out)
    assert r.exit_code == 0, r.output
    assert len(Dataset.load(out).rollouts) == 1


def test_offline_resume_skips_a_broken_newest_checkpoint(recorded, tmp_path):
    # offline training resumes like online training: from the newest *intact* checkpoint
    import warnings

    from megadagger.il.offline import run_offline_training

    _, rec = recorded
    ds = Dataset.load(rec)
    from megadagger.il import METHODS

    kw = dict(checkpoint_every=1, period=1)
    cfg = METHODS["mega-dagger"].with_(updates_per_round=10, hidden=(16, 16))
    clean = run_offline_training(ds, cfg, seed=3, period=1)
    run_offline_training(ds, cfg, seed=3, checkpoint_dir=tmp_path, **kw)
    latest = tmp_path / (tmp_path / "latest").read_text().strip()
    (latest / "state.json").write_text("{ not json")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        resumed = run_offline_training(ds, cfg, seed=3, checkpoint_dir=tmp_path, **kw)
    assert any(latest.name in str(w.message) for w in caught), [str(w.message) for w in caught]
    for p, q in zip(clean.policy.parameters(), resumed.policy.parameters(), strict=True):
        assert np.array_equal(p.detach().numpy(), q.detach().numpy())
    assert np.array_equal(clean.dataset.column("action"), resumed.dataset.column("action"))


def test_drive_episodes_store_the_pose_where_the_recording_declares_it(tmp_path):
    from megadagger.humans import DriveOptions, OperatorTask, drive_episodes, make_operator
    from megadagger.tracks import load_track

    tr = load_track("twin-straights")
    for extras, has_pose in ((OperatorTask.extras, True), (None, False)):
        task = OperatorTask(tr, make_operator("virtual", 0.0), "ann")
        ds = Dataset(task.obs_dim, 2, extras=extras)
        drive_episodes(task, None, ds, DriveOptions("ann", "virtual:0.0", 1), log=lambda *_: None)
        assert len(ds) > 0 and ("pose" in ds.extras) == has_pose
        if has_pose:  # the ego's pose after each step: it moves forward from its start
            assert np.isfinite(ds.column("pose")).all()
            assert np.linalg.norm(np.diff(ds.column("pose")[:, :2], axis=0), axis=1).min() > 0


def test_drive_episodes_gives_back_the_callers_thread_count():
    import torch

    from megadagger.humans import DriveOptions, OperatorTask, drive_episodes, make_operator
    from megadagger.tracks import load_track

    task = OperatorTask(load_track("twin-straights"), make_operator("virtual", 0.0), "ann")
    ds = Dataset(task.obs_dim, 2, extras=OperatorTask.extras)
    seen = []
    inner_step = task.step

    def step(*a, **kw):
        seen.append(torch.get_num_threads())
        return inner_step(*a, **kw)

    task.step = step
    torch.set_num_threads(3)  # the caller's (the autouse fixture restores the suite's afterwards)
    drive_episodes(task, None, ds, DriveOptions("ann", "virtual:0.0", 1), log=lambda *_: None)
    assert torch.get_num_threads() == 3
    assert seen and set(seen) == {1}  # one thread while driving


def test_a_killed_drive_session_keeps_every_finished_episode(tmp_path):
    """SIGKILL after k finished episodes: the recording holds exactly those k, whole, and trains."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from megadagger.il import Dataset, DatasetError

    rec = tmp_path / "rec.parquet"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "src")}
    proc = subprocess.Popen([sys.executable, "-m", "megadagger.cli.main", "drive", "--input", "virtual:0.1",
                             "--operator", "v", "--episodes", "200", "--no-show", "--fast", "--out", str(rec)],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 240
        k = 0
        while time.time() < deadline and k < 2:
            time.sleep(0.2)
            if rec.exists():
                try:
                    k = len(Dataset.load(rec).rollouts)
                except DatasetError:  # never: the file is replaced whole; but do not hide it
                    raise
        assert k >= 2, "the session wrote no second episode in time"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    ds = Dataset.load(rec)
    assert 2 <= len(ds.rollouts) < 200
    steps = np.bincount(ds.column("rollout_id"))
    for r in ds.rollouts:  # every recorded episode is whole
        assert steps[int(r["rollout_id"])] == r["num_steps"], r
    out = tmp_path / "run"
    r = cli("train", "--dataset", rec, "--method", "hg-dagger", "--track", "twin-straights",
            "--updates-per-round", 2, "--out", out)
    assert r.exit_code == 0, r.output
    assert (out / "policy" / "policy.json").is_file()
