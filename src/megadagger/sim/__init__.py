"""The F1TENTH-compatible simulator: vehicle dynamics, LiDAR, collisions, batched world, Gymnasium envs.

``megadagger/F110-v0`` is registered with Gymnasium on ``import megadagger``
(:mod:`megadagger.registration`).
"""

from megadagger.registration import ENV_ID
from megadagger.sim import lidar
from megadagger.sim.env import F110Env, F110VectorEnv
from megadagger.sim.vehicle import VehicleParams, simulate_open_loop
from megadagger.sim.world import World, WorldStep

__all__ = ["ENV_ID", "F110Env", "F110VectorEnv", "VehicleParams", "World", "WorldStep", "lidar", "simulate_open_loop"]
