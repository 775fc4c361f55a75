"""The Gymnasium contract of F110Env / F110VectorEnv: observations inside observation_space
(steering at full lock included), unknown reset options refused, env_checker without warnings."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import megadagger.sim  # noqa: F401  (registers megadagger/F110-v0)
from megadagger.sim.env import F110Env, F110VectorEnv
from megadagger.sim.vehicle import VehicleParams


@pytest.fixture(scope="module")
def env():
    return F110Env("twin-straights", num_agents=2, beam_stride=10, seed=0)


def test_full_lock_steering_stays_inside_the_space(env):
    p = VehicleParams()
    space = env.observation_space
    # independent bound: the rate limit times one step past the angle limit
    assert space["steering"].high[0] == pytest.approx(0.4189 + 3.2 * 0.01)
    assert space["steering"].low[0] == pytest.approx(-0.4189 - 3.2 * 0.01)
    obs, _ = env.reset(seed=0)
    peak = 0.0
    for k in range(60):
        sign = 1.0 if (k // 20) % 2 == 0 else -1.0  # lock left, right, left: both limits
        obs, *_ = env.step(np.array([[10.0 * sign, 1.0], [-10.0 * sign, 1.0]]))
        assert space.contains(obs), {key: obs[key] for key in obs if not space[key].contains(obs[key])}
        peak = max(peak, float(np.abs(obs["steering"]).max()))
    assert peak > p.s_max  # the model does overshoot the limit: the old bound was wrong


def test_random_commands_keep_every_observation_inside(env):
    rng = np.random.default_rng(1)
    space = env.observation_space
    obs, _ = env.reset(seed=1)
    assert space.contains(obs)
    for _ in range(150):
        obs, _, term, _, _ = env.step(rng.uniform([-1.0, -6.0], [1.0, 25.0], (2, 2)))
        assert space.contains(obs)
        if term:
            obs, _ = env.reset()


@pytest.mark.parametrize("make", [
    lambda: F110Env("twin-straights", num_agents=1, beam_stride=30),
    lambda: F110VectorEnv("twin-straights", num_envs=2, num_agents=1, beam_stride=30),
])
def test_unknown_reset_options_are_errors(make):
    e = make()
    with pytest.raises(ValueError, match=r"unknown reset option\(s\) 'pose'; accepted: poses"):
        e.reset(options={"pose": np.zeros((1, 3))})
    e.reset(options={"poses": None})  # the known key (None: the default start line) is fine


def test_env_checker_passes_without_warnings():
    e = gym.make("megadagger/F110-v0", track="twin-straights", num_agents=2, beam_stride=10,
                 seed=0).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(e)
    msgs = [str(w.message) for w in caught]
    assert msgs == [], msgs


def test_space_bounds_cover_the_noise_and_stay_sampleable():
    noisy = F110Env("twin-straights", num_agents=1, beam_stride=30, noise_std=0.5)
    box = noisy.observation_space["scans"]
    assert box.low.min() == pytest.approx(-12.1 * 0.5) and box.high.max() == pytest.approx(30.0 + 12.1 * 0.5)
    s = noisy.observation_space.sample()
    assert all(np.isfinite(v).all() for v in s.values())
    assert not noisy.observation_space["poses"].contains(np.full((1, 3), np.nan))


def test_the_single_and_vector_envs_share_one_settings_object():
    """Both constructors read their common settings through one ``EnvSettings``: the same call
    gives equal settings (World keywords kept apart) and the same single-env spaces."""
    from megadagger.car import ObservationSpec
    from megadagger.sim.env import EnvSettings

    kw = dict(num_agents=1, beam_stride=30, dt=0.02, fov=4.0, noise_std=0.25)
    one = F110Env("twin-straights", **kw)
    vec = F110VectorEnv("twin-straights", num_envs=2, max_episode_steps=5, **kw)
    want = EnvSettings("twin-straights", 1, beam_stride=30, dt=0.02, fov=4.0,
                       world={"noise_std": 0.25})
    assert one.settings == vec.settings == want
    assert one.world.dt == vec.world.dt == 0.02 and vec.world.noise_std == 0.25
    assert one.observation_space == vec.single_observation_space
    assert one.observation_space["scans"].shape == (1, 36)  # 1080 beams, every 30th
    np.testing.assert_array_equal(  # the beams traced are the observation layout's
        one.world.angles, ObservationSpec(step=30, fov=4.0).angles())
    for make in (F110Env, lambda t, **k: F110VectorEnv(t, num_envs=2, **k)):
        with pytest.raises(ValueError, match=r"unknown F110 env keyword\(s\) \['beams'\]"):
            make("twin-straights", num_agents=1, beams=10)
