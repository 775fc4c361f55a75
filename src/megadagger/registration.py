"""Gymnasium registration of the simulator's environments (imports nothing but Gymnasium).

Called on ``import megadagger``, so after that import ``gymnasium.make("megadagger/F110-v0")``
works; ``gymnasium.make("megadagger:megadagger/F110-v0")`` imports the package itself. The entry
points are strings: the simulator is imported only when an env is made.
"""

from __future__ import annotations

__all__ = ["ENV_ID", "register_envs"]

ENV_ID = "megadagger/F110-v0"


def register_envs() -> None:
    """Register ``megadagger/F110-v0`` (single env and vector env) once."""
    import gymnasium as gym

    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="megadagger.sim.env:F110Env",
            vector_entry_point="megadagger.sim.env:F110VectorEnv",
        )
