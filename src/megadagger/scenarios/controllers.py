"""Who drives the ego in a batch of scenario episodes: a learned policy or an expert.

A controller is reset with the episode ids of the batch (so that per-episode randomness, such as
an imperfect expert's P(U) draw, is a function of the episode, not of the batch layout) and then
called once per step with the scenario; it returns (N, 2) ``[steer, speed]`` commands.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from megadagger.car import ObservationSpec
from megadagger.experts import LaneSwitcher, LaneSwitcherParams
from megadagger.experts.lane_switcher import DEFAULT_EXPERT_SEEDS

__all__ = ["Controller", "ExpertController", "NonFiniteCommandError", "PolicyController",
           "make_expert"]


class NonFiniteCommandError(ValueError):
    """A controller returned NaN or infinite commands (e.g. a policy with broken weights)."""


class Controller(Protocol):
    name: str

    def reset(self, episodes: np.ndarray) -> None: ...

    def __call__(self, scenario) -> np.ndarray: ...


class PolicyController:
    """Drives with anything that has ``predict(obs (N, B)) -> (N, 2)`` (e.g. ``MLPPolicy``).

    ``obs_spec``: the observation layout the policy was trained on; default the one its card
    gives (:meth:`ObservationSpec.for_policy <megadagger.car.ObservationSpec.for_policy>`: the
    recorded layout, or the rule for old cards with a warning), ``None`` for a policy without a
    card (``card()``). :func:`~megadagger.scenarios.evaluate.evaluate` refuses a scenario with
    another layout.
    """

    def __init__(self, policy, name: str = "policy", obs_spec: ObservationSpec | None = None) -> None:
        self.policy = policy
        self.name = name
        if obs_spec is None and callable(getattr(policy, "card", None)):
            obs_spec = ObservationSpec.for_policy(policy, where=f"{name}: observation")
        self.obs_spec = obs_spec

    def reset(self, episodes: np.ndarray) -> None:
        pass

    def __call__(self, scenario) -> np.ndarray:
        act = np.asarray(self.policy.predict(scenario.observation()), dtype=np.float64).reshape(-1, 2)
        if not np.isfinite(act).all():
            bad = int((~np.isfinite(act).all(axis=1)).sum())
            raise NonFiniteCommandError(
                f"policy {self.name!r} produced non-finite commands (NaN or inf) for {bad} of "
                f"{len(act)} cars, e.g. {act[~np.isfinite(act).all(axis=1)][0].tolist()}; its "
                "weights or inputs are broken (retrain it or load another checkpoint)")
        return act


class ExpertController:
    """Drives with a lane switcher; its planner state advances one step per call."""

    def __init__(self, expert: LaneSwitcher, name: str = "expert") -> None:
        self.expert = expert
        self.name = name
        self.state = None

    def reset(self, episodes: np.ndarray) -> None:
        self.state = self.expert.initial_state(np.asarray(episodes))

    def __call__(self, scenario) -> np.ndarray:
        actions, self.state = self.expert.plan(scenario.view(), self.state)
        return actions


def make_expert(track, p_undesired: float = 0.0, seed: int = DEFAULT_EXPERT_SEEDS[0],
                scan_angles: np.ndarray | None = None, **params) -> LaneSwitcher:
    """A lane-switching expert on ``track``'s lanes with imperfection P(U) = ``p_undesired``."""
    from megadagger.scenarios.overtaking import ScenarioParams

    angles = ScenarioParams().obs_angles if scan_angles is None else scan_angles
    return LaneSwitcher(track.lanes, LaneSwitcherParams(p_undesired=p_undesired, **params),
                        seed=seed, scan_angles=angles)
