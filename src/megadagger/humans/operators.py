"""Operators: whoever supervises the novice in ``megadagger drive`` (a person or a simulated one).

An operator is polled once per control step and answers with an :class:`OperatorInput`: the
command it would give now (``[steer rad, speed m/s]``), whether it holds the takeover control,
and whether it asked to quit. Three kinds:

* :class:`KeyboardOperator` (pygame): arrows steer and change speed; holding SPACE or any arrow
  takes over, releasing all of them hands back;
* :class:`GamepadOperator` (pygame joystick): left stick steers, right trigger / left stick up
  accelerates; holding the dead-man button (default 4, "LB") or deflecting the stick takes over;
* :class:`VirtualOperator`: a simulated person for headless runs and measurements — an
  imperfect lane-switching expert (its P(U)) whose command is what it would drive, with a
  human-like takeover rule (:class:`TakeoverRule`): it notices a disagreement with the novice
  ``reaction_steps`` steps late and holds control until it has agreed for ``release_steps``.

Speeds of a person's command start from the car's speed at the takeover, so a takeover does not
brake the car.

Start and pause (pygame operators only): before each episode the window waits until the person
releases SPACE or ENTER (or the gamepad's ``start_button``); P (or ``start_button``) pauses and
resumes a running episode. These arrive as :class:`OperatorInput` ``start`` / ``pause`` flags;
:class:`megadagger.humans.session.OperatorTask` acts on them. Starting on the *release* means the
first recorded step never sees the start key still held (SPACE also takes over).
"""

from __future__ import annotations

import zlib
from collections import deque
from dataclasses import dataclass, field

import numpy as np

__all__ = ["GamepadOperator", "KeyboardOperator", "OperatorInput", "TakeoverRule",
           "VirtualOperator", "operator_seed", "parse_input"]

MAX_STEER = 0.4189  # rad


@dataclass
class OperatorInput:
    """One poll of an operator: ``command`` ``(2,)`` [steer rad, speed m/s], ``takeover``
    (holds the takeover control), ``quit`` (asked to stop the session), ``start`` (released a
    start key since the last poll: ready to drive, or resume), ``pause`` (pressed the pause key
    since the last poll: toggles the pause)."""

    command: np.ndarray
    takeover: bool
    quit: bool = False
    start: bool = False
    pause: bool = False


def operator_seed(name: str) -> int:
    """A stable seed for a virtual operator's expert from its name (CRC-32)."""
    return int(zlib.crc32(name.encode("utf-8")) & 0x7FFFFFFF)


def parse_input(text: str) -> tuple[str, float | None]:
    """``keyboard`` / ``gamepad`` / ``virtual:P`` -> (kind, P(U) or None); ``ValueError`` else."""
    t = text.strip().lower()
    if t in ("keyboard", "gamepad"):
        return t, None
    if t.startswith("virtual:"):
        try:
            p = float(t.split(":", 1)[1])
        except ValueError:
            raise ValueError(f"--input {text!r}: P(U) after 'virtual:' must be a number, e.g. "
                             "virtual:0.2") from None
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"--input {text!r}: P(U) must be in [0, 1]")
        return "virtual", p
    raise ValueError(f"--input {text!r}: expected keyboard, gamepad or virtual:P(U) "
                     "(e.g. virtual:0.2)")


@dataclass
class TakeoverRule:
    """A simulated person's takeover decision, from what the novice and the person command.

    A step *disagrees* when any ``|novice_k - person_k| > thresholds_k`` (HG-DAgger's test).
    Not in control: take over at step t iff step ``t - reaction_steps`` disagreed (the person
    reacts late). In control: hand back at step t iff the last ``release_steps`` steps, t
    included, all agreed and came after the takeover step. Reset per episode. Deterministic; a test replays it from the recorded
    commands.
    """

    thresholds: tuple[float, float] = (0.1, 1.0)
    reaction_steps: int = 20  # 0.2 s at 100 Hz
    release_steps: int = 30  # 0.3 s
    _hist: deque = field(default_factory=deque, repr=False)
    _agree_run: int = 0
    _in_control: bool = False

    def reset(self) -> None:
        self._hist = deque(maxlen=self.reaction_steps + 1)
        self._agree_run = 0
        self._in_control = False

    def __call__(self, novice: np.ndarray, person: np.ndarray) -> bool:
        """Whether the person drives this step."""
        if self._hist.maxlen != self.reaction_steps + 1:
            self.reset()
        dis = bool(np.any(np.abs(np.asarray(novice, np.float64) - np.asarray(person, np.float64))
                          > np.asarray(self.thresholds)))
        self._hist.append(dis)
        self._agree_run = 0 if dis else self._agree_run + 1
        if self._in_control:
            if self._agree_run >= self.release_steps:
                self._in_control = False
        elif len(self._hist) == self.reaction_steps + 1 and self._hist[0]:
            self._in_control = True
            self._agree_run = 0  # agreement before the takeover does not count
        return self._in_control


class VirtualOperator:
    """A simulated person: the task's imperfect expert drives, :class:`TakeoverRule` decides.

    ``command_fn()`` returns the expert's current command (the task provides it); the takeover
    decision needs the novice's command and is made by :meth:`decide`.
    """

    kind = "virtual"
    interactive = False

    def __init__(self, p_undesired: float, rule: TakeoverRule | None = None) -> None:
        self.p_undesired = float(p_undesired)
        self.rule = rule or TakeoverRule()

    def reset(self) -> None:
        self.rule.reset()

    def decide(self, novice: np.ndarray, person: np.ndarray) -> bool:
        return self.rule(novice, person)


class _PygameOperator:
    """Shared state of the pygame operators: the person's speed target and steering."""

    interactive = True
    kind = "keyboard"
    start_button: int | None = None  # a joystick button that starts and pauses (gamepad only)

    def __init__(self, max_speed: float = 8.0, steer_rate: float = 3.0, accel: float = 4.0,
                 brake: float = 8.0) -> None:
        self.max_speed, self.steer_rate = float(max_speed), float(steer_rate)
        self.accel, self.brake = float(accel), float(brake)
        self.steer = 0.0
        self.speed = 0.0
        self.was_takeover = False
        self._start = self._pause = self._armed = False

    def reset(self) -> None:
        self.steer, self.speed, self.was_takeover = 0.0, 0.0, False

    def _pump(self) -> bool:
        """Process window events; True if the window was closed or ESC pressed.

        SPACE/ENTER (or ``start_button``) pressed and then released is kept as ``start``; P
        pressed (or ``start_button`` pressed and released) as ``pause``, until :meth:`controls`
        reads them. A release whose press came before :meth:`begin_wait` does not count.
        """
        import pygame

        quit_ = False
        start_keys = (pygame.K_SPACE, pygame.K_RETURN)
        for ev in pygame.event.get():
            if ev.type == pygame.QUIT or (ev.type == pygame.KEYDOWN and ev.key == pygame.K_ESCAPE):
                quit_ = True
            elif ev.type == pygame.KEYDOWN and ev.key in start_keys:
                self._armed = True
            elif ev.type == pygame.KEYUP and ev.key in start_keys and self._armed:
                self._start, self._armed = True, False
            elif ev.type == pygame.KEYDOWN and ev.key == pygame.K_p:
                self._pause = True
            elif self.start_button is not None and getattr(ev, "button", None) == self.start_button:
                if ev.type == pygame.JOYBUTTONDOWN:
                    self._armed = True
                elif ev.type == pygame.JOYBUTTONUP and self._armed:
                    # one button: start, or pause / resume
                    self._start, self._pause, self._armed = True, True, False
        return quit_

    def begin_wait(self) -> bool:
        """Start waiting for the person: handle the pending events, then forget every start or
        pause seen so far (a key still held from the last episode cannot start the next one).
        True if the person asked to quit."""
        quit_ = self._pump()
        self._start = self._pause = self._armed = False
        return quit_

    def controls(self) -> tuple[bool, bool]:
        """(start, pause) seen since the last call; both are cleared."""
        out = (self._start, self._pause)
        self._start = self._pause = False
        return out

    def wait_poll(self) -> OperatorInput:
        """A poll while waiting (before an episode or paused): events only, no command."""
        quit_ = self._pump()
        start, pause = self.controls()
        return OperatorInput(np.array([self.steer, self.speed], np.float32), False, quit_,
                             start, pause)


class KeyboardOperator(_PygameOperator):
    """Arrow keys: LEFT/RIGHT steer (ramped at ``steer_rate`` rad/s, back to 0 when released),
    UP/DOWN change the speed target (``accel`` / ``brake`` m/s²); SPACE or any arrow held =
    takeover; SPACE or ENTER released starts an episode (or resumes), P pauses and resumes; ESC or
    closing the window quits."""

    kind = "keyboard"

    def poll(self, dt: float, car_speed: float) -> OperatorInput:
        import pygame

        quit_ = self._pump()
        keys = pygame.key.get_pressed()
        left, right = keys[pygame.K_LEFT], keys[pygame.K_RIGHT]
        up, down = keys[pygame.K_UP], keys[pygame.K_DOWN]
        takeover = bool(keys[pygame.K_SPACE] or left or right or up or down)
        if takeover and not self.was_takeover:
            self.speed = float(car_speed)  # a takeover continues at the car's speed
        self.was_takeover = takeover
        target = MAX_STEER * (float(left) - float(right))
        step = self.steer_rate * dt
        self.steer += float(np.clip(target - self.steer, -step, step))
        if up:
            self.speed = min(self.max_speed, self.speed + self.accel * dt)
        if down:
            self.speed = max(0.0, self.speed - self.brake * dt)
        start, pause = self.controls()
        return OperatorInput(np.array([self.steer, self.speed], np.float32), takeover, quit_,
                             start, pause)


class GamepadOperator(_PygameOperator):
    """A pygame joystick: axis ``steer_axis`` (left stick x) steers, ``throttle_axis`` (right
    trigger, -1..1) or the left stick up sets the speed target; the dead-man ``button`` held or a
    stick deflection above ``deadzone`` takes over; ``start_button`` (default 7, "Start")
    released starts an episode, and pauses or resumes one."""

    kind = "gamepad"

    def __init__(self, joystick, button: int = 4, steer_axis: int = 0, throttle_axis: int = 5,
                 deadzone: float = 0.15, start_button: int = 7, **kw) -> None:
        super().__init__(**kw)
        self.js = joystick
        self.start_button = int(start_button)
        self.button, self.steer_axis, self.throttle_axis = button, steer_axis, throttle_axis
        self.deadzone = float(deadzone)

    def _axis(self, i: int) -> float:
        return float(self.js.get_axis(i)) if 0 <= i < self.js.get_numaxes() else 0.0

    def poll(self, dt: float, car_speed: float) -> OperatorInput:
        quit_ = self._pump()
        sx = self._axis(self.steer_axis)
        sy = -self._axis(1)
        trig = (self._axis(self.throttle_axis) + 1.0) / 2.0 if self.js.get_numaxes() > \
            self.throttle_axis else 0.0
        held = self.button < self.js.get_numbuttons() and bool(self.js.get_button(self.button))
        takeover = held or abs(sx) > self.deadzone or abs(sy) > self.deadzone
        if takeover and not self.was_takeover:
            self.speed = float(car_speed)
        self.was_takeover = takeover
        self.steer = -MAX_STEER * (sx if abs(sx) > self.deadzone else 0.0)
        push = max(trig, sy if sy > self.deadzone else 0.0)
        brake = -sy if sy < -self.deadzone else 0.0
        self.speed = float(np.clip(self.speed + (self.accel * push - self.brake * brake) * dt,
                                   0.0, self.max_speed))
        start, pause = self.controls()
        return OperatorInput(np.array([self.steer, self.speed], np.float32), takeover, quit_,
                             start, pause)
