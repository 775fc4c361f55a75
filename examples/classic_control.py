"""Every method of the learning core on Gymnasium's Pendulum-v1 with three imperfect scripted experts.

The learning core (``megadagger.il``) knows nothing about racing; this script uses it on a second
task through :class:`megadagger.il.GymnasiumTask` and nothing else from the project.

Task: swing the pendulum up from a random start (Gymnasium's reset: angle uniform in [-pi, pi],
speed in [-1, 1] rad/s) and balance it upright; 200 steps of 0.05 s, torque in [-2, 2] N m.

Experts, all built on one good controller (energy pumping, then a PD catch near the top):

* ``biased``: adds a constant +0.8 N m to every command (balances a little off upright);
* ``laggy``: acts on the observation of two steps ago, plus Gaussian torque noise (0.5 N m);
* ``reckless``: in its bad region (swinging anticlockwise, more than ~32 degrees from upright) it
  pushes full torque along the motion whatever the energy already is, so the pendulum overshoots
  the top and spins.

Observation: Gymnasium's ``(cos theta, sin theta, thetadot)`` re-encoded by a Gymnasium
observation wrapper as ``(cos theta, sin theta, cos phi, sin phi)``, ``phi = thetadot * pi / 16``,
so that the cosine similarity MEGA-DAgger's conflict resolution uses compares states (on the raw
observation it would mainly compare speed-to-angle ratios). The experts read the same features.

Safety score sigma of a step: ``h(o_{t+1})`` with the barrier ``h(o) = E_max - E(o)`` on the
pendulum's energy ``E = thetadot**2 / 2 + 15 cos(theta)`` (in units of m l**2 / 3; 15 = upright
at rest) and ``E_max = 25``: below zero the pendulum passes the top faster than sqrt(20) = 4.5
rad/s, i.e. it spins. Progress: the step's reward.

Evaluation: every trained policy (and every expert alone) drives the same fixed episode seeds;
*success* = upright (cos(theta) > 0.95, |thetadot| < 1 rad/s) on each of the last 50 steps,
*unsafe* = the energy exceeded E_max at some step. Methods: mean over trials (training seeds) and
a 95% t-interval over trials; experts: over episodes (Wilson interval for the rate).

Human effort of each method's training runs, per training rollout (mean over every rollout of
every trial, :func:`megadagger.il.collect.summarise_effort`, as the racing report computes it):
expert steps (steps the expert drove, of 200), takeovers (stretches of expert control begun; a
robot-gated method's queries) and context switches (changes of who drives between steps).

Methods: every key of ``METHODS`` by default (bc, dagger, the HG-DAgger variants, mega-dagger,
iwr, the robot-gated ensemble-dagger and thrifty-dagger, the expertise-weighted ileed and
ileed-filter), each with the task's sizes (:func:`method_config`). ThriftyDAgger's risk test reads
the task's sigma: the novice asks for help after a step that took the energy above E_max.

Usage::

    python examples/classic_control.py            # full run, every method (docs/examples.md)
    python examples/classic_control.py --small    # 2 trials x 9 rollouts, ~10 s per method
    python examples/classic_control.py --methods hg-dagger thrifty-dagger --query-rate 0.05
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from megadagger.il import METHODS, GymnasiumTask, MethodConfig, run_training
from megadagger.il.collect import EFFORT_KEYS, summarise_effort

G = 15.0  # 3 g / (2 l) with Gymnasium's g = 10 m/s^2, l = 1 m: thetaddot = G sin(theta) + 3 u
E_UP = G  # energy upright at rest
E_MAX = 25.0  # barrier: h = E_MAX - E >= 0
MAX_TORQUE = 2.0
METHOD_NAMES = tuple(METHODS)  # every method, in the library's order


# ---------------------------------------------------------------------------- observation
SPEED_ANGLE = np.pi / 16.0  # rad of the speed's circle per rad/s: +-8 rad/s -> +-pi/2


def features(env_obs: np.ndarray) -> np.ndarray:
    """Gymnasium's ``(cos theta, sin theta, thetadot)`` -> ``(cos theta, sin theta, cos phi, sin phi)``
    with ``phi = thetadot * pi / 16``: both halves unit vectors, so the cosine similarity of two
    observations (what MEGA-DAgger's conflict resolution compares) is the mean of
    ``cos(d theta)`` and ``cos(d phi)``, a closeness of states."""
    c, s, w = (float(v) for v in np.asarray(env_obs).reshape(-1))
    return np.array([c, s, np.cos(w * SPEED_ANGLE), np.sin(w * SPEED_ANGLE)], np.float32)


def make_env():
    """Pendulum-v1 observed through :func:`features` (a Gymnasium observation wrapper)."""
    import gymnasium as gym

    env = gym.make("Pendulum-v1")
    space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    return gym.wrappers.TransformObservation(env, features, space)


def angle(obs: np.ndarray) -> float:
    """Pendulum angle theta in rad (0 upright) from a :func:`features` observation."""
    return float(np.arctan2(obs[1], obs[0]))


def speed(obs: np.ndarray) -> float:
    """Angular speed thetadot in rad/s from a :func:`features` observation."""
    return float(np.arctan2(obs[3], obs[2]) / SPEED_ANGLE)


def energy(obs: np.ndarray) -> float:
    """``thetadot**2 / 2 + G cos(theta)`` (conserved without torque; ``E_UP`` upright at rest)."""
    return 0.5 * speed(obs) ** 2 + G * float(obs[0])


# ---------------------------------------------------------------------------- the experts
def swing_up(obs: np.ndarray, target: float = E_UP) -> float:
    """The good controller: pump energy towards ``target``, PD-catch near the top. Torque in N m."""
    c, w = float(obs[0]), speed(obs)
    if c > 0.85:  # within ~32 degrees of upright: catch and balance
        u = -(10.0 * angle(obs) + 2.0 * w)
    else:  # dE/dt = 3 u thetadot: push along the motion while E < target
        u = 0.5 * (target - energy(obs)) * w
        if abs(w) < 1e-3:
            u = 1.0  # at rest at the bottom: start the swing
    return float(np.clip(u, -MAX_TORQUE, MAX_TORQUE))


def perfect(obs: np.ndarray) -> np.ndarray:
    """The good controller without a flaw (reference, and the CI test's "perfect expert")."""
    return np.array([swing_up(obs)])


@dataclass
class Biased:
    """The good controller plus a constant torque bias (N m)."""

    bias: float = 0.8

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.array([swing_up(obs) + self.bias])


class Laggy:
    """Acts on the observation of ``delay`` steps ago, plus Gaussian noise (N m, std)."""

    def __init__(self, delay: int = 2, noise: float = 0.5) -> None:
        self.delay, self.noise = int(delay), float(noise)
        self.reset(0)

    def reset(self, seed: int) -> None:
        """Called by the task at the start of each episode it supervises."""
        self.rng = np.random.default_rng(seed)
        self.history: list[np.ndarray] = []

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        self.history.append(np.array(obs))
        seen = self.history[max(0, len(self.history) - 1 - self.delay)]
        return np.array([swing_up(seen) + self.rng.normal(0.0, self.noise)])


def in_bad_region(obs: np.ndarray) -> bool:
    """The reckless expert's bad region: swinging anticlockwise outside the catch zone."""
    return float(obs[0]) <= 0.85 and speed(obs) > 0.0


def reckless(obs: np.ndarray) -> np.ndarray:
    """The good controller, except full torque along the motion in its bad region."""
    return np.array([MAX_TORQUE if in_bad_region(obs) else swing_up(obs)])


def barrier(obs: np.ndarray) -> float:
    """``h = E_MAX - E``: negative once the pendulum has the energy to spin over the top."""
    return E_MAX - energy(obs)


def make_task(experts: Sequence[Callable[[np.ndarray], np.ndarray]] | None = None
              ) -> GymnasiumTask:
    """Pendulum-v1 supervised by the three imperfect experts (or ``experts``)."""
    if experts is None:
        experts = [Biased(), Laggy(), reckless]
    return GymnasiumTask(make_env, experts, safety_fn=lambda obs, info: barrier(obs))


EXPERT_NAMES = ("biased", "laggy", "reckless")


# ---------------------------------------------------------------------------- evaluation
def run_episodes(task: GymnasiumTask, act: Callable[[np.ndarray], np.ndarray] | None,
                 seeds: Sequence[int], expert: int = 0) -> dict[str, np.ndarray]:
    """Drive ``task`` with ``act(obs)`` (or, with ``act=None``, expert ``expert`` alone).

    Returns per-episode arrays ``return`` (sum of rewards), ``success`` and ``unsafe`` (bool).
    """
    rets, succ, unsafe = [], [], []
    for s in seeds:
        obs = task.reset(int(s), expert)
        total, upright, bad = 0.0, [], False
        done = False
        while not done:
            a = task.expert_action() if act is None else act(obs)
            res = task.step(a, act is None)
            obs, done = res.obs, res.done
            total += res.info["reward"]
            upright.append(bool(obs[0] > 0.95 and abs(speed(obs)) < 1.0))
            bad |= barrier(obs) < 0.0
        rets.append(total)
        succ.append(len(upright) >= 50 and all(upright[-50:]))
        unsafe.append(bad)
    return {"return": np.array(rets), "success": np.array(succ), "unsafe": np.array(unsafe)}


def t_interval(x: np.ndarray) -> tuple[float, float, float]:
    """Mean and 95% Student-t interval of ``x`` (over trials or episodes)."""
    from scipy import stats

    x = np.asarray(x, np.float64)
    m = float(x.mean())
    if x.size < 2:
        return m, float("nan"), float("nan")
    half = float(stats.t.ppf(0.975, x.size - 1) * x.std(ddof=1) / np.sqrt(x.size))
    return m, m - half, m + half


def wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson 95% interval of a rate k/n."""
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return float(c - h), float(c + h)


# ---------------------------------------------------------------------------- training
@dataclass(frozen=True)
class Settings:
    """Sizes of a run. ``rollouts`` per training (a multiple of the 3 experts)."""

    trials: int = 5
    rollouts: int = 30
    updates: int = 500
    eval_episodes: int = 20
    hidden: tuple[int, ...] = (64, 64)
    gate_threshold: float = 0.3  # N m of torque (the task's default would be 5% of [-2, 2])
    filter_beta: int = 20  # samples cut before an unsafe step (1 s of the pendulum)
    # similarity threshold of conflict resolution: cos > 0.99999 is within ~0.36 degrees of angle
    # and ~0.03 rad/s of speed (along one axis). The paper's 0.95 (for LiDAR scans) merges all
    # near-upright states into one group with one label, which no balancing controller survives
    # (docs/examples.md has the measurements)
    epsilon: float = 0.99999
    # robot-gated methods (ensemble-dagger, thrifty-dagger): the target query rate that sets the
    # novelty threshold after every update; None: the library's (METHODS)
    query_rate: float | None = None


FULL = Settings()
SMALL = Settings(trials=2, rollouts=9, updates=200, eval_episodes=6)
EVAL_SEED0 = 10_000  # evaluation episodes use seeds EVAL_SEED0 + i, never seen in training


def method_config(name: str, st: Settings) -> MethodConfig:
    """The library's method ``name`` with this task's sizes (only named fields overridden).

    Every method learns from the three experts in turn (``experts="round_robin"``): the question
    here is what each does with several imperfect experts (``METHODS`` gives the single-expert
    baselines one expert, as the paper's experiments do). ``st.query_rate`` overrides the
    robot-gated methods' target query rate when set."""
    extra = {"query_rate": st.query_rate} if st.query_rate is not None else {}
    return METHODS[name].with_(experts="round_robin",
                               gate_thresholds=(st.gate_threshold,), hidden=st.hidden,
                               updates_per_round=st.updates, normalization="standardize",
                               filter_beta=st.filter_beta, epsilon=st.epsilon, **extra)


def train_and_evaluate(args: tuple[str, int, Settings]) -> dict:
    """One training unit: method ``name``, trial ``trial``; returns evaluation and data counts,
    and ``effort``: the :data:`~megadagger.il.collect.EFFORT_KEYS` counts of every training
    rollout, in order (for :func:`~megadagger.il.collect.summarise_effort`)."""
    import torch

    torch.set_num_threads(1)
    name, trial, st = args
    task = make_task()
    res = run_training(task, method_config(name, st), st.rollouts, seed=trial)
    # an MLPPolicy, or an EnsemblePolicy acting with its heads' mean (the robot-gated methods)
    ev = run_episodes(task, res.policy.predict, range(EVAL_SEED0, EVAL_SEED0 + st.eval_episodes))
    hist = res.history
    return {"method": name, "trial": trial,
            "return": float(ev["return"].mean()), "success": float(ev["success"].mean()),
            "unsafe": float(ev["unsafe"].mean()),
            "filtered_rollouts": sum(h["unsafe_step"] is not None for h in hist),
            "relabelled": sum(h["resolver"].get("new_replaced", 0)
                              + h["resolver"].get("old_replaced", 0) for h in hist),
            "samples_kept": int(hist[-1]["dataset_kept"]) if hist else 0,
            "effort": [{k: h[k] for k in EFFORT_KEYS} for h in hist]}


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--small", action="store_true", help="small run (2 trials of 9 rollouts)")
    p.add_argument("--methods", nargs="+", default=list(METHOD_NAMES), choices=sorted(METHODS),
                   metavar="METHOD", help="methods to train (default: every method, "
                   f"{' '.join(METHOD_NAMES)})")
    p.add_argument("--epsilon", type=float, default=None,
                   help="conflict-resolution similarity threshold (default: 0.99999)")
    p.add_argument("--query-rate", type=float, default=None,
                   help="target query rate of the robot-gated methods, in (0, 1) (default: "
                   f"the library's, {METHODS['thrifty-dagger'].query_rate:g})")
    p.add_argument("--jobs", type=int, default=None,
                   help="worker processes (default: 2, with --small 1)")
    a = p.parse_args(argv)
    if a.jobs is None:
        a.jobs = 1 if a.small else min(2, os.cpu_count() or 1)
    if a.jobs < 1:
        p.error(f"--jobs must be >= 1, got {a.jobs}")
    st = SMALL if a.small else FULL
    if a.epsilon is not None:
        if not 0.0 < a.epsilon <= 1.0:
            p.error(f"--epsilon must be in (0, 1], got {a.epsilon}")
        st = replace(st, epsilon=a.epsilon)
    if a.query_rate is not None:
        if not 0.0 < a.query_rate < 1.0:
            p.error(f"--query-rate must be in (0, 1), got {a.query_rate}")
        st = replace(st, query_rate=a.query_rate)
    t0 = time.perf_counter()
    units = [(m, t, st) for m in a.methods for t in range(st.trials)]
    if a.jobs == 1:
        rows = [train_and_evaluate(u) for u in units]
    else:
        with multiprocessing.get_context("spawn").Pool(a.jobs) as pool:
            rows = pool.map(train_and_evaluate, units, chunksize=1)

    seeds = range(EVAL_SEED0, EVAL_SEED0 + st.eval_episodes)
    task = make_task()
    print(f"Pendulum-v1, {st.trials} trials x {st.rollouts} rollouts per method, "
          f"{st.eval_episodes} evaluation episodes per policy, epsilon {st.epsilon}"
          + (f", query rate {st.query_rate:g}" if st.query_rate is not None else "") + "\n")
    print("| driver | success rate [95% CI] | mean return [95% CI] | unsafe episodes | "
          "rollouts ended by the filter | labels replaced | expert steps / rollout | "
          "takeovers / rollout | context switches / rollout |")
    print("|---|---|---|---|---|---|---|---|---|")
    for i, name in enumerate(EXPERT_NAMES):
        ev = run_episodes(task, None, seeds, expert=i)
        k, n = int(ev["success"].sum()), ev["success"].size
        lo, hi = wilson(k, n)
        m, rlo, rhi = t_interval(ev["return"])
        print(f"| expert {name} alone | {k / n:.2f} [{lo:.2f}, {hi:.2f}] | {m:.0f} [{rlo:.0f}, "
              f"{rhi:.0f}] | {ev['unsafe'].mean():.2f} | – | – | – | – | – |")
    for name in a.methods:
        rs = [r for r in rows if r["method"] == name]
        s, slo, shi = t_interval(np.array([r["success"] for r in rs]))
        m, rlo, rhi = t_interval(np.array([r["return"] for r in rs]))
        uns = np.mean([r["unsafe"] for r in rs])
        filt = np.mean([r["filtered_rollouts"] for r in rs])
        rel = np.mean([r["relabelled"] for r in rs])
        eff = summarise_effort(e for r in rs for e in r["effort"])
        print(f"| {name} | {s:.2f} [{max(0.0, slo):.2f}, {min(1.0, shi):.2f}] | {m:.0f} "
              f"[{rlo:.0f}, {rhi:.0f}] | {uns:.2f} | {filt:.1f} / {st.rollouts} | {rel:.0f} | "
              f"{eff['expert_steps']:.1f} | {eff['takeovers']:.2f} | "
              f"{eff['context_switches']:.2f} |")
    print(f"\nwall time {time.perf_counter() - t0:.1f} s ({a.jobs} worker processes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
