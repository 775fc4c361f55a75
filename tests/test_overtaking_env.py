"""megadagger/Overtaking-v0 (scenarios.gym_env) and the bare megadagger/F110-v0: env checkers,
reward and episode end on hand-made drives, seeds, the expert in info, the vector env."""

from __future__ import annotations

import importlib.util
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import megadagger  # noqa: F401  (registers the envs)
from megadagger.car import CAR_LENGTH
from megadagger.scenarios.gym_env import OvertakingEnv, OvertakingVectorEnv
from megadagger.scenarios.task import RacingTask
from megadagger.tracks import progress

ID = "megadagger/Overtaking-v0"
STRAIGHT = 85  # lane-0 waypoint of twin-straights (the default track) at the start of a straight
NORMALIZE_HINT = "symmetric and normalized"


def _check_quietly(env) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    return [str(w.message) for w in caught]


@pytest.fixture(scope="module")
def env() -> OvertakingEnv:
    return gym.make(ID).unwrapped


def test_both_envs_make_without_arguments_and_pass_gymnasium_check_env():
    assert _check_quietly(gym.make("megadagger/F110-v0").unwrapped) == []
    e = gym.make(ID)
    assert e.unwrapped.track.name == "twin-straights"  # the default built-in track
    assert e.observation_space.shape == (108,) and e.observation_space.dtype == np.float32
    np.testing.assert_allclose(e.action_space.low, [-0.4189, -5.0], rtol=1e-6)
    np.testing.assert_allclose(e.action_space.high, [0.4189, 20.0], rtol=1e-6)
    msgs = _check_quietly(e.unwrapped)
    # the action is in the car's units, so Gymnasium only recommends a normalised box
    # (gymnasium.wrappers.RescaleAction gives one; the SB3 test below checks that route)
    assert len(msgs) == 1 and NORMALIZE_HINT in msgs[0], msgs


def test_stable_baselines3_check_env():
    if importlib.util.find_spec("stable_baselines3") is None:
        pytest.skip("stable-baselines3 is not installed (pip install 'megadagger[rl]')")
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    for env_id in ("megadagger/F110-v0", ID):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # its recommendations (flat, normalised spaces)
            sb3_check_env(gym.make(env_id).unwrapped, warn=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(gym.wrappers.RescaleAction(OvertakingEnv(), np.float32(-1), np.float32(1)),
                      warn=True)
    assert [str(w.message) for w in caught] == []


def test_track_keyword_scenario_fields_and_unknown_keywords():
    e = gym.make(ID, track="hairpin-loop", time_limit=0.2).unwrapped
    assert e.track.name == "hairpin-loop" and e.params.max_steps == 20
    with pytest.raises(ValueError, match=r"unknown Overtaking env keyword\(s\) \['trak'\]"):
        gym.make(ID, trak="hairpin-loop")
    with pytest.raises(ValueError, match=r"unknown Overtaking vector env keyword\(s\) \['num_agents'\]"):
        gym.make_vec(ID, num_envs=2, num_agents=3)
    with pytest.raises(ValueError, match=r"expert must be None or an index in \[0, 5\), got 5"):
        gym.make(ID, expert=5)


def test_reward_is_the_along_track_advance(env):
    """On a straight, driving forward earns about the distance driven; reversing loses it."""
    for speed, sign in ((3.0, 1.0), (-2.0, -1.0)):
        obs, info = env.reset(seed=0, options={"start_index": STRAIGHT})
        xy0 = env.scenario.world.state[0, 0, :2].copy()
        rewards = []
        for _ in range(60):
            obs, r, term, trunc, info = env.step(np.array([0.0, speed]))
            rewards.append(r)
            assert not term and not trunc and info["outcome"] is None
            assert r == pytest.approx(info["progress_m"])
        driven = float(np.hypot(*(env.scenario.world.state[0, 0, :2] - xy0)))
        assert driven > 0.5
        assert sign * sum(rewards) == pytest.approx(driven, rel=0.02)
        assert all(sign * r >= 0 for r in rewards[5:])


def test_a_wall_crash_is_penalised_once_and_terminates(env):
    env.reset(seed=0, options={"start_index": STRAIGHT})
    total, n = 0.0, 0
    while True:
        obs, r, term, trunc, info = env.step(np.array([0.4189, 3.0]))  # full left into the wall
        total, n = total + r, n + 1
        if term or trunc:
            break
    assert term and not trunc and info["outcome"] == "collision_wall"
    assert r == pytest.approx(info["progress_m"] - 10.0)
    assert total == pytest.approx(env.scenario.ego_progress()[0] - 10.0)
    assert info["sigma"] < 0  # the CBF score of the crashing transition
    assert n < 100  # a car at full lock meets the wall within a second
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step(np.array([0.0, 1.0]))


def test_the_expert_overtakes_and_the_overtake_terminates_with_its_bonus(env):
    obs, info = env.reset(seed=3)
    total = 0.0
    while True:
        obs, r, term, trunc, info = env.step(info["expert_action"])
        total += r
        if term or trunc:
            break
    assert term and not trunc and info["outcome"] == "overtake"
    assert r == pytest.approx(info["progress_m"] + 10.0)
    # independent check: the ego leads the opponent by a car length along the centerline
    st = env.scenario.world.state[0]
    s, _ = env.track.frenet(st[:, :2])
    assert progress(np.array([s[1]]), np.array([s[0]]), env.track.length)[0] >= CAR_LENGTH
    assert total == pytest.approx(env.scenario.ego_progress()[0] + 10.0)


def test_the_time_limit_truncates():
    e = gym.make(ID, time_limit=0.5).unwrapped
    e.reset(seed=1)
    for t in range(50):
        obs, r, term, trunc, info = e.step(np.array([0.0, 0.0]))  # stand still
        assert term is False and trunc is (t == 49)
    assert info["outcome"] == "timeout" and abs(r) < 1e-3


def test_same_seed_same_episode_and_bad_input(env):
    other = OvertakingEnv()
    runs = []
    for e in (env, other, env):
        obs, info = e.reset(seed=7)
        trace = [obs, info["start_index"]]
        for t in range(40):
            obs, r, *_ , info = e.step(np.array([0.1 * np.sin(t), 4.0]))
            trace += [obs, r, info["sigma"], info["expert_action"]]
        runs.append(trace)
        e.reset(seed=8)  # a different episode in between must not leak into the next
    for a, b in zip(runs[0], runs[1], strict=True):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(runs[0], runs[2], strict=True):
        np.testing.assert_array_equal(a, b)
    assert env.reset(seed=8)[1]["start_index"] != runs[0][1]
    with pytest.raises(ValueError, match=r"unknown reset option\(s\) 'start'"):
        env.reset(options={"start": 3})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="not finite"):
        env.step(np.array([np.nan, 1.0]))


@pytest.mark.parametrize("expert", [0, 2])
def test_info_expert_action_is_the_racing_tasks_expert_command(expert):
    """The env's episode e with expert k is RacingTask's: same observations, and the expert's
    command in info equals RacingTask.expert_action() along a trajectory the expert does not drive."""
    e = gym.make(ID, p_undesired=0.5, expert=expert).unwrapped
    task = RacingTask(e.track, p_undesired=0.5)
    undesired = []
    for seed in (0, 1, 2, 3):
        obs, info = e.reset(seed=seed)
        np.testing.assert_array_equal(obs, task.reset(seed, expert).astype(np.float32))
        assert info["undesired"] == task.undesired
        undesired.append(task.undesired)
        for t in range(250):
            np.testing.assert_array_equal(info["expert_action"], task.expert_action())
            action = task.expert_action() + np.array([0.05 * np.sin(0.1 * t), -0.5])  # not the expert's
            obs, r, term, trunc, info = e.step(action)
            res = task.step(np.clip(action, e.action_space.low, e.action_space.high), False)
            np.testing.assert_array_equal(obs, res.obs.astype(np.float32))
            assert info["sigma"] == res.safety
            if term or trunc:
                assert res.done and info["outcome"] == res.outcome
                break
    assert any(undesired)  # P(U) = 0.5: some of these episodes are the expert's undesired ones


def test_vector_env_is_the_single_env_batched_with_next_step_autoreset():
    n, seed = 3, 10
    vec = gym.make_vec(ID, num_envs=n)
    assert isinstance(vec, OvertakingVectorEnv)
    singles = [OvertakingEnv() for _ in range(n)]
    obs, info = vec.reset(seed=seed)
    s_info = []
    for i, s in enumerate(singles):
        o, inf = s.reset(seed=seed + i)
        np.testing.assert_array_equal(obs[i], o)
        s_info.append(inf)
    assert list(info["episode_id"]) == [seed + i for i in range(n)]
    fresh = np.zeros(n, bool)
    resets = 0
    for _ in range(400):
        obs, rew, term, trunc, info = vec.step(info["expert_action"])
        for i, s in enumerate(singles):
            if fresh[i]:  # ended at the last step: reset now, action ignored
                assert rew[i] == 0.0 and not term[i] and not trunc[i] and np.isnan(info["sigma"][i])
                o, s_info[i] = s.reset(seed=int(info["episode_id"][i]))
                resets += 1
            else:
                o, r, te, tr, s_info[i] = s.step(s_info[i]["expert_action"])
                assert (rew[i], term[i], trunc[i]) == (r, te, tr)
                assert info["outcome"][i] == s_info[i]["outcome"]
            np.testing.assert_array_equal(obs[i], o)
            np.testing.assert_array_equal(info["expert_action"][i], s_info[i]["expert_action"])
        fresh = term | trunc
    assert resets >= n  # every env finished an episode and started the next



def test_without_end_on_overtake_the_bonus_is_paid_once_and_the_episode_goes_on():
    e = gym.make(ID, end_on_overtake=False).unwrapped
    obs, info = e.reset(seed=3)  # the episode the expert overtakes in (test above)
    bonus_steps = []
    for t in range(400):
        obs, r, term, trunc, info = e.step(info["expert_action"])
        if r - info["progress_m"] == pytest.approx(10.0):
            bonus_steps.append(t)
        else:
            assert r == pytest.approx(info["progress_m"])
        if term or trunc:
            break
    assert len(bonus_steps) == 1 and e.scenario.overtake_step[0] == bonus_steps[0] + 1
    assert t > bonus_steps[0]  # the overtake did not end the episode


def _example():
    import importlib.util as iu
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "ppo_finetune.py"
    spec = iu.spec_from_file_location("ppo_finetune", path)
    mod = iu.module_from_spec(spec)
    sys.modules["ppo_finetune"] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def test_ppo_example_starts_from_the_novice_and_keeps_it_while_the_critic_warms_up():
    if importlib.util.find_spec("stable_baselines3") is None:
        pytest.skip("stable-baselines3 is not installed (pip install 'megadagger[rl]')")
    import torch

    from megadagger.il import MLPPolicy

    ex = _example()
    torch.manual_seed(0)
    novice = MLPPolicy(108, 2, (16, 16), "scale", ex.OBS_SCALE)
    with torch.no_grad():
        novice.layers[-1].bias.copy_(torch.tensor([0.05, 4.0]))  # a command inside the box
    env = ex.make_env(OvertakingEnv().track)
    model = ex.ppo_from_novice(novice, env, ex.Settings(hidden=(16, 16), n_steps=64, batch_size=32,
                                                        n_epochs=1))
    obs = np.stack([env.reset(seed=k)[0] for k in range(4)])
    raw = obs / ex.OBS_SCALE
    mean, _ = model.predict(obs, deterministic=True)
    want = np.clip(novice.predict(raw), env.action_space.low, env.action_space.high)
    np.testing.assert_allclose(mean, want, atol=1e-5)
    np.testing.assert_allclose(np.exp(model.policy.log_std.detach().numpy()), ex.INIT_STD, rtol=1e-6)
    for p in ex.actor_parameters(model):
        p.requires_grad_(False)
    model.learn(total_timesteps=64)
    back = ex.novice_from_ppo(model, novice)  # still the novice after the critic-only phase
    np.testing.assert_allclose(back.predict(raw), novice.predict(raw), atol=1e-6)
    assert back.card()["observation"] == novice.card()["observation"]


def test_paired_changes_count_each_direction():
    from types import SimpleNamespace

    ex = _example()
    before = SimpleNamespace(outcomes=np.array(["overtake", "overtake", "timeout", "collision_wall"]))
    after = SimpleNamespace(outcomes=np.array(["overtake", "timeout", "overtake", "overtake"]))
    assert ex.paired_changes(before, after) == {"lost": 1, "gained": 2}


def test_reset_options_choose_the_start_the_opponent_speed_and_the_expert():
    e = OvertakingEnv(p_undesired=0.5)
    ref = OvertakingEnv(p_undesired=0.5, expert=1)
    obs, info = e.reset(seed=4, options={"expert": 1, "start_index": 12, "opponent_speed_scale": 0.0})
    _, ref_info = ref.reset(seed=4, options={"start_index": 12})
    assert info["expert"] == 1 and info["start_index"] == 12
    np.testing.assert_array_equal(info["expert_action"], ref_info["expert_action"])
    opp0 = e.scenario.world.state[0, 1, :2].copy()
    for _ in range(50):
        *_, info = e.step(np.array([0.0, 0.0]))
    np.testing.assert_allclose(e.scenario.world.state[0, 1, :2], opp0, atol=1e-9)  # scale 0: parked
    assert e.reset(seed=5)[1]["expert"] == 1  # the choice stays for later episodes
    with pytest.raises(ValueError, match=r"start_index'\] must be a lane-0 waypoint index in \[0, 789\)"):
        e.reset(seed=5, options={"start_index": 789})
    with pytest.raises(ValueError, match=r"expert must be None or an index in \[0, 5\), got 7"):
        e.reset(seed=5, options={"expert": 7})
