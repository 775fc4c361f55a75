"""The drive window waits for the person: no step before the start key, none while paused.

Headless: an off-screen SDL window (``SDL_VIDEODRIVER=dummy``), the real keyboard operator, and
key events posted into pygame's queue from the task's ``idle`` hook (called once per loop while
the task waits) or from a wrapper around the simulator's step. The wrapper counts simulator steps,
so each test knows exactly how many steps ran when the person pressed a key.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from megadagger.il import Dataset

pygame = pytest.importorskip("pygame")


@pytest.fixture
def setup(monkeypatch):
    """(make_task, log): ``make_task(on_idle, on_step)`` builds a keyboard task on an off-screen
    window; ``log`` lists ("idle", steps so far) and ("step", step number) in call order."""
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    from megadagger.humans import OperatorTask
    from megadagger.humans.operators import KeyboardOperator
    from megadagger.humans.window import DriveWindow
    from megadagger.tracks import load_track

    tr = load_track("twin-straights")
    window = DriveWindow(tr, size=(320, 200))
    log: list[tuple[str, int]] = []

    def make_task(on_idle, on_step=lambda n: None, max_steps: int = 60):
        steps = [0]

        def idle() -> None:
            log.append(("idle", steps[0]))
            if sum(1 for k, _ in log if k == "idle") > 500:
                raise AssertionError("the task waited for ever")
            on_idle(sum(1 for k, _ in log if k == "idle"))

        task = OperatorTask(tr, KeyboardOperator(), "ada", window=window, idle=idle)
        inner_step = task.inner.step

        def counted(action, expert_in_control):
            steps[0] += 1
            log.append(("step", steps[0]))
            res = inner_step(action, expert_in_control)
            if steps_in_episode(log) >= max_steps and not res.done:  # short episodes
                res.done, res.outcome = True, "timeout"
            on_step(steps[0])
            return res

        monkeypatch.setattr(task.inner, "step", counted)
        return task, steps

    yield make_task, log
    window.close()


def steps_in_episode(log: list[tuple[str, int]]) -> int:
    """Steps since the last wait (the episode's steps so far)."""
    n = 0
    for k, _ in reversed(log):
        if k != "step":
            break
        n += 1
    return n


def post(*events: tuple[int, int]) -> None:
    for kind, key in events:
        pygame.event.post(pygame.event.Event(kind, key=key))


def tap(key: int) -> None:
    post((pygame.KEYDOWN, key), (pygame.KEYUP, key))


def drive(task, episodes: int = 1):
    from megadagger.humans import DriveOptions, drive_episodes

    ds = Dataset(task.obs_dim, 2, extras=task.extras)
    got = drive_episodes(task, None, ds, DriveOptions("ada", "keyboard", episodes),
                         log=lambda *_: None)
    return ds, got


def test_no_step_runs_before_the_person_presses_and_releases_space(setup):
    make_task, log = setup

    def on_idle(i: int) -> None:
        if i == 2:
            post((pygame.KEYUP, pygame.K_SPACE))  # a release whose press came earlier: ignored
        if i == 4:
            tap(pygame.K_p)  # pause before the start: ignored
        if i == 6:
            tap(pygame.K_SPACE)

    task, steps = make_task(on_idle)
    ds, got = drive(task)
    first_step = next(i for i, (k, _) in enumerate(log) if k == "step")
    idles_before = [n for k, n in log[:first_step] if k == "idle"]
    assert len(idles_before) == 6 and set(idles_before) == {0}  # waited 6 loops, stepping none
    assert all(k == "step" for k, _ in log[first_step:])  # then never waited again
    assert len(got) == 1 and len(ds) == steps[0] == ds.rollouts[0]["num_steps"]
    assert ds.rollouts[0]["pauses"] == 0 and ds.rollouts[0]["wait_s"] > 0
    np.testing.assert_array_equal(ds.column("step"), np.arange(steps[0]))


def test_each_episode_waits_again_and_enter_starts_too(setup):
    make_task, log = setup
    starts = []

    def on_idle(i: int) -> None:
        if i in (3, 8):  # first episode after 3 loops, the second 5 loops later
            starts.append(i)
            tap(pygame.K_RETURN)

    task, steps = make_task(on_idle, max_steps=30)
    ds, got = drive(task, episodes=2)
    assert len(got) == 2 and starts == [3, 8]
    per = np.bincount(ds.column("rollout_id"))
    # the second wait began after every step of the first episode, before any of the second
    second_wait = [n for k, n in log if k == "idle" and n > 0]
    assert len(second_wait) == 5 and set(second_wait) == {int(per[0])}
    assert per.sum() == steps[0]


def test_pause_stops_the_simulation_and_the_recording(setup):
    make_task, log = setup
    paused_at = 17

    def on_idle(i: int) -> None:
        if i == 1:
            tap(pygame.K_SPACE)  # start at once
        if i == 5:
            tap(pygame.K_p)  # resume after 4 loops paused

    def on_step(n: int) -> None:
        if n == paused_at:
            tap(pygame.K_p)

    task, steps = make_task(on_idle, on_step)
    ds, got = drive(task)
    paused = [n for k, n in log if k == "idle" and n > 0]
    assert paused == [paused_at] * 4  # four loops paused, all right after step 17
    after = [k for k, n in log[log.index(("idle", paused_at)):] if k == "step"]
    assert len(after) > 0  # it went on after the pause
    rec = ds.rollouts[0]
    assert rec["pauses"] == 1 and rec["paused_s"] > 0
    assert len(ds) == steps[0] == rec["num_steps"]  # no row for the paused time
    np.testing.assert_array_equal(ds.column("step"), np.arange(steps[0]))


def test_escape_while_waiting_records_nothing(setup):
    make_task, log = setup

    def on_idle(i: int) -> None:
        if i == 3:
            tap(pygame.K_ESCAPE)

    task, steps = make_task(on_idle)
    ds, got = drive(task, episodes=3)
    assert got == [] and len(ds) == 0 and ds.rollouts == []
    assert steps[0] <= 1  # the aborted episode ends at its first step, unrecorded


def test_virtual_operators_start_at_once_even_with_a_window(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    from megadagger.humans import DriveOptions, OperatorTask, drive_episodes, make_operator
    from megadagger.humans.window import DriveWindow
    from megadagger.tracks import load_track

    tr = load_track("twin-straights")
    window = DriveWindow(tr, size=(320, 200))

    def idle() -> None:
        raise AssertionError("a virtual operator waited")

    try:
        task = OperatorTask(tr, make_operator("virtual", 0.1), "v", window=window, idle=idle)
        ds = Dataset(task.obs_dim, 2, extras=task.extras)
        got = drive_episodes(task, None, ds, DriveOptions("v", "virtual:0.1", 2),
                             log=lambda *_: None)
    finally:
        window.close()
    assert len(got) == 2 and all(r["wait_s"] == 0 and r["pauses"] == 0 for r in ds.rollouts)


def test_pacer_leaves_the_wait_out_of_the_clock():
    from megadagger.humans.window import Pacer

    p = Pacer(0.01, realtime=False)
    p.sim_t = 1.0
    p.t0 = time.perf_counter() - 2.0  # 1 s simulated in 2 s of wall time
    p.skip(1.0)  # of which 1 s was a wait for the person
    assert p.rtf == pytest.approx(1.0, abs=0.05)
    before = time.perf_counter()
    p.next_t = before - 5.0
    p.skip(1.0)  # a step long overdue is not hurried after the wait: due now, not in the past
    assert p.next_t >= before
