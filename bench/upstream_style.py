"""An in-run baseline with f1tenth_gym's structure, for the simulator benchmark.

f1tenth_gym itself cannot be installed here, so ``bench_sim.py`` measures this stand-in in the same
run: the same algorithms organised the way upstream organises them — a Python loop over car
objects per step, per-car numba calls for the dynamics (allocating ``np.array`` inputs as upstream
does), a per-car scan over a 2000-entry trig table, then per-car iTTC — so the ratio isolates what
the batched design buys. Its absolute speed is reported next to upstream's measured figure.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from megadagger.sim.collision import ittc_hits_wall, rectangles_overlap
from megadagger.sim.vehicle import (
    VehicleParams,
    integrate,
    speed_steer_controller,
)

_THETA_DIS = 2000


@nb.njit(cache=True)
def _trace(x, y, theta_index, sines, cosines, eps, ox, oy, oc, os_, height, width, res, dt, max_range):
    s = sines[theta_index]
    c = cosines[theta_index]

    def lookup(px, py):
        tx = px - ox
        ty = py - oy
        xr = tx * oc + ty * os_
        yr = -tx * os_ + ty * oc
        if xr < 0 or xr >= width * res or yr < 0 or yr >= height * res:
            return dt[-1, -1]
        return dt[int(yr / res), int(xr / res)]

    d = lookup(x, y)
    total = d
    while d > eps and total <= max_range:
        x += d * c
        y += d * s
        d = lookup(x, y)
        total += d
    return min(total, max_range)


@nb.njit(cache=True)
def _scan(pose, rng_noise, theta_dis, fov, num_beams, theta_index_increment, sines, cosines, eps,
          ox, oy, oc, os_, height, width, res, dt, max_range):
    scan = np.empty(num_beams)
    theta_index = theta_dis * (pose[2] - fov / 2.0) / (2.0 * np.pi)
    theta_index = np.fmod(theta_index, theta_dis)
    while theta_index < 0:
        theta_index += theta_dis
    for i in range(num_beams):
        scan[i] = _trace(pose[0], pose[1], int(theta_index), sines, cosines, eps, ox, oy, oc, os_,
                         height, width, res, dt, max_range)
        theta_index += theta_index_increment
        while theta_index >= theta_dis:
            theta_index -= theta_dis
    return scan + rng_noise


class _Car:
    def __init__(self, params: np.ndarray) -> None:
        self.p = params
        self.state = np.zeros(7)
        self.steer_buffer = np.empty(0)
        self.work = np.empty((5, 7))

    def update_pose(self, raw_steer: float, vel: float) -> None:
        if self.steer_buffer.shape[0] < 2:
            steer = 0.0
            self.steer_buffer = np.append(raw_steer, self.steer_buffer)
        else:
            steer = self.steer_buffer[-1]
            self.steer_buffer = self.steer_buffer[:-1]
            self.steer_buffer = np.append(raw_steer, self.steer_buffer)
        sv, accl = speed_steer_controller(vel, steer, self.state[3], self.state[2], self.p)
        integrate(self.state, sv, accl, self.p, 0.01, 0, self.work)


class UpstreamStyleSim:
    """A 2-car, 1080-beam simulator with upstream's per-car Python structure."""

    def __init__(self, occupancy_map, num_agents: int = 2, seed: int = 12345) -> None:
        self.map = occupancy_map
        self.cars = [_Car(VehicleParams().as_array()) for _ in range(num_agents)]
        self.rng = np.random.default_rng(seed)
        theta = np.linspace(0.0, 2 * np.pi, _THETA_DIS)
        self.sines, self.cosines = np.sin(theta), np.cos(theta)
        self.fov = 4.7
        self.num_beams = 1080
        self.increment = self.fov / (self.num_beams - 1) * _THETA_DIS / (2 * np.pi)
        self.angles = -self.fov / 2 + np.arange(self.num_beams) * self.fov / (self.num_beams - 1)
        self.cos_rel, self.sin_rel = np.cos(self.angles), np.sin(self.angles)

    def reset(self, poses: np.ndarray) -> None:
        for car, p in zip(self.cars, poses, strict=True):
            car.state[:] = 0.0
            car.state[[0, 1, 4]] = p
            car.steer_buffer = np.empty(0)

    def step(self, actions: np.ndarray) -> list[np.ndarray]:
        for car, a in zip(self.cars, actions, strict=True):
            car.update_pose(float(a[0]), float(a[1]))
        m = self.map
        ox, oy, oyaw = m.origin
        scans = []
        for car in self.cars:
            pose = car.state[[0, 1, 4]]
            noise = self.rng.normal(0.0, 0.01, self.num_beams)
            scans.append(_scan(pose, noise, _THETA_DIS, self.fov, self.num_beams, self.increment,
                               self.sines, self.cosines, 1e-4, ox, oy, math.cos(oyaw),
                               math.sin(oyaw), m.height, m.width, m.resolution, m.edt, 30.0))
        for i, ci in enumerate(self.cars):
            for cj in self.cars[i + 1:]:
                rectangles_overlap(ci.state[0], ci.state[1], ci.state[4], cj.state[0], cj.state[1],
                                   cj.state[4], 0.29, 0.155)
        for car, sc in zip(self.cars, scans, strict=True):
            if ittc_hits_wall(sc, self.cos_rel, self.sin_rel, car.state[3], 0.005):
                car.state[3:] = 0.0
        return scans
