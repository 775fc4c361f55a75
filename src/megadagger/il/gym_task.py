"""Any Gymnasium environment plus callable experts as an :class:`~.interfaces.InteractiveTask`.

:class:`GymnasiumTask` is the bridge between a Gymnasium env with a continuous (``Box``) action
space and the learning core, so that every method in :data:`megadagger.il.METHODS` trains on it
unchanged. The racing task (``megadagger.scenarios.task``) and the toy corridor
(:mod:`megadagger.il.toy`) implement the same three methods by hand.

What the task does, per episode and step:

* ``reset(seed, expert)`` calls ``env.reset(seed=seed)`` (so the episode is a function of the seed)
  and, if the supervising expert has a ``reset`` method, ``expert.reset(s)`` with a seed ``s``
  derived from ``(seed, expert)``, for experts with their own randomness (noise) or memory (delay).
* Each observation is shown to the supervising expert **exactly once**, in order: the first call
  of :meth:`~GymnasiumTask.expert_action` after an observation calls ``expert(obs)`` and caches
  the answer; :meth:`~GymnasiumTask.step` calls it if nobody asked. So ``expert_action`` has no
  side effects, and a stateful expert sees the same sequence whether or not the core asked.
* The expert's command is clipped to the action space's bounds and that is its label (what the
  env would apply). The action passed to ``step`` (expert's or novice's) is clipped the same way
  before ``env.step``.
* The episode ends when the env reports ``terminated`` or ``truncated`` (e.g. Gymnasium's
  ``TimeLimit``); the outcome is ``outcome_fn(obs, info)`` if given, else ``"terminated"`` or
  ``"truncated"``.
* Safety score sigma_t of the transition ``o_t -> o_{t+1}``: ``safety_fn(o_{t+1}, info)``, or,
  with ``barrier_fn`` (a barrier function h, ``h >= 0`` safe), the discrete-time CBF condition
  ``h(o_{t+1}) - (1 - gamma) h(o_t)`` that the paper uses; NaN (no score: the filter never
  fires) if neither is given. Progress: ``progress_fn(o_{t+1}, info)``, default the env's reward.

``info`` given to ``safety_fn``, ``progress_fn``, ``outcome_fn`` and returned in
:attr:`StepResult.info` is the env's info dict plus ``"reward"``, ``"terminated"`` and
``"truncated"`` of the step.

Observations are flattened to float32 ``(obs_dim,)``; actions are ``(act_dim,)`` (a multi-dim
``Box`` is flattened, and reshaped back for ``env.step``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from .interfaces import StepResult

__all__ = ["GymnasiumTask", "GymTaskError"]

Expert = Callable[[np.ndarray], Any]
ObsInfoFn = Callable[[np.ndarray, dict[str, Any]], float]


class GymTaskError(ValueError):
    """Bad input to :class:`GymnasiumTask` (the message names the argument)."""


def _make_env(env: str | gym.Env | Callable[[], gym.Env], env_kwargs: dict[str, Any]) -> gym.Env:
    if isinstance(env, str):
        try:
            return gym.make(env, **env_kwargs)
        except gym.error.Error as e:
            raise GymTaskError(f"env: cannot make Gymnasium env {env!r}: {e}") from e
    if isinstance(env, gym.Env):
        if env_kwargs:
            raise GymTaskError("env_kwargs: only allowed with an env id (str), not an env instance")
        return env
    if callable(env):
        made = env(**env_kwargs)
        if not isinstance(made, gym.Env):
            raise GymTaskError(f"env: the factory returned {type(made).__name__}, "
                               "not a gymnasium.Env")
        return made
    raise GymTaskError(f"env: expected an env id (str), a gymnasium.Env or a factory, "
                       f"got {type(env).__name__}")


def _box(space: Any, what: str) -> gym.spaces.Box:
    if not isinstance(space, gym.spaces.Box):
        hint = (" (learning core policies output continuous actions; use a continuous variant, "
                "e.g. MountainCarContinuous-v0 instead of MountainCar-v0)") if what == "action" \
            else ""
        raise GymTaskError(f"env.{what}_space: must be a gymnasium.spaces.Box, got "
                           f"{type(space).__name__} {space}{hint}")
    return space


def _scalar(value: Any, name: str) -> float:
    try:
        x = float(np.asarray(value, np.float64).reshape(()))
    except (TypeError, ValueError) as e:
        raise GymTaskError(f"{name} must return a real number, got {value!r}") from e
    if not np.isfinite(x):
        raise GymTaskError(f"{name} returned {x} (must be finite; pass None to have no score)")
    return x


class GymnasiumTask:
    """A Gymnasium env supervised by one of several callable experts (see module doc).

    Args:
        env: a Gymnasium env id (``"Pendulum-v1"``, made with ``gymnasium.make(env, **env_kwargs)``),
            a ``gymnasium.Env`` instance, or a zero-argument factory returning one. Its action
            space must be a ``Box``; its observation space a ``Box``.
        experts: one or more callables ``expert(obs) -> action``: ``obs`` a float32 ``(obs_dim,)``
            array, the action ``(act_dim,)`` (a scalar is accepted when ``act_dim == 1``) in the
            env's units, finite. An expert with a ``reset(seed: int)`` method is reset at the start
            of every episode it supervises.
        safety_fn: ``safety_fn(obs_after, info) -> sigma`` (``>= 0`` safe). Exclusive with
            ``barrier_fn``.
        barrier_fn: ``h(obs) -> float`` (``>= 0`` safe); sigma is the CBF condition
            ``h(o_{t+1}) - (1 - gamma) h(o_t)``.
        gamma: CBF decay rate in ``(0, 1]`` (with ``barrier_fn``).
        progress_fn: ``progress_fn(obs_after, info) -> float``; default the step's reward.
        outcome_fn: ``outcome_fn(obs_after, info) -> str`` for the last step of an episode;
            default ``"terminated"`` / ``"truncated"``.
        env_kwargs: passed to ``gymnasium.make`` (env id) or to the factory.
    """

    def __init__(self, env: str | gym.Env | Callable[[], gym.Env], experts: Sequence[Expert], *,
                 safety_fn: ObsInfoFn | None = None,
                 barrier_fn: Callable[[np.ndarray], float] | None = None, gamma: float = 0.5,
                 progress_fn: ObsInfoFn | None = None,
                 outcome_fn: Callable[[np.ndarray, dict[str, Any]], str] | None = None,
                 env_kwargs: dict[str, Any] | None = None) -> None:
        self.env = _make_env(env, dict(env_kwargs or {}))
        self.obs_space = _box(self.env.observation_space, "observation")
        self.act_space = _box(self.env.action_space, "action")
        if callable(experts) or isinstance(experts, str | bytes):
            raise GymTaskError("experts: expected a list of callables, got a single "
                               f"{type(experts).__name__}; wrap it in a list")
        self.experts = list(experts)
        if not self.experts:
            raise GymTaskError("experts: need at least one expert")
        for i, e in enumerate(self.experts):
            if not callable(e):
                raise GymTaskError(f"experts[{i}]: not callable ({type(e).__name__})")
        for name, fn in (("safety_fn", safety_fn), ("barrier_fn", barrier_fn),
                         ("progress_fn", progress_fn), ("outcome_fn", outcome_fn)):
            if fn is not None and not callable(fn):
                raise GymTaskError(f"{name}: not callable ({type(fn).__name__})")
        if safety_fn is not None and barrier_fn is not None:
            raise GymTaskError("safety_fn and barrier_fn: give at most one")
        if not 0.0 < float(gamma) <= 1.0:
            raise GymTaskError(f"gamma: must be in (0, 1], got {gamma}")
        self.safety_fn, self.barrier_fn, self.gamma = safety_fn, barrier_fn, float(gamma)
        self.progress_fn, self.outcome_fn = progress_fn, outcome_fn
        self.obs_dim = int(np.prod(self.obs_space.shape))
        self.act_dim = int(np.prod(self.act_space.shape))
        self.num_experts = len(self.experts)
        self.low = np.asarray(self.act_space.low, np.float32).reshape(-1)
        self.high = np.asarray(self.act_space.high, np.float32).reshape(-1)
        # the Box bounds size the HG-DAgger gate's default thresholds (il.gate)
        self.action_low, self.action_high = self.low.astype(np.float64), self.high.astype(np.float64)
        self.expert = 0
        self._obs: np.ndarray | None = None
        self._h: float = float("nan")
        self._pending: np.ndarray | None = None
        self.t = 0

    # ------------------------------------------------------------------ helpers
    def _flat_obs(self, obs: Any) -> np.ndarray:
        o = np.asarray(obs, np.float32).reshape(-1)
        if o.size != self.obs_dim:
            raise GymTaskError(f"env: returned an observation of {o.size} values, its "
                               f"observation_space says {self.obs_dim}")
        return o

    def clip(self, action: np.ndarray) -> np.ndarray:
        """``(act_dim,)`` action clipped to the action space's bounds (float32)."""
        return np.clip(np.asarray(action, np.float32).reshape(-1), self.low, self.high)

    def _query_expert(self) -> np.ndarray:
        assert self._obs is not None
        e = self.expert
        raw = np.asarray(self.experts[e](self._obs.copy()), np.float64)
        if raw.shape == () and self.act_dim == 1:
            raw = raw.reshape(1)
        if raw.shape != (self.act_dim,):
            raise GymTaskError(f"experts[{e}] returned an action of shape {raw.shape}, expected "
                               f"({self.act_dim},) (the env's action_space {self.act_space})")
        if not np.all(np.isfinite(raw)):
            raise GymTaskError(f"experts[{e}] returned a non-finite action {raw.tolist()} at step "
                               f"{self.t} for observation {self._obs.tolist()}")
        return self.clip(raw)

    def _barrier(self, obs: np.ndarray) -> float:
        assert self.barrier_fn is not None
        return _scalar(self.barrier_fn(obs.copy()), "barrier_fn")

    # ------------------------------------------------------------------ InteractiveTask
    def reset(self, seed: int, expert: int) -> np.ndarray:
        """Start an episode: ``env.reset(seed=seed)``, reset ``experts[expert]``; first obs."""
        if not 0 <= int(expert) < self.num_experts:
            raise GymTaskError(f"expert: must be in [0, {self.num_experts}), got {expert}")
        self.expert = int(expert)
        obs, _ = self.env.reset(seed=int(seed))
        reset = getattr(self.experts[self.expert], "reset", None)
        if callable(reset):
            ss = np.random.SeedSequence([int(seed) & (2**63 - 1), self.expert, 0x6D6567])
            reset(int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1)))
        self._obs = self._flat_obs(obs)
        self._pending = None
        self.t = 0
        self._h = self._barrier(self._obs) if self.barrier_fn is not None else float("nan")
        return self._obs.copy()

    def expert_action(self) -> np.ndarray:
        """The supervising expert's clipped command for the current observation, ``(act_dim,)``."""
        if self._obs is None:
            raise RuntimeError("GymnasiumTask: call reset() before expert_action()")
        if self._pending is None:
            self._pending = self._query_expert()
        return self._pending.copy()

    def step(self, action: np.ndarray, expert_in_control: bool) -> StepResult:
        """Clip ``action`` (``(act_dim,)``) to the bounds, step the env, score the transition."""
        if self._obs is None:
            raise RuntimeError("GymnasiumTask: call reset() before step()")
        a = np.asarray(action, np.float32)
        if a.size != self.act_dim:
            raise GymTaskError(f"action: expected {self.act_dim} values, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise GymTaskError(f"action: non-finite {a.reshape(-1).tolist()} at step {self.t}")
        if self._pending is None:  # the expert sees every observation, asked or not
            self._pending = self._query_expert()
        applied = self.clip(a)
        obs, reward, terminated, truncated, env_info = self.env.step(
            applied.reshape(self.act_space.shape))
        nxt = self._flat_obs(obs)
        info: dict[str, Any] = {**dict(env_info), "reward": float(reward),
                                "terminated": bool(terminated), "truncated": bool(truncated)}
        if self.barrier_fn is not None:
            h1 = self._barrier(nxt)
            sigma = h1 - (1.0 - self.gamma) * self._h
            self._h = h1
        elif self.safety_fn is not None:
            sigma = _scalar(self.safety_fn(nxt.copy(), info), "safety_fn")
        else:
            sigma = float("nan")
        progress = (_scalar(self.progress_fn(nxt.copy(), info), "progress_fn")
                    if self.progress_fn is not None else float(reward))
        done = bool(terminated or truncated)
        outcome: str | None = None
        if done:
            if self.outcome_fn is not None:
                outcome = str(self.outcome_fn(nxt.copy(), info))
            else:
                outcome = "terminated" if terminated else "truncated"
        self._obs = nxt
        self._pending = None
        self.t += 1
        return StepResult(obs=nxt.copy(), done=done, outcome=outcome, safety=float(sigma),
                          progress=float(progress), info=info)

    def close(self) -> None:
        """Close the env."""
        self.env.close()
