"""Drive sessions: people (or simulated people) supervising the novice in the overtaking scenario.

One episode is one call of the learning core's :func:`megadagger.il.collect_rollout`, with

* :class:`OperatorTask`, the racing task whose "expert" is the operator: ``expert_action()`` is
  the operator's command of this step (a person's input polled at the step boundary, or the
  virtual operator's expert), and ``step()`` also paces the loop to real time and redraws;
* :class:`OperatorGate`, an HG-DAgger gate that is the person: the person drives on a step iff
  they hold the takeover control on that step (the virtual operator: :class:`TakeoverRule`).
  The decision is made anew every step, so taking over and handing back never wait for anything,
  and the step on which the person first holds the control is already driven and recorded as
  theirs (the first correction step).

Waiting for the person: with a pygame operator (keyboard, gamepad) ``reset()`` shows "press
SPACE to start" and returns only when the person has pressed and released SPACE or ENTER (or the
gamepad's start button), so no simulator step runs, and none is recorded, before the person is
ready; the real-time clock starts then. P (or the start button) pauses a running episode between
two steps: nothing is simulated or recorded until P again or SPACE/ENTER, and the paused time
is left out of the pacing. Virtual operators are ready at once: they never wait, with or
without a window. The seconds waited are in the rollout record (``wait_s``, ``paused_s``,
``pauses``) and are left out of ``wall_s``.

Every step is logged (:meth:`OperatorGate.record` is True): the row's ``action`` is the person's
command, ``novice_action`` the novice's, ``expert_in_control`` the intervention flag; rows the
novice drove get status ``NOT_LABELLED`` (kept for the record and the effort figures, never
trained on). Without a novice the person drives every step (behaviour-cloning data).
Rollout records: operator name (``expert`` and ``operator``), ``expert_id``, input kind, P(U) of a
virtual operator, outcome, steps, takeovers and person steps, episode seed, round, policy.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from megadagger.il import AlwaysExpert, ControlRule, Dataset, Status, collect_rollout
from megadagger.il.collect import control_effort
from megadagger.il.interfaces import StepResult
from megadagger.scenarios.controllers import make_expert
from megadagger.scenarios.task import RacingTask

from .operators import (
    GamepadOperator,
    KeyboardOperator,
    VirtualOperator,
    operator_seed,
)

__all__ = ["DriveOptions", "EpisodeSummary", "OperatorGate", "OperatorTask", "drive_episodes",
           "effort", "make_operator", "takeovers"]


def takeovers(flag: np.ndarray) -> int:
    """Number of handovers to the person (False -> True transitions; a rollout that starts with
    the person driving counts one)."""
    return control_effort(flag)["takeovers"]  # the stretches of the person in control


def effort(ds: Dataset, rollout_ids: list[int] | None = None) -> dict[str, float]:
    """Person effort over rollouts of a drive recording: takeovers per episode and the share of
    steps the person drove (all rollouts when ``rollout_ids`` is None). An episode the person
    drove alone (``mode == "person"``) counts no takeover."""
    rid = ds.column("rollout_id")
    ids = sorted(set(np.unique(rid).tolist())) if rollout_ids is None else list(rollout_ids)
    flag = ds.column("expert_in_control")
    person_only = {int(r["rollout_id"]) for r in ds.rollouts if r.get("mode") == "person"}
    tk, steps, person = 0, 0, 0
    for r in ids:
        rows = np.flatnonzero(rid == r)
        rows = rows[np.argsort(ds.column("step")[rows], kind="stable")]
        tk += 0 if r in person_only else takeovers(flag[rows])  # driving alone: no takeover
        steps += rows.size
        person += int(flag[rows].sum())
    n = max(1, len(ids))
    return {"episodes": len(ids), "takeovers_per_episode": tk / n,
            "person_share": person / steps if steps else float("nan")}


class OperatorTask:
    """:class:`RacingTask` with the operator as its one expert (see module doc).

    Args:
        track: the track. operator: a :class:`VirtualOperator` or a pygame operator.
        name: operator name (seeds a virtual operator's expert). window: a ``DriveWindow`` or
        None. pacer: a ``Pacer`` (real time) or None (as fast as possible). hud: text for the
        window's lines (``input``, ``episode``, ``help``). idle: called once per loop while waiting
        for the person (default: sleep 1/60 s).
    """

    START_BANNER = "press SPACE to start"
    PAUSE_BANNER = "PAUSED - P or SPACE to go on"

    act_dim = 2
    num_experts = 1
    extras = RacingTask.extras
    gate_thresholds = RacingTask.gate_thresholds

    def __init__(self, track, operator, name: str, window=None, pacer=None,
                 hud: dict[str, Any] | None = None,
                 idle: Callable[[], None] | None = None) -> None:
        self.operator = operator
        p_u = operator.p_undesired if isinstance(operator, VirtualOperator) else 0.0
        expert = make_expert(track, p_u, operator_seed(name))
        self.inner = RacingTask(track, experts=[expert])
        self.obs_dim = self.inner.obs_dim
        self.window, self.pacer = window, pacer
        self.hud = hud or {}
        self.name = name
        self.person_cmd = np.zeros(2, np.float32)
        self.person_takeover = False
        self.person_driving = False
        self.quit = False
        self.t = 0
        self.idle = idle if idle is not None else (lambda: time.sleep(1.0 / 60.0))
        self.wait_s = 0.0  # this episode: seconds waited for the start
        self.paused_s = 0.0  # this episode: seconds paused
        self.pauses = 0
        self._pause_asked = False

    # -- the operator's side
    def _car_speed(self) -> float:
        return float(self.inner.scenario.world.state[0, 0, 3])

    def _poll(self) -> None:
        if getattr(self.operator, "interactive", False):
            dt = self.inner.params.dt
            inp = self.operator.poll(dt, self._car_speed())
            self.person_cmd, self.person_takeover = inp.command, inp.takeover
            self.quit = self.quit or inp.quit
            self._pause_asked = self._pause_asked or inp.pause

    def _wait(self, banner: str, paused: bool) -> float:
        """Block until the person starts (``start``; when ``paused`` also ``pause``) or quits,
        redrawing the window with ``banner``. No simulator step runs. Returns the seconds waited."""
        op = self.operator
        t0 = time.perf_counter()
        begin = getattr(op, "begin_wait", None)  # the pygame operators; any other interactive
        self.quit = self.quit or bool(begin is not None and begin())  # one is polled with dt 0
        while not self.quit:
            inp = op.wait_poll() if hasattr(op, "wait_poll") else op.poll(0.0, self._car_speed())
            if inp.quit:
                self.quit = True
            elif inp.start or (paused and inp.pause):
                break
            else:
                self._draw(force=True, banner=banner)
                self.idle()
        return time.perf_counter() - t0

    def _pause(self) -> None:
        """The person asked to pause: wait for them between two steps (nothing is recorded)."""
        self._pause_asked = False
        waited = self._wait(self.PAUSE_BANNER, paused=True)
        self.paused_s += waited
        self.pauses += 1
        if self.pacer is not None:
            self.pacer.skip(waited)
        self._pause_asked = False
        self._poll()  # the person's command as it is now

    def _draw(self, force: bool = False, outcome: str | None = None,
              banner: str | None = None) -> None:
        if self.window is None:
            return
        st = self.inner.scenario.world.state[0]
        who = "PERSON" if self.person_driving else "novice"
        h = self.hud
        fps = f"{self.pacer.fps:4.0f}" if self.pacer else "  - "
        rtf = f"{self.pacer.rtf:4.2f}" if self.pacer else "  - "
        lines = [f"{self.name} ({h.get('input', '')})  episode {h.get('episode', '?')}  "
                 f"t {self.t * self.inner.params.dt:4.2f} s  v {st[0, 3]:4.1f} m/s",
                 f"driving: {who}   fps {fps}   RTF {rtf}   {outcome or 'running'}",
                 h.get("help", "")]
        self.window.draw(st[0, [0, 1, 4]], st[1, [0, 1, 4]],
                         self.inner.scenario.observation()[0], self.inner.params.obs_angles,
                         lines, self.person_driving, force=force, banner=banner)

    # -- InteractiveTask
    def policy_metadata(self) -> dict[str, Any]:
        """The racing task's policy card entries (the observation layout)."""
        return self.inner.policy_metadata()

    def reset(self, seed: int, expert: int) -> np.ndarray:
        obs = self.inner.reset(seed, 0)
        self.operator.reset()
        self.t = 0
        self.person_driving = False
        self.wait_s, self.paused_s, self.pauses = 0.0, 0.0, 0
        self._pause_asked = False
        if getattr(self.operator, "interactive", False):  # a person: wait until they are ready
            self.wait_s = self._wait(self.START_BANNER, paused=False)
        if self.pacer is not None:
            self.pacer.reset()  # the clock starts when the person does
        self._pause_asked = False
        self._poll()
        self._draw(force=True)
        return obs

    def expert_action(self) -> np.ndarray:
        if getattr(self.operator, "interactive", False):
            return np.asarray(self.person_cmd, np.float32).copy()
        return self.inner.expert_action()

    def step(self, action: np.ndarray, expert_in_control: bool) -> StepResult:
        self.person_driving = bool(expert_in_control)
        res = self.inner.step(action, expert_in_control)
        self.t += 1
        if self.pacer is not None:
            self.pacer.wait()
        self._draw(force=res.done, outcome=res.outcome)
        if self.pacer is not None and self.window is not None:
            self.pacer.frame()
        self._poll()
        if self._pause_asked and not res.done and not self.quit:
            self._pause()
        if self.quit and not res.done:
            res.done, res.outcome = True, "aborted"
        return res


class OperatorGate(ControlRule):
    """HG-DAgger's gate played by the person: they drive iff they hold the takeover control.

    A virtual operator decides with its :class:`TakeoverRule` from the novice's and its own
    command. Every step is logged (see module doc)."""

    def __init__(self, task: OperatorTask) -> None:
        self.task = task

    def expert_in_control(self, obs, novice_action, expert_action, rng) -> bool:  # noqa: D102
        op = self.task.operator
        if isinstance(op, VirtualOperator):
            return op.decide(novice_action, expert_action)
        return bool(self.task.person_takeover)

    def record(self, expert_in_control: bool) -> bool:
        return True


@dataclass
class DriveOptions:
    """Settings of one operator's drive: ``name``, ``input`` (keyboard|gamepad|virtual:P),
    ``episodes``, base ``seed`` (episode seed = seed * 1_000_003 + rollout id), ``show`` a window,
    ``realtime`` pacing, ``round`` index and ``policy`` path for the records; ``save_to``: the
    recording, written atomically after every finished episode (so a crash, Ctrl-C or a killed
    process loses at most the episode in progress)."""

    name: str
    input: str
    episodes: int
    seed: int = 0
    round: int = 0
    policy: str | None = None
    method: str | None = None
    save_to: Path | None = None


@dataclass
class EpisodeSummary:
    rollout_id: int
    outcome: str | None
    steps: int
    takeovers: int
    person_steps: int


def make_operator(kind: str, p_undesired: float | None, log=print):
    """The operator for an ``--input`` kind. A missing gamepad falls back to the keyboard (said
    through ``log``)."""
    if kind == "virtual":
        return VirtualOperator(float(p_undesired or 0.0))
    if kind == "gamepad":
        import pygame

        pygame.joystick.init()
        if pygame.joystick.get_count() == 0:
            log("no gamepad found (pygame sees 0 joysticks); using the keyboard instead: arrows "
                "steer and change speed, SPACE or any arrow held = take over")
            return KeyboardOperator()
        js = pygame.joystick.Joystick(0)
        js.init()
        log(f"gamepad: {js.get_name()} (hold button 4 or move the left stick to take over)")
        return GamepadOperator(js)
    return KeyboardOperator()


class _Inference:
    """The novice's ``predict`` without autograd (per-step latency)."""

    def __init__(self, policy) -> None:
        self.policy = policy

    def predict(self, obs: np.ndarray) -> np.ndarray:
        import torch

        with torch.inference_mode():
            return self.policy.predict(obs)


def _expert_id(ds: Dataset, name: str) -> int:
    from megadagger.io.bags import expert_id_for

    return expert_id_for(ds, name)


def drive_episodes(task: OperatorTask, novice, ds: Dataset, opt: DriveOptions,
                   log=print) -> list[EpisodeSummary]:
    """Run ``opt.episodes`` episodes, appending each finished one to ``ds`` as a rollout.

    An episode ended by the person quitting (``aborted``) is not recorded, and no further episode
    starts. The task's ``pose`` extra is stored if ``ds`` declares it (a recording made by
    ``drive`` does; one imported without extras gets none). Returns the summaries of the recorded
    episodes. PyTorch runs on one thread meanwhile (per-step inference: threads only add latency
    and contention); the caller's thread count is restored afterwards.
    """
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _drive_episodes(task, novice, ds, opt, log)
    finally:
        torch.set_num_threads(before)


def _drive_episodes(task: OperatorTask, novice, ds: Dataset, opt: DriveOptions,
                    log) -> list[EpisodeSummary]:
    eid = _expert_id(ds, opt.name)
    if novice is not None:
        novice = _Inference(novice)
    gate: ControlRule = OperatorGate(task) if novice is not None else AlwaysExpert()
    out: list[EpisodeSummary] = []
    rng = np.random.default_rng(opt.seed)
    for e in range(opt.episodes):
        ids = [int(r["rollout_id"]) for r in ds.rollouts if "rollout_id" in r]
        rid = max(ids, default=-1) + 1
        seed = opt.seed * 1_000_003 + rid
        task.hud["episode"] = f"{e + 1}/{opt.episodes}"
        t0 = time.perf_counter()
        ro = collect_rollout(task, novice, 0, gate, seed=seed, rng=rng,
                             max_steps=task.inner.params.max_steps + 1)
        wall = time.perf_counter() - t0 - task.wait_s - task.paused_s  # driving time only
        outcome = ro.meta["outcome"]
        if outcome == "aborted":
            log(f"episode {e + 1} aborted by {opt.name}; not recorded")
            break
        flag = ro.expert_in_control
        status = np.where(flag, Status.KEPT, Status.NOT_LABELLED).astype(np.int8)
        ds.append(ro.obs, ro.action, expert_id=eid, rollout_id=rid, step=ro.step,
                  safety=ro.safety, progress=ro.progress, status=status,
                  extras={k: v for k, v in ro.extras.items() if k in ds.extras},
                  expert_in_control=flag, novice_action=ro.novice_action)
        kind = opt.input.split(":")[0]
        p_u = float(opt.input.split(":")[1]) if kind == "virtual" else None
        tk = takeovers(flag) if novice is not None else 0
        rec = {"rollout_id": rid, "expert": opt.name, "operator": opt.name, "expert_id": eid,
               "source": "drive", "input": opt.input, "p_undesired": p_u, "seed": seed,
               "outcome": outcome, "num_steps": int(ro.meta["num_steps"]),
               "person_steps": int(flag.sum()), "takeovers": tk, "round": opt.round,
               "policy": opt.policy, "method": opt.method, "mode": "takeover" if novice is not
               None else "person", "wall_s": round(wall, 3),
               "wait_s": round(task.wait_s, 3), "paused_s": round(task.paused_s, 3),
               "pauses": task.pauses,
               "sim_s": round(len(ro) * task.inner.params.dt, 3),
               "observation": task.inner.obs_spec.to_json()}
        ds.add_rollout(rec)
        if opt.save_to is not None:
            save_recording(ds, opt.save_to)  # atomic (temporary file, then rename)
        out.append(EpisodeSummary(rid, outcome, len(ro), tk, int(flag.sum())))
        log(f"{opt.name} episode {e + 1}/{opt.episodes}: {outcome} after {len(ro)} steps, "
            f"person drove {int(flag.sum())} ({tk} takeovers); {wall:.1f} s wall")
    return out


def save_recording(ds: Dataset, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    ds.save(path)
