"""A tiny pure-numpy task for tests and docs: keep a point mass in a winding corridor.

The corridor's centre is ``c(x) = A sin(k x)``, half-width ``W``. State: position (x, y) and
heading theta. Action: ``[steer (rad/s yaw rate), speed (m/s)]``. Observation (``obs_dim = 10``):
distances to the left and right walls at 4 look-ahead points (8 positive "ranges"), then
``sin(theta)`` and ``speed / v_max`` of the last step. Episode ends with ``"success"`` at
``x >= length``, ``"collision_wall"`` when ``|y - c(x)| >= W``, or ``"timeout"``.

Declarations (:mod:`megadagger.il.interfaces`): one extra, ``pose`` ``(3,)`` = (x, y, theta)
after the step; action bounds ``[-3, 3]`` rad/s and ``[0, 4]`` m/s (what :meth:`step` clips to);
gate thresholds ``(0.1, 1.0)``.

Safety score: a discrete-time CBF with ``h = d_wall**2 - alpha**2`` (d_wall: distance to the nearer
wall), ``sigma_t = h_{t+1} - (1 - gamma) h_t``. Progress: the speed of the step.

Experts (``num_experts`` of them) are pure-pursuit-like controllers towards the centre with an
expert-specific lateral offset and speed; each has an "undesired behaviour" mode (reversed
steering, as in the paper's imperfect experts) that switches on with probability ``p_undesired``
per step for ``undesired_len`` steps, drawn from a stream seeded by the episode seed. The draw
happens in :meth:`step`, so :meth:`expert_action` has no side effects.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from .interfaces import ActionPolicy, StepResult

__all__ = ["CorridorTask", "evaluate_policy"]


class CorridorTask:
    """Point mass in a winding corridor with ``num_experts`` imperfect experts (see module doc)."""

    obs_dim = 10
    act_dim = 2
    extras = {"pose": (3,)}  # (x, y, theta) after the step
    action_low = (-3.0, 0.0)  # what step() clips the action to
    action_high = (3.0, 4.0)
    gate_thresholds = (0.1, 1.0)  # |d yaw rate| rad/s, |d speed| m/s (kept from the racing values)

    def __init__(self, num_experts: int = 3, *, p_undesired: Sequence[float] | float = 0.02,
                 undesired_len: int = 8, length: float = 30.0, max_steps: int = 200,
                 dt: float = 0.1, half_width: float = 1.0, amplitude: float = 1.0,
                 wavenumber: float = 0.35, alpha: float = 0.2, gamma: float = 0.5) -> None:
        self.num_experts = int(num_experts)
        p = np.broadcast_to(np.asarray(p_undesired, np.float64), (self.num_experts,))
        self.p_undesired = p.copy()
        self.offsets = np.linspace(-0.3, 0.3, self.num_experts) if self.num_experts > 1 \
            else np.zeros(1)
        self.speeds = np.linspace(2.0, 3.0, self.num_experts) if self.num_experts > 1 \
            else np.full(1, 2.5)
        self.undesired_len, self.length, self.max_steps = undesired_len, length, max_steps
        self.dt, self.W, self.A, self.k = dt, half_width, amplitude, wavenumber
        self.alpha, self.gamma, self.v_max = alpha, gamma, 4.0
        self.lookahead = np.array([0.0, 0.5, 1.0, 2.0])
        self._rng = np.random.default_rng(0)
        self.expert = 0

    def _centre(self, x: np.ndarray | float) -> np.ndarray | float:
        return self.A * np.sin(self.k * np.asarray(x))

    def _obs(self) -> np.ndarray:
        c = self._centre(self.x + self.lookahead)
        left = c + self.W - self.y
        right = self.y - (c - self.W)
        return np.concatenate([left, right, [np.sin(self.theta), self.v / self.v_max]]).astype(
            np.float32)

    def _h(self) -> float:
        d = self.W - abs(self.y - float(self._centre(self.x)))
        return d * d - self.alpha**2

    def reset(self, seed: int, expert: int) -> np.ndarray:
        self._rng = np.random.default_rng(int(seed))
        self.expert = int(expert)
        self.x = 0.0
        self.y = float(self._rng.uniform(-0.3, 0.3))
        self.theta = float(self._rng.uniform(-0.2, 0.2))
        self.v = 0.0
        self.t = 0
        self.undesired_left = 0
        return self._obs()

    def expert_action(self) -> np.ndarray:
        e = self.expert
        look = 1.0
        target = float(self._centre(self.x + look)) + self.offsets[e]
        desired = np.arctan2(target - self.y, look)
        steer = 3.0 * (desired - self.theta)
        if self.undesired_left > 0:
            steer = -steer
        return np.array([steer, self.speeds[e]], dtype=np.float32)

    def step(self, action: np.ndarray, expert_in_control: bool) -> StepResult:
        steer = float(np.clip(action[0], -3.0, 3.0))
        self.v = float(np.clip(action[1], 0.0, self.v_max))
        h0 = self._h()
        self.theta = float(np.clip(self.theta + steer * self.dt, -1.2, 1.2))
        self.x += self.v * np.cos(self.theta) * self.dt
        self.y += self.v * np.sin(self.theta) * self.dt
        self.t += 1
        # advance the expert's internal state (its undesired-behaviour stream)
        if self.undesired_left > 0:
            self.undesired_left -= 1
        elif self._rng.random() < self.p_undesired[self.expert]:
            self.undesired_left = self.undesired_len
        sigma = self._h() - (1.0 - self.gamma) * h0
        outcome = None
        if abs(self.y - float(self._centre(self.x))) >= self.W:
            outcome = "collision_wall"
        elif self.x >= self.length:
            outcome = "success"
        elif self.t >= self.max_steps:
            outcome = "timeout"
        return StepResult(obs=self._obs(), done=outcome is not None, outcome=outcome,
                          safety=float(sigma), progress=self.v,
                          extras={"pose": np.array([self.x, self.y, self.theta], np.float32)})


def evaluate_policy(task: CorridorTask | Callable[[], CorridorTask], policy: ActionPolicy,
                    seeds: Sequence[int], max_steps: int = 10_000) -> list[str | None]:
    """Run ``policy`` alone (no expert) on each seed; return the outcomes in order.

    ``task`` is a task (reused) or a zero-argument factory. Works for any
    :class:`~megadagger.il.interfaces.InteractiveTask`.
    """
    env = task() if callable(task) and not hasattr(task, "reset") else task
    outcomes: list[str | None] = []
    for s in seeds:
        obs = env.reset(int(s), 0)
        outcome = None
        for _ in range(max_steps):
            res = env.step(policy.predict(obs), False)
            obs = res.obs
            if res.done:
                outcome = res.outcome
                break
        outcomes.append(outcome)
    return outcomes
