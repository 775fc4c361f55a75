"""Gymnasium registration of the project's environments (imports nothing but Gymnasium).

* ``megadagger/F110-v0``: the simulator, A cars, actions for every car (``megadagger.sim.env``);
* ``megadagger/Overtaking-v0``: the overtaking scenario as a single-agent task, the ego's
  action, a reward, the opponent driven by its planner (``megadagger.scenarios.gym_env``).

Called on ``import megadagger``, so after that import ``gymnasium.make("megadagger/F110-v0")``
works; ``gymnasium.make("megadagger:megadagger/F110-v0")`` imports the package itself. The entry
points are strings: the simulator is imported only when an env is made.
"""

from __future__ import annotations

__all__ = ["ENV_ID", "OVERTAKING_ENV_ID", "register_envs"]

ENV_ID = "megadagger/F110-v0"
OVERTAKING_ENV_ID = "megadagger/Overtaking-v0"


def register_envs() -> None:
    """Register ``megadagger/F110-v0`` and ``megadagger/Overtaking-v0`` (single env and vector
    env each) once."""
    import gymnasium as gym

    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="megadagger.sim.env:F110Env",
            vector_entry_point="megadagger.sim.env:F110VectorEnv",
        )
    if OVERTAKING_ENV_ID not in gym.registry:
        gym.register(
            id=OVERTAKING_ENV_ID,
            entry_point="megadagger.scenarios.gym_env:OvertakingEnv",
            vector_entry_point="megadagger.scenarios.gym_env:OvertakingVectorEnv",
        )
