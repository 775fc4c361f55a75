"""The overtaking scenario as an :class:`megadagger.il.InteractiveTask` for the learning core.

The learning core never sees the simulator: per step it gets the observation (the beams of
``params.observation``, a :class:`~megadagger.car.ObservationSpec`; default 108 of 1080), the
supervising expert's command, σ (CBF condition, :mod:`megadagger.scenarios.safety`), the ego's
speed as progress score, and the ego pose as the task's one declared per-sample extra
(``extras = {"pose": (3,)}``: x, y in m, yaw in rad, after the step). The HG-DAgger gate's
thresholds are the paper's, declared here: 0.1 rad steering, 1.0 m/s speed.
:meth:`RacingTask.policy_metadata` hands the loop the observation spec, which it writes into the
trained policy's card.

Experts: ``num_experts`` lane switchers with imperfection P(U), one per seed (the paper's five
experts are seeds 5392, 6313, 5065, 7682, 4864 with P(U) = 0.5). Episode ``seed`` decides the start
point (uniform over lane-0 waypoints) and, with the expert's own seed, the P(U) draw.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from megadagger.car import ObservationSpec
from megadagger.experts import LaneSwitcher
from megadagger.experts.lane_switcher import DEFAULT_EXPERT_SEEDS
from megadagger.il.interfaces import StepResult
from megadagger.scenarios.controllers import make_expert
from megadagger.scenarios.overtaking import OUTCOMES, OvertakingScenario, ScenarioParams

__all__ = ["RacingTask"]


#: episode ``e`` draws its start and noise seed from ``default_rng([e, EPISODE_SALT])``
EPISODE_SALT = 104729

class RacingTask:
    """Single-env overtaking episodes supervised by one of several imperfect experts.

    Args:
        track: the track.
        p_undesired: P(U) of every expert (or a sequence, one per expert).
        expert_seeds: one seed per expert.
        params: scenario settings.
        experts: pre-built experts (overrides ``p_undesired``/``expert_seeds``).
        expert_params: extra :class:`LaneSwitcherParams` fields for every expert.
    """

    act_dim = 2
    extras = {"pose": (3,)}  # the ego's [x m, y m, yaw rad] after the step
    gate_thresholds = (0.1, 1.0)  # the paper's: |d steer| rad, |d speed| m/s

    def __init__(self, track, p_undesired: float | tuple[float, ...] = 0.5,
                 expert_seeds: tuple[int, ...] = DEFAULT_EXPERT_SEEDS,
                 params: ScenarioParams | None = None, experts: list[LaneSwitcher] | None = None,
                 **expert_params) -> None:
        self.track = track
        self.params = params or ScenarioParams()
        self.scenario = OvertakingScenario(track, 1, self.params, seed=0)
        angles = self.params.obs_angles
        if experts is None:
            pus = (p_undesired,) * len(expert_seeds) if np.isscalar(p_undesired) else tuple(p_undesired)
            experts = [make_expert(track, float(p), int(s), scan_angles=angles, **expert_params)
                       for p, s in zip(pus, expert_seeds, strict=True)]
        self.experts = list(experts)
        self.num_experts = len(self.experts)
        self.obs_dim = int(angles.size)
        self._expert: LaneSwitcher | None = None
        self._state = None
        self._planned: tuple[np.ndarray, np.ndarray, object] | None = None
        self.start_index = 0
        self.undesired = False

    @property
    def obs_spec(self) -> ObservationSpec:
        """Which beams of the scan form the observation (``params.observation``)."""
        return self.params.observation

    def policy_metadata(self) -> dict[str, Any]:
        """Policy card entries of a novice trained on this task: the observation layout."""
        return {"observation": self.obs_spec.to_json()}

    def reset(self, seed: int, expert: int) -> np.ndarray:
        if not 0 <= expert < self.num_experts:
            raise ValueError(f"expert must be in [0, {self.num_experts}), got {expert}")
        rng = np.random.default_rng([int(seed), EPISODE_SALT])
        self.start_index = int(rng.integers(0, len(self.track.lane(0).xy)))
        self.scenario.world.seed(int(rng.integers(0, 2**62)))
        obs = self.scenario.reset(np.array([self.start_index]))
        self._expert = self.experts[expert]
        self._state = self._expert.initial_state(np.array([seed]))
        self.undesired = bool(self._state.undesired[0])
        self._planned = None
        return obs[0]

    def episode_flagged(self) -> bool:
        """Whether the current episode is one of the supervising expert's undesired ones (its
        P(U) draw at :meth:`reset`): the ground truth the oracle ``oracle_drop_flagged`` reads."""
        if self._expert is None:
            raise RuntimeError("call reset() before episode_flagged()")
        return self.undesired

    def _plan(self) -> tuple[np.ndarray, np.ndarray, object]:
        if self._planned is None:
            if self._expert is None:
                raise RuntimeError("call reset() before expert_action()/step()")
            self._planned = self._expert.plan_with_intended(self.scenario.view(), self._state)
        return self._planned

    def expert_action(self) -> np.ndarray:
        return self._plan()[0][0].copy()

    def expert_intended_action(self) -> np.ndarray:
        """What the expert meant to command now: its command with an undesired episode's
        steering negation undone (equal to :meth:`expert_action` in a normal episode)."""
        cmd, intended_steer, _ = self._plan()
        return np.array([intended_steer[0], cmd[0, 1]])

    def step(self, action: np.ndarray, expert_in_control: bool) -> StepResult:
        _, _, next_state = self._plan()
        self._state = next_state
        self._planned = None
        out = self.scenario.step(np.asarray(action, dtype=np.float64).reshape(1, 2))
        done = bool(out.done[0])
        outcome = OUTCOMES[int(out.outcome[0])] if done else None
        st = self.scenario.world.state[0, 0]
        return StepResult(obs=out.obs[0], done=done, outcome=outcome, safety=float(out.safety[0]),
                          progress=float(out.progress[0]), info={"undesired": self.undesired},
                          extras={"pose": np.array([st[0], st[1], st[4]])})
