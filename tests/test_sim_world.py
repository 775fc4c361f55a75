"""The batched world and the Gymnasium environments."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import megadagger.sim  # noqa: F401  (registers the env)
from megadagger.sim import F110Env, World, simulate_open_loop
from megadagger.sim.lidar import beam_angles
from megadagger.tracks import OccupancyMap


def _room(size: int = 200, res: float = 0.05) -> OccupancyMap:
    occ = np.zeros((size, size), dtype=bool)
    occ[:3, :] = occ[-3:, :] = occ[:, :3] = occ[:, -3:] = True
    return OccupancyMap(occ, res, (0.0, 0.0, 0.0))


ROOM = _room()  # 10 m x 10 m, walls 3 cells thick
POSES = np.array([[2.0, 5.0, 0.0], [2.0, 7.0, 0.0]])


def test_world_dynamics_equal_open_loop_simulation() -> None:
    cmds = np.column_stack([0.2 * np.sin(np.linspace(0, 3, 150)), np.linspace(1, 4, 150)])
    w = World(ROOM, 1, 1, noise_std=0.0, angles=np.zeros(1))
    w.reset(np.array([[2.0, 5.0, 0.3]]))
    states = []
    for c in cmds:
        w.step(c[None, None, :])
        states.append(w.state[0, 0].copy())
    expected = simulate_open_loop(cmds, pose=(2.0, 5.0, 0.3))
    assert np.allclose(np.array(states), expected, atol=1e-12)


@pytest.mark.parametrize("parallel", [False, True])
def test_batched_envs_equal_single_envs(parallel: bool) -> None:
    rng = np.random.default_rng(0)
    n = 9
    poses = np.stack([POSES + [rng.uniform(0, 1), rng.uniform(-0.5, 0.5), 0.0] for _ in range(n)])
    acts = rng.uniform([-0.4, 0.0], [0.4, 3.0], size=(60, n, 2, 2))
    batch = World(ROOM, n, 2, noise_std=0.0, parallel=parallel, angles=beam_angles(108))
    batch.reset(poses)
    singles = [World(ROOM, 1, 2, noise_std=0.0, angles=beam_angles(108)) for _ in range(n)]
    for i, s in enumerate(singles):
        s.reset(poses[i])
    for t in range(60):
        out = batch.step(acts[t])
        for i, s in enumerate(singles):
            o = s.step(acts[t, i])
            assert np.array_equal(out.scans[i], o.scans[0])
            assert np.array_equal(batch.state[i], s.state[0])


def test_wall_collision_is_flagged_and_stops_the_car() -> None:
    # straight at the right-hand wall at yaw 0.2 rad (steer 0: the yaw stays 0.2 exactly)
    yaw0 = 0.2
    w = World(ROOM, 1, 1, noise_std=0.0, angles=np.zeros(1))
    w.reset(np.array([[8.0, 5.0, yaw0]]))
    hit_step = None
    for t in range(300):
        out = w.step(np.array([[[0.0, 3.0]]]))
        if out.wall[0, 0]:
            hit_step = t
            break
    assert hit_step is not None
    x = w.state[0, 0, 0]
    # inner face of the right wall at 10 - 3 cells = 9.85 m; the car's farthest point in +x is
    # x + 0.29 cos(0.2) + 0.155 sin(0.2); it has crossed the face by less than one step (3 cm)
    reach = 0.29 * np.cos(yaw0) + 0.155 * np.sin(yaw0)
    assert 9.85 - reach < x < 9.85 - reach + 0.03
    assert w.state[0, 0, 3] == 0.0 and w.state[0, 0, 5] == 0.0 and w.state[0, 0, 6] == 0.0
    assert w.state[0, 0, 4] == yaw0  # the yaw is kept (upstream zeroes it)


def test_car_car_collision_flags_both() -> None:
    w = World(ROOM, 1, 2, noise_std=0.0, angles=np.zeros(1))
    w.reset(np.array([[5.0, 5.0, 0.0], [5.5, 5.0, 0.0]]))
    assert w.last.car[0].tolist() == [True, True]
    w.reset(np.array([[5.0, 5.0, 0.0], [5.7, 5.0, 0.0]]))
    assert w.last.car[0].tolist() == [False, False]


def test_scans_see_the_other_car() -> None:
    w = World(ROOM, 1, 2, noise_std=0.0, angles=np.array([0.0]))
    w.reset(np.array([[3.0, 5.0, 0.0], [5.0, 5.0, 0.0]]))
    assert w.last.scans[0, 0, 0] == pytest.approx(2.0 - 0.29, abs=1e-9)
    # the car behind is seen by the car ahead looking backwards? no: beam 0 looks forward
    assert w.last.scans[0, 1, 0] == pytest.approx(9.85 - 5.0, abs=0.05)


def test_only_scanned_agents_pay_for_rays() -> None:
    w = World(ROOM, 2, 2, angles=beam_angles()[::10], scanned_agents=[0])
    out = w.reset(np.stack([POSES, POSES]))
    assert out.scans.shape == (2, 1, 108)


def test_noise_streams_are_seeded_per_env_and_car() -> None:
    def run(seed: int) -> np.ndarray:
        w = World(ROOM, 2, 2, seed=seed)
        w.reset(np.stack([POSES, POSES]))
        return w.step(np.zeros((2, 2, 2))).scans.copy()

    a, b, c = run(1), run(1), run(2)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    # same pose in env 0 and env 1: the noise differs between envs and between cars
    assert not np.allclose(a[0, 0], a[1, 0])
    assert not np.allclose(a[0, 0] - a[0, 0].mean(), a[0, 1] - a[0, 1].mean())


def test_nan_action_raises_and_steps_nothing() -> None:
    w = World(ROOM, 2, 2, noise_std=0.0)
    w.reset(np.stack([POSES, POSES]))
    before = w.state.copy()
    act = np.zeros((2, 2, 2))
    act[1, 0, 1] = np.nan
    with pytest.raises(ValueError, match=r"actions\[1, 0\]"):
        w.step(act)
    assert np.array_equal(before, w.state)
    with pytest.raises(ValueError, match="shape"):
        w.step(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="finite"):
        w.reset(np.array([[np.inf, 0, 0], [1, 1, 0]]))


def test_reset_selected_envs_only() -> None:
    w = World(ROOM, 3, 2, noise_std=0.0)
    w.reset(np.stack([POSES] * 3))
    w.step(np.tile([0.0, 2.0], (3, 2, 1)))
    moved = w.state.copy()
    w.reset(POSES, envs=np.array([1]))
    assert np.array_equal(w.state[0], moved[0]) and np.array_equal(w.state[2], moved[2])
    assert w.state[1, 0, 3] == 0.0 and w.state[1, 0, 0] == 2.0


def test_ittc_model_needs_every_car_scanned() -> None:
    with pytest.raises(ValueError, match="ittc"):
        World(ROOM, 1, 2, collision_model="ittc", scanned_agents=[0])
    w = World(ROOM, 1, 1, collision_model="ittc", noise_std=0.0)
    w.reset(np.array([[8.0, 5.0, 0.0]]))
    hits = [w.step(np.array([[[0.0, 3.0]]])).wall[0, 0] for _ in range(200)]
    assert any(hits)


def test_gym_env_api_and_registration() -> None:
    env = gym.make("megadagger/F110-v0", track=ROOM, num_agents=2, seed=3)
    obs, info = env.reset(seed=3, options={"poses": POSES})
    assert obs["scans"].shape == (2, 1080) and obs["poses"].shape == (2, 3)
    assert obs["collisions"].dtype == np.int8
    obs, reward, terminated, truncated, info = env.step(np.array([[0.0, 1.0], [0.0, 1.0]]))
    assert reward == pytest.approx(0.01) and not terminated and not truncated
    assert obs["velocities"][0] > 0
    assert set(info) >= {"wall_collisions", "car_collisions"}
    env.close()


def test_gym_env_passes_the_gymnasium_checker() -> None:
    from gymnasium.utils.env_checker import check_env

    check_env(F110Env(ROOM, num_agents=2, num_beams=108, seed=0), skip_render_check=True)


def test_bare_env_id_makes_the_default_track_and_passes_the_checker() -> None:
    from gymnasium.utils.env_checker import check_env

    from megadagger.tracks import DEFAULT_TRACK

    env = gym.make("megadagger/F110-v0")
    assert env.unwrapped.track.name == DEFAULT_TRACK
    obs, _ = env.reset(seed=0)
    assert obs["scans"].shape == (2, 1080)
    check_env(env.unwrapped, skip_render_check=True)
    vec = gym.make_vec("megadagger/F110-v0", num_envs=2, vectorization_mode="vector_entry_point")
    assert vec.reset(seed=0)[0]["scans"].shape == (2, 2, 1080)


@pytest.mark.parametrize("kwargs, match", [
    ({"trak": "twin-straights"}, r"unknown F110 env keyword\(s\) \['trak'\]"),
    ({"beam_stride": -10}, "beam_stride must be a whole number >= 1"),
    ({"beam_stride": 0}, "beam_stride must be a whole number >= 1"),
    ({"num_beams": 0}, "num_beams must be a whole number >= 1"),
])
def test_env_constructors_name_a_bad_keyword(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        gym.make("megadagger/F110-v0", **kwargs)
    with pytest.raises(ValueError, match=match):
        gym.make_vec("megadagger/F110-v0", num_envs=2, vectorization_mode="vector_entry_point", **kwargs)


def test_terminate_on_rules() -> None:
    env = F110Env(ROOM, num_agents=2, num_beams=8, terminate_on="never")
    env.reset(options={"poses": np.array([[5.0, 5.0, 0.0], [5.3, 5.0, 0.0]])})
    assert env.step(np.zeros((2, 2)))[2] is False
    env2 = F110Env(ROOM, num_agents=2, num_beams=8, terminate_on=lambda o: o["poses"][0, 0] > 2.05)
    env2.reset(options={"poses": POSES})
    done = [env2.step(np.array([[0.0, 2.0], [0.0, 0.0]]))[2] for _ in range(40)]
    assert done[-1] and not done[0]
    with pytest.raises(ValueError, match="terminate_on"):
        F110Env(ROOM, terminate_on="sometimes")


def test_vector_env_steps_and_autoresets() -> None:
    venv = gym.make_vec("megadagger/F110-v0", num_envs=3, vectorization_mode="vector_entry_point",
                        track=ROOM, num_agents=1, num_beams=108, scanned_agents=[0])
    poses = np.array([[[9.0, 5.0, 0.0]], [[5.0, 5.0, 0.0]], [[5.0, 3.0, 0.0]]])
    obs, _ = venv.reset(options={"poses": poses})
    assert obs["scans"].shape == (3, 1, 108)
    act = np.tile([0.0, 3.0], (3, 1, 1))
    terminated_at = None
    for t in range(100):
        obs, rew, term, trunc, info = venv.step(act)
        if term[0]:
            terminated_at = t
            break
    assert terminated_at is not None and not term[1:].any()
    obs, rew, term, trunc, info = venv.step(act)  # env 0 is reset on this step
    assert np.allclose(obs["poses"][0, 0], [9.0, 5.0, 0.0]) and rew[0] == 0.0
    venv.close()


def test_import_megadagger_registers_the_env_without_loading_the_simulator():
    # a fresh interpreter: `import megadagger` alone must make gymnasium.make work, and must not
    # import the simulator (string entry points)
    import subprocess
    import sys

    code = ("import sys, gymnasium as gym, megadagger\n"
            "spec = gym.spec('megadagger/F110-v0')\n"
            "assert 'megadagger.sim' not in sys.modules\n"
            "print(spec.entry_point, spec.vector_entry_point)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["megadagger.sim.env:F110Env", "megadagger.sim.env:F110VectorEnv"]
    import gymnasium as gym

    import megadagger  # noqa: F401

    env = gym.make("megadagger/F110-v0", track="twin-straights", num_agents=1)
    assert type(env.unwrapped).__name__ == "F110Env"
    env.close()


def test_stepping_before_reset_is_refused_in_both_envs() -> None:
    from megadagger.sim import F110VectorEnv

    env = F110Env(ROOM, num_agents=2)
    with pytest.raises(RuntimeError, match=r"F110Env.step\(\) before reset\(\)"):
        env.step(np.zeros((2, 2)))
    vec = F110VectorEnv(ROOM, num_envs=2, num_agents=2)
    with pytest.raises(RuntimeError, match=r"F110VectorEnv.step\(\) before reset\(\)"):
        vec.step(np.zeros((2, 2, 2)))
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 2, 2\)"):
        vec.step(np.zeros((3, 2)))
    assert vec.step(np.zeros((2, 2, 2)))[0]["scans"].shape == (2, 2, 1080)
