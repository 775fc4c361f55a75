"""GymnasiumTask (any Gymnasium env + callable experts as an InteractiveTask) and the small
Pendulum example (examples/classic_control.py) that trains on it.

Expectations come from running the Gymnasium env directly with the same seed and actions, from a
hand-made integrator env whose every step is known, and from the example's own definitions
(the barrier, the reckless expert's bad region), never from the adapter's output.
"""

from __future__ import annotations

import importlib.util
import sys
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from megadagger.il import (
    METHODS,
    AlwaysExpert,
    GymnasiumTask,
    GymTaskError,
    InteractiveTask,
    collect_rollout,
    run_training,
)
from megadagger.il.dataset import Status
from megadagger.il.ensemble import EnsemblePolicy
from megadagger.il.policy import MLPPolicy

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "classic_control.py"


# ------------------------------------------------------------------ a tiny env with known steps
class Integrator(gym.Env):
    """x_{t+1} = x_t + a_t; a in [-1, 1]; terminated when x >= 2; x_0 ~ U(0, 0.5) from the seed.

    Reward -|x_{t+1} - 1|; info {"x": x_{t+1}}. No time limit of its own.
    """

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.x = 0.0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(0.0, 0.5))
        return np.array([self.x], np.float32), {}

    def step(self, action):
        self.x += float(np.asarray(action).reshape(()))
        return (np.array([self.x], np.float32), -abs(self.x - 1.0), self.x >= 2.0, False,
                {"x": self.x})


class Recorder:
    """Expert a = k * x (a scalar), recording every observation it is shown and its resets."""

    def __init__(self, k: float = 0.5) -> None:
        self.k, self.seen, self.resets = k, [], []

    def reset(self, seed: int) -> None:
        self.resets.append(seed)
        self.seen = []

    def __call__(self, obs):
        self.seen.append(float(obs[0]))
        return self.k * float(obs[0])


# ------------------------------------------------------------------ contract with Gymnasium
def test_pendulum_steps_equal_the_env_run_directly_with_the_same_seed_and_actions() -> None:
    task = GymnasiumTask("Pendulum-v1", [lambda o: np.zeros(1)])
    assert isinstance(task, InteractiveTask)
    assert (task.obs_dim, task.act_dim, task.num_experts) == (3, 1, 1)
    ref = gym.make("Pendulum-v1")
    acts = np.random.default_rng(7).uniform(-3.0, 3.0, 200)  # some outside [-2, 2]
    for seed in (0, 123):
        o_ref, _ = ref.reset(seed=seed)
        o = task.reset(seed, 0)
        np.testing.assert_array_equal(o, o_ref)
        for t, a in enumerate(acts):  # noqa: B007  (t is checked after the loop)
            r = task.step(np.array([a]), False)
            o_ref, rew, term, trunc, _ = ref.step(np.array([np.clip(a, -2.0, 2.0)], np.float32))
            np.testing.assert_array_equal(r.obs, o_ref)
            assert r.progress == pytest.approx(rew) and r.info["reward"] == pytest.approx(rew)
            assert r.done == (term or trunc)
            if r.done:
                break
        # Pendulum never terminates; Gymnasium's TimeLimit truncates after 200 steps
        assert t == 199 and r.outcome == "truncated" and r.info["truncated"]
        assert np.isnan(r.safety)  # no safety function: no score, the filter never fires


def test_same_seed_same_episode_other_seed_other_episode() -> None:
    task = GymnasiumTask("Pendulum-v1", [lambda o: -o[2:3]])

    def episode(seed: int) -> np.ndarray:
        obs = [task.reset(seed, 0)]
        for _ in range(20):
            obs.append(task.step(task.expert_action(), True).obs)
        return np.array(obs)

    np.testing.assert_array_equal(episode(5), episode(5))
    assert not np.array_equal(episode(5), episode(6))


def test_label_is_the_clipped_expert_command_and_the_novice_action_is_clipped() -> None:
    # expert a = 3 x: with x0 in [0, 0.5] the first command is up to 1.5, clipped to 1
    task = GymnasiumTask(Integrator, [lambda o: 3.0 * o])
    ro = collect_rollout(task, None, 0, AlwaysExpert(), seed=3, rng=np.random.default_rng(0),
                         max_steps=10)
    x0 = Integrator().reset(seed=3)[0][0]
    # by hand: x1 = x0 + min(1, 3 x0), then +1 per step (3x > 1) until x >= 2
    xs = [x0]
    while xs[-1] < 2.0:
        xs.append(xs[-1] + min(1.0, 3.0 * xs[-1]))
    np.testing.assert_allclose(ro.obs[:, 0], xs[:-1], rtol=1e-6)
    np.testing.assert_allclose(ro.action[:, 0], np.minimum(1.0, 3.0 * np.array(xs[:-1])),
                               rtol=1e-6)
    assert ro.meta["outcome"] == "terminated" and len(ro) == len(xs) - 1
    # a novice command of -5 is applied as -1
    task.reset(3, 0)
    r = task.step(np.array([-5.0]), False)
    assert r.obs[0] == pytest.approx(x0 - 1.0) and r.info["x"] == pytest.approx(x0 - 1.0)


def test_expert_sees_every_observation_once_in_order_whether_asked_or_not() -> None:
    rec = Recorder()
    task = GymnasiumTask(Integrator, [rec])
    o = task.reset(11, 0)
    shown = [float(o[0])]
    a1 = task.expert_action()
    a2 = task.expert_action()  # asked twice: no second call
    np.testing.assert_array_equal(a1, a2)
    r = task.step(np.array([0.1]), False)
    shown.append(float(r.obs[0]))
    r = task.step(np.array([0.1]), False)  # never asked on this observation: still shown
    shown.append(float(r.obs[0]))
    task.expert_action()
    assert rec.seen == pytest.approx(shown)
    # reset(seed) of the expert: a function of (episode seed, expert), not of history
    task.reset(11, 0)
    task.reset(12, 0)
    task.reset(11, 0)
    assert rec.resets[0] == rec.resets[1] == rec.resets[3] != rec.resets[2]


def test_barrier_gives_the_cbf_condition_and_progress_fn_overrides_the_reward() -> None:
    task = GymnasiumTask(Integrator, [lambda o: np.ones(1)], barrier_fn=lambda o: 1.5 - o[0],
                         gamma=0.25, progress_fn=lambda o, info: 10 * info["x"])
    x0 = float(task.reset(2, 0)[0])
    r = task.step(np.array([0.5]), True)
    # sigma = h(x1) - (1 - gamma) h(x0) with h = 1.5 - x
    assert r.safety == pytest.approx((1.5 - (x0 + 0.5)) - 0.75 * (1.5 - x0), rel=1e-5)
    assert r.progress == pytest.approx(10 * (x0 + 0.5), rel=1e-5)
    r2 = task.step(np.array([0.5]), True)
    assert r2.safety == pytest.approx((1.5 - (x0 + 1.0)) - 0.75 * (1.5 - (x0 + 0.5)), rel=1e-5)
    task2 = GymnasiumTask(Integrator, [lambda o: np.ones(1)],
                          safety_fn=lambda o, info: 2.0 - info["x"],
                          outcome_fn=lambda o, info: "reached" if info["terminated"] else "?")
    x0 = float(task2.reset(2, 0)[0])
    r = task2.step(np.array([1.0]), True)
    assert r.safety == pytest.approx(1.0 - x0, rel=1e-5) and not r.done
    r = task2.step(np.array([1.0]), True)
    assert r.done and r.outcome == "reached"


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize(("make", "match"), [
    (lambda: GymnasiumTask("CartPole-v1", [abs]), r"env\.action_space.*Box.*Discrete"),
    (lambda: GymnasiumTask("FrozenLake-v1", [abs]), r"env\.observation_space.*Discrete"),
    (lambda: GymnasiumTask("NoSuchEnv-v0", [abs]), r"env: cannot make.*NoSuchEnv"),
    (lambda: GymnasiumTask(42, [abs]), r"env: expected"),
    (lambda: GymnasiumTask(Integrator, []), r"experts: need at least one"),
    (lambda: GymnasiumTask(Integrator, abs), r"experts: expected a list"),
    (lambda: GymnasiumTask(Integrator, [abs, 3]), r"experts\[1\]: not callable"),
    (lambda: GymnasiumTask(Integrator, [abs], safety_fn=abs, barrier_fn=abs),
     r"safety_fn and barrier_fn"),
    (lambda: GymnasiumTask(Integrator, [abs], barrier_fn=abs, gamma=0.0), r"gamma"),
])
def test_bad_construction_names_the_argument(make, match) -> None:
    with pytest.raises(GymTaskError, match=match):
        make()


def test_bad_expert_output_and_bad_actions_name_the_culprit() -> None:
    task = GymnasiumTask(Integrator, [lambda o: np.zeros(1), lambda o: np.zeros(2),
                                      lambda o: np.array([np.nan])],
                         safety_fn=lambda o, info: float("nan"))
    task.reset(0, 1)
    with pytest.raises(GymTaskError, match=r"experts\[1\] returned an action of shape \(2,\)"):
        task.expert_action()
    task.reset(0, 2)
    with pytest.raises(GymTaskError, match=r"experts\[2\] returned a non-finite action"):
        task.step(np.zeros(1), False)  # the expert is shown the observation in step, too
    with pytest.raises(GymTaskError, match=r"expert: must be in \[0, 3\)"):
        task.reset(0, 3)
    task.reset(0, 0)
    with pytest.raises(GymTaskError, match=r"action: expected 1 values"):
        task.step(np.zeros(2), False)
    with pytest.raises(GymTaskError, match=r"action: non-finite"):
        task.step(np.array([np.inf]), False)
    with pytest.raises(GymTaskError, match=r"safety_fn returned nan"):
        task.step(np.zeros(1), False)


# ------------------------------------------------------------------ the example, small
@pytest.fixture(scope="module")
def example():
    spec = importlib.util.spec_from_file_location("classic_control_example", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop(spec.name, None)


def test_features_round_trip_and_the_barrier_is_the_energy_limit(example) -> None:
    for theta, w in ((0.3, -2.0), (-2.5, 7.5), (np.pi, 0.0)):
        f = example.features(np.array([np.cos(theta), np.sin(theta), w]))
        assert example.angle(f) == pytest.approx(np.arctan2(np.sin(theta), np.cos(theta)),
                                                 abs=1e-6)
        assert example.speed(f) == pytest.approx(w, abs=1e-5)
        # E = w^2 / 2 + 15 cos(theta), h = 25 - E
        assert example.barrier(f) == pytest.approx(25.0 - (w * w / 2 + 15 * np.cos(theta)),
                                                   abs=1e-4)


def test_bc_on_the_perfect_expert_swings_up_and_beats_doing_nothing(example) -> None:
    st = example.SMALL
    task = example.make_task([example.perfect])
    res = run_training(task, example.method_config("bc", st).with_(updates_per_round=500), 6,
                       seed=0)
    seeds = range(example.EVAL_SEED0, example.EVAL_SEED0 + 6)
    bc = example.run_episodes(task, res.policy.predict, seeds)
    idle = example.run_episodes(task, lambda o: np.zeros(1), seeds)
    assert idle["success"].sum() == 0
    assert bc["success"].mean() >= 5 / 6
    assert bc["return"].mean() > idle["return"].mean() + 500  # ~ -150 against ~ -1200


def test_an_unscored_recording_saves_and_loads_back_but_a_partly_nan_safety_is_refused(
        example, tmp_path) -> None:
    """A task with no safety score records σ = NaN in every row: that is "no score", and the
    recording must load back. NaN in some rows only, or an infinity, is damage."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from megadagger.il import Dataset, DatasetError

    task = GymnasiumTask(example.make_env, [example.perfect])  # no safety_fn, no barrier_fn
    res = run_training(task, example.method_config("bc", example.SMALL).with_(updates_per_round=1),
                       2, seed=0)
    ds = res.dataset
    assert len(ds) > 3 and np.isnan(ds.column("safety")).all()
    ds.save(tmp_path / "unscored.parquet")
    back = Dataset.load(tmp_path / "unscored.parquet")
    assert len(back) == len(ds) and np.isnan(back.column("safety")).all()
    np.testing.assert_array_equal(back.column("obs"), ds.column("obs"))

    table = pq.read_table(tmp_path / "unscored.parquet")
    k = table.column_names.index("safety")
    for name, row, value in (("partly", 0, np.nan), ("inf", 2, np.inf)):
        safety = np.full(len(ds), np.nan if name == "inf" else 0.5, np.float32)
        safety[row] = value  # partly: NaN in row 0 only; inf: NaN throughout but row 2
        pq.write_table(table.set_column(k, "safety", pa.array(safety)), tmp_path / f"{name}.parquet")
        with pytest.raises(DatasetError, match=rf"{name}\.parquet: column 'safety' holds a "
                                               rf"non-finite value \((nan|inf)\) at row {row}"):
            Dataset.load(tmp_path / f"{name}.parquet")


def test_mega_dagger_filter_fires_on_the_reckless_experts_spins_only(example) -> None:
    st = example.SMALL
    task = example.make_task()
    # run seed 1: the reckless expert (rollouts 2, 5, 8) takes over in its bad region and spins
    # the pendulum in rollouts 5 and 8 (with seed 0 the novice keeps control there until rollout
    # 11; if the numerics of training change, another seed may be needed: check the history)
    res = run_training(task, example.method_config("mega-dagger", st), 9, seed=1)
    ended = [h for h in res.history if h["unsafe_step"] is not None]
    assert ended, "the filter never fired"
    assert {h["expert_id"] for h in ended} == {example.EXPERT_NAMES.index("reckless")}
    ds = res.dataset
    status = ds.column("status")
    unsafe_rows = np.flatnonzero(status == Status.FILTERED_UNSAFE)
    assert unsafe_rows.size == len(ended)
    obs = ds.column("obs")
    # the sample the filter drops is the reckless expert pushing in its bad region, and the step
    # took the pendulum past the energy limit (sigma = h(o_{t+1}) < 0)
    assert all(example.in_bad_region(obs[i]) for i in unsafe_rows)
    assert (ds.column("safety")[unsafe_rows] < 0).all()
    assert (ds.column("original_action")[unsafe_rows, 0] == example.MAX_TORQUE).all()
    # the beta samples before it are out of the training view too
    beta = np.flatnonzero(status == Status.FILTERED_BETA)
    assert beta.size == sum(min(st.filter_beta, h["num_recorded"] - 1) for h in ended)


def test_example_script_small_prints_every_row(example, capsys) -> None:
    small = example.SMALL
    example.SMALL = example.Settings(trials=2, rollouts=3, updates=20, eval_episodes=2)
    try:
        assert example.main(["--small", "--jobs", "1", "--methods", "bc", "mega-dagger"]) == 0
    finally:
        example.SMALL = small
    out = capsys.readouterr().out
    for row in ("| expert biased alone |", "| expert laggy alone |", "| expert reckless alone |",
                "| bc |", "| mega-dagger |"):
        assert row in out
    assert "| hg-dagger |" not in out
    assert set(METHODS) >= {"bc", "hg-dagger", "mega-dagger"}


def test_the_box_bounds_size_the_gate_and_unbounded_actions_need_no_gate_for_bc():
    import gymnasium as gym

    from megadagger.il import GymnasiumTask, config_for_task, method_config

    task = GymnasiumTask("Pendulum-v1", [lambda obs: np.zeros(1, np.float32)])
    # Pendulum's torque is in [-2, 2] N·m: 5% of the range
    assert config_for_task(method_config("hg-dagger"), task).gate_thresholds == \
        pytest.approx((0.2,))

    class Free(gym.Env):
        observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        action_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return np.zeros(1, np.float32), {}

        def step(self, action):
            return np.zeros(1, np.float32), 0.0, True, False, {}

    free = GymnasiumTask(Free(), [lambda obs: np.zeros(1, np.float32)])
    assert config_for_task(method_config("bc"), free).gate_thresholds is None
    with pytest.raises(ValueError, match="gate_thresholds"):
        config_for_task(method_config("hg-dagger"), free)


# ------------------------------------------------------------------ every method on the example
def _table_rows(out: str) -> dict[str, list[str]]:
    """The example's result table: method or driver name -> its cells (after the name)."""
    rows = {}
    for line in out.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| ") and len(cells) == 9:
            rows[cells[0]] = cells[1:]
    return rows


def _effort_from_dataset(ds, rollouts: int, every_step: bool) -> tuple[np.ndarray, np.ndarray]:
    """Expert steps and takeovers per rollout, read from the recorded samples (not from the
    rollouts' counts): ``every_step`` (the robot-gated rules record every step) -> the
    ``expert_in_control`` runs; otherwise (HG-DAgger's gate records only the expert's steps)
    the recorded steps and the runs of consecutive step indices."""
    rid, step, ctrl = ds.column("rollout_id"), ds.column("step"), ds.column("expert_in_control")
    steps, takeovers = np.zeros(rollouts), np.zeros(rollouts)
    for r in range(rollouts):
        m = rid == r
        if every_step:
            c = ctrl[m][np.argsort(step[m])]
            steps[r] = c.sum()
            takeovers[r] = sum(1 for i in range(c.size) if c[i] and (i == 0 or not c[i - 1]))
        else:
            s = np.sort(step[m])
            steps[r] = s.size
            takeovers[r] = sum(1 for i in range(s.size) if i == 0 or s[i] != s[i - 1] + 1)
    return steps, takeovers


def test_example_runs_the_gated_methods_and_ileed_and_reports_their_effort(example, capsys,
                                                                           monkeypatch) -> None:
    runs = {}
    real = example.run_training

    def recording(task, cfg, n, seed):
        res = real(task, cfg, n, seed=seed)
        runs[cfg.name] = res
        return res

    monkeypatch.setattr(example, "run_training", recording)
    monkeypatch.setattr(example, "SMALL", example.Settings(trials=1, rollouts=4, updates=40,
                                                           eval_episodes=1))
    methods = ["hg-dagger", "ensemble-dagger", "thrifty-dagger", "ileed"]
    assert example.main(["--small", "--jobs", "1", "--methods", *methods]) == 0
    rows = _table_rows(capsys.readouterr().out)
    assert rows["expert biased alone"][-3:] == ["–", "–", "–"]
    for name in methods:
        res = runs[name]
        gated = name in ("ensemble-dagger", "thrifty-dagger")
        assert type(res.policy) is (EnsemblePolicy if gated else MLPPolicy), name
        exp_steps, exp_takeovers = _effort_from_dataset(res.dataset, 4, every_step=gated)
        steps, takeovers, switches = (float(v) for v in rows[name][-3:])
        assert steps == pytest.approx(exp_steps.mean(), abs=0.0501), name
        assert takeovers == pytest.approx(exp_takeovers.mean(), abs=0.00501), name
        # per rollout 2 k - 2 <= switches <= 2 k for k takeovers (each stretch of expert control
        # is begun and ended by a switch, except at the rollout's first and last step)
        assert 2 * takeovers - 2 - 0.01 <= switches <= 2 * takeovers + 0.01, name
        # every episode is Pendulum's 200 steps (no filter in these methods); the expert drove
        # some of them but not all, and was asked (took over) at least once per rollout
        assert all(h["num_steps"] == 200 for h in res.history), name
        assert 0 < steps < 200 and takeovers >= 1, name
        if gated:  # the expert drives the first rollout (no threshold yet), the novice later
            assert exp_steps[0] == 200 and exp_steps[1:].min() < 200, name
    # ILEED-style: each of the three experts has a reliability in [floor, 1], the best one 1
    rel = np.array(runs["ileed"].history[-1]["reliability"])
    floor = example.method_config("ileed", example.SMALL).reliability_floor
    assert rel.shape == (3,) and rel.min() >= floor and rel.max() == pytest.approx(1.0)


@pytest.mark.parametrize("method", ["thrifty-dagger", "ensemble-dagger"])
def test_a_lower_target_query_rate_asks_the_expert_less(example, method) -> None:
    st = example.Settings(trials=1, rollouts=4, updates=40, eval_episodes=1)
    task = example.make_task()
    runs = {rate: run_training(task, example.method_config(method, replace(st, query_rate=rate)),
                               st.rollouts, seed=0) for rate in (0.02, 0.5)}
    # after rollout 0 (the expert drove every step) both runs hold the same states and the same
    # novice; the threshold is the (1 - rate) quantile of its novelty there, so higher at 0.02
    lo, hi = (runs[r].history[0]["novelty_threshold"] for r in (0.02, 0.5))
    assert lo > hi > 0.0
    # and the novice asks for help less often with it, in the rollouts it drives
    asked = {r: sum(h["expert_steps"] for h in runs[r].history[1:]) for r in runs}
    queries = {r: sum(h["takeovers"] for h in runs[r].history[1:]) for r in runs}
    assert 0 < asked[0.02] < asked[0.5]
    if method == "thrifty-dagger":  # its queries are the novelty and risk tests alone
        assert 0 < queries[0.02] <= queries[0.5]
    # (EnsembleDAgger also hands over wherever the novice strays from the expert, so more expert
    # steps can mean fewer, longer takeovers: only the steps are ordered)


def test_a_wider_gate_threshold_means_fewer_takeovers(example) -> None:
    st = example.Settings(trials=1, rollouts=4, updates=40, eval_episodes=1)
    task = example.make_task()
    asked = {}
    for g in (0.1, 1.0):
        res = run_training(task, example.method_config("hg-dagger", replace(st, gate_threshold=g)),
                           st.rollouts, seed=0)
        asked[g] = sum(h["expert_steps"] for h in res.history)
    assert asked[1.0] < asked[0.1]


def test_ileed_on_pendulum_trusts_the_noiseless_expert_more(example) -> None:
    class Noisy:
        """The good controller plus Gaussian torque noise (1 N m std)."""

        def reset(self, seed: int) -> None:
            self.rng = np.random.default_rng(seed)

        def __call__(self, obs: np.ndarray) -> np.ndarray:
            return np.array([example.swing_up(obs) + self.rng.normal(0.0, 1.0)])

    st = example.Settings(trials=1, rollouts=4, updates=100, eval_episodes=1)
    task = example.make_task([example.perfect, Noisy()])
    res = run_training(task, example.method_config("ileed", st), st.rollouts, seed=0)
    rel = res.history[-1]["reliability"]
    assert rel[0] == pytest.approx(1.0) and rel[1] < 0.5
