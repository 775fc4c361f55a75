"""Small scripted tasks for the rule tests: every observation, label and score is known in advance.

Not a test module (no ``test_`` prefix); imported by the rule and resume tests.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from megadagger.il.interfaces import StepResult


class ScriptedTask:
    """``num_experts`` experts on an episode of ``n_steps`` steps, everything scripted.

    Observation before step t: the unit vector e_t of ``R^(n_steps + 1)`` (so the same step of two
    episodes is the same state, and different steps are orthogonal: cosine 0). Expert e's label at
    step t is ``[label(e, t), 0]``; the transition's sigma is ``sigma(e, t)`` and its progress
    ``progress(e, t)``. The episode ends after ``n_steps`` steps with outcome ``"end"``.
    """

    act_dim = 2

    def __init__(self, n_steps: int, num_experts: int = 1,
                 label: Callable[[int, int], float] = lambda e, t: 10.0 * (e + 1),
                 sigma: Callable[[int, int], float] = lambda e, t: 1.0,
                 progress: Callable[[int, int], float] = lambda e, t: 1.0) -> None:
        self.n_steps, self.num_experts = int(n_steps), int(num_experts)
        self.obs_dim = self.n_steps + 1
        self.label, self.sigma, self.progress = label, sigma, progress
        self.expert = 0
        self.t = 0
        self.applied: list[np.ndarray] = []

    def _obs(self) -> np.ndarray:
        o = np.zeros(self.obs_dim, np.float32)
        o[self.t] = 1.0
        return o

    def reset(self, seed: int, expert: int) -> np.ndarray:
        self.expert, self.t = int(expert), 0
        self.applied = []
        return self._obs()

    def expert_action(self) -> np.ndarray:
        return np.array([self.label(self.expert, self.t), 0.0], np.float32)

    def step(self, action: np.ndarray, expert_in_control: bool) -> StepResult:
        e, t = self.expert, self.t
        self.applied.append(np.asarray(action, np.float32).copy())
        self.t += 1
        done = self.t >= self.n_steps
        return StepResult(obs=self._obs(), done=done, outcome="end" if done else None,
                          safety=float(self.sigma(e, t)), progress=float(self.progress(e, t)))


class FixedNovice:
    """A novice that answers ``fn(obs)``; counts its calls."""

    def __init__(self, fn: Callable[[np.ndarray], np.ndarray]) -> None:
        self.fn = fn
        self.calls = 0

    def predict(self, obs: np.ndarray) -> np.ndarray:
        self.calls += 1
        return np.asarray(self.fn(obs), np.float32)
