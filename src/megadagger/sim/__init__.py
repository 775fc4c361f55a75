"""The F1TENTH-compatible simulator: vehicle dynamics, LiDAR, collisions, batched world, Gymnasium envs.

Importing this package registers ``megadagger/F110-v0`` with Gymnasium.
"""

import gymnasium as gym

from megadagger.sim import lidar
from megadagger.sim.env import F110Env, F110VectorEnv
from megadagger.sim.vehicle import VehicleParams, simulate_open_loop
from megadagger.sim.world import World, WorldStep

__all__ = ["F110Env", "F110VectorEnv", "VehicleParams", "World", "WorldStep", "lidar", "simulate_open_loop"]

ENV_ID = "megadagger/F110-v0"

if ENV_ID not in gym.registry:
    gym.register(
        id=ENV_ID,
        entry_point="megadagger.sim.env:F110Env",
        vector_entry_point="megadagger.sim.env:F110VectorEnv",
    )
