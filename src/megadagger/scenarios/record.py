"""Per-step recording of single overtaking episodes (for rendering, tests and inspection).

:func:`record_rollout` runs one episode of :class:`~megadagger.scenarios.OvertakingScenario` with a
controller driving the ego and keeps, per step, what later stages need: both cars' poses and
speeds, the ego's 108-beam observation, the action, who drove, the distances from the ego's centre
to the nearest wall point and to the opponent, and σ of the transition.

Episode ``k`` of :func:`megadagger.scenarios.evaluate`'s start list (``start_points(track, n,
seed)[k]``, episode id ``seed * 1_000_003 + k``) is reproduced by ``episode=k, seed=seed``: same
start point and same per-episode randomness of the controller (an imperfect expert's P(U) draw).
Only the LiDAR noise stream differs from the batched evaluation (one env instead of n).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from megadagger.scenarios.evaluate import episode_ids, start_points
from megadagger.scenarios.overtaking import OUTCOMES, OvertakingScenario, ScenarioParams

__all__ = ["Recording", "record_rollout"]


@dataclass
class Recording:
    """One recorded episode of T steps (arrays indexed by time; index 0 is the spawn state).

    Attributes:
        track_name: the track's name.
        dt: step (s).
        start_index: lane-0 waypoint of the ego's spawn.
        episode_id: the episode id the controller was reset with.
        poses: (T+1, 2, 3) ``[x, y, yaw]`` of ego (0) and opponent (1).
        speeds: (T+1, 2) m/s.
        obs: (T+1, B) the ego's observation (scan, m) in each state.
        obs_angles: (B,) the observation's beam angles relative to the ego's heading (rad).
        actions: (T, 2) the ego's commands ``[steer, speed]`` applied at step t.
        expert_in_control: (T,) bool, who drove step t (an expert controller: always True).
        d_wall: (T+1,) distance (m) from the ego's centre to the nearest wall point.
        d_opp: (T+1,) centre-to-centre distance (m) to the opponent.
        safety: (T,) σ of the transition t → t+1 (CBF condition, higher is safer).
        outcome: one of ``OUTCOMES``, or ``"running"`` if ``max_steps`` cut the recording short.
    """

    track_name: str
    dt: float
    start_index: int
    episode_id: int
    poses: np.ndarray
    speeds: np.ndarray
    obs: np.ndarray
    obs_angles: np.ndarray
    actions: np.ndarray
    expert_in_control: np.ndarray
    d_wall: np.ndarray
    d_opp: np.ndarray
    safety: np.ndarray
    outcome: str
    meta: dict = field(default_factory=dict)

    @property
    def num_steps(self) -> int:
        return int(self.actions.shape[0])

    @property
    def duration_s(self) -> float:
        return self.num_steps * self.dt


def record_rollout(controller, track, episode: int = 0, seed: int = 0,
                   params: ScenarioParams | None = None, start_index: int | None = None,
                   max_steps: int | None = None, expert_in_control: bool | None = None
                   ) -> Recording:
    """Run and record one episode with ``controller`` driving the ego.

    Args:
        controller: a scenario controller (``reset(episodes)``, ``__call__(scenario)``), e.g.
            :class:`~megadagger.scenarios.ExpertController`.
        track: the track.
        episode: index into the evaluation start list of ``seed`` (ignored for the start point
            when ``start_index`` is given).
        seed: evaluation seed (start list, episode id, LiDAR noise).
        params: scenario settings.
        start_index: lane-0 waypoint to spawn at, overriding the start list.
        max_steps: stop after this many steps even if the episode is running.
        expert_in_control: who drove, recorded per step; default: True when the controller is an
            expert (it has an ``expert`` attribute).
    """
    if episode < 0:
        raise ValueError(f"episode must be >= 0, got {episode}")
    sc = OvertakingScenario(track, 1, params, seed=seed)
    if start_index is None:
        start_index = int(start_points(track, episode + 1, seed)[episode])
    eid = int(episode_ids(episode + 1, seed)[episode])
    if expert_in_control is None:
        expert_in_control = hasattr(controller, "expert")
    sc.world.seed(seed)
    sc.reset(np.array([start_index]))
    controller.reset(np.array([eid]))
    limit = sc.params.max_steps if max_steps is None else min(int(max_steps), sc.params.max_steps)

    def snapshot() -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
        st = sc.world.state[0]
        dw, do = sc.distances()
        return st[:, [0, 1, 4]].copy(), st[:, 3].copy(), sc.observation()[0], float(dw[0]), float(do[0])

    poses, speeds, obs, d_wall, d_opp, actions, safety = [], [], [], [], [], [], []
    for lst, v in zip((poses, speeds, obs, d_wall, d_opp), snapshot(), strict=True):
        lst.append(v)
    for _ in range(limit):
        if sc.done[0]:
            break
        a = np.asarray(controller(sc), dtype=np.float64).reshape(1, 2)
        out = sc.step(a)
        actions.append(a[0].copy())
        safety.append(float(out.safety[0]))
        for lst, v in zip((poses, speeds, obs, d_wall, d_opp), snapshot(), strict=True):
            lst.append(v)
    outcome = OUTCOMES[int(sc.outcome[0])] if sc.done[0] else "running"
    t = len(actions)
    return Recording(
        track_name=track.name, dt=sc.params.dt, start_index=int(start_index), episode_id=eid,
        poses=np.array(poses), speeds=np.array(speeds), obs=np.array(obs),
        obs_angles=sc.params.obs_angles.copy(), actions=np.array(actions).reshape(t, 2),
        expert_in_control=np.full(t, bool(expert_in_control)), d_wall=np.array(d_wall),
        d_opp=np.array(d_opp), safety=np.array(safety), outcome=outcome,
        meta={"controller": getattr(controller, "name", type(controller).__name__),
              "progress_m": float(sc.ego_progress()[0])},
    )
