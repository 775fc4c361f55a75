"""Fine-tune a MEGA-DAgger policy with PPO on ``megadagger/Overtaking-v0``, and measure the
overtake rate before and after on the same paired evaluation episodes.

1. **Imitation.** MEGA-DAgger (``METHODS["mega-dagger"]``) trains a small novice on the overtaking
   task (:class:`~megadagger.scenarios.task.RacingTask`) from the paper's five imperfect experts
   (lane switchers, P(U) = 0.5), on the default built-in track, with quick settings.
2. **PPO.** Stable-Baselines3's PPO gets an actor that *is* that novice: the MLP's hidden layers
   become SB3's policy network, its output layer SB3's ``action_net`` (the Gaussian's mean), so
   before fine-tuning PPO's deterministic action equals the novice's command (checked). The
   exploration noise starts small (σ = 0.05 rad steering, 0.5 m/s speed). The critic, new, is
   first fitted with the actor frozen (``--critic-steps``), then both are trained
   (``--ppo-steps``) on the env's reward: metres along the track, −10 for a crash, +10 for an
   overtake (docs/examples.md).
3. **Evaluation.** :func:`megadagger.scenarios.evaluate` runs the novice before and the actor after
   fine-tuning on the same ``--eval-n`` start points and episode ids (a paired comparison), and
   the script prints the outcome rates with 95 % Wilson intervals and how many episodes changed
   outcome either way.

Needs Stable-Baselines3 (``pip install 'megadagger[rl]'``). Everything runs on one CPU thread.

Usage::

    python examples/ppo_finetune.py              # the run in docs/examples.md (a few minutes)
    python examples/ppo_finetune.py --rollouts 10  # a weaker novice (docs/examples.md)
    python examples/ppo_finetune.py --small      # seconds
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import gymnasium as gym
import numpy as np
import torch

import megadagger  # noqa: F401  (registers megadagger/Overtaking-v0)
from megadagger.il import METHODS, MLPPolicy, run_training
from megadagger.scenarios import PolicyController, evaluate
from megadagger.scenarios.task import RacingTask
from megadagger.tracks import DEFAULT_TRACK, load_track

OBS_SCALE = 1.0 / 30.0  # ranges (m) -> [0, ~1]: the novice's fixed input scaling, also PPO's
INIT_STD = (0.05, 0.5)  # PPO's initial exploration noise: rad of steering, m/s of speed


@dataclass(frozen=True)
class Settings:
    rollouts: int = 40  # MEGA-DAgger rollouts
    updates_per_round: int = 200
    hidden: tuple[int, ...] = (64, 64)
    critic_steps: int = 8192  # env steps with the actor frozen
    ppo_steps: int = 40960  # env steps of PPO proper
    n_steps: int = 2048  # PPO rollout buffer
    batch_size: int = 256
    n_epochs: int = 5
    learning_rate: float = 1e-4
    clip_range: float = 0.1
    eval_n: int = 100
    eval_seed: int = 2026
    seed: int = 0


SMALL = Settings(rollouts=2, updates_per_round=20, critic_steps=128, ppo_steps=128, n_steps=64,
                 batch_size=32, n_epochs=1, eval_n=4)


def train_novice(track, s: Settings) -> MLPPolicy:
    """MEGA-DAgger on the overtaking task, quick settings (scaled inputs, a small MLP)."""
    task = RacingTask(track, p_undesired=0.5)
    cfg = METHODS["mega-dagger"].with_(hidden=s.hidden, updates_per_round=s.updates_per_round,
                                       normalization="scale", norm_scale=OBS_SCALE)
    return run_training(task, cfg, num_rollouts=s.rollouts, seed=s.seed).policy


def make_env(track) -> gym.Env:
    """Overtaking-v0 (no expert planned: PPO needs none) with the novice's input scaling."""
    env = gym.make("megadagger/Overtaking-v0", track=track, expert=None)
    space = env.observation_space
    scaled = gym.spaces.Box(space.low * OBS_SCALE, space.high * OBS_SCALE, space.shape, np.float32)
    return gym.wrappers.TransformObservation(env, lambda o: (o * OBS_SCALE).astype(np.float32), scaled)


def linear_layers(module: torch.nn.Module) -> list[torch.nn.Linear]:
    return [m for m in module.modules() if isinstance(m, torch.nn.Linear)]


def ppo_from_novice(novice: MLPPolicy, env: gym.Env, s: Settings):
    """An SB3 PPO whose actor mean is the novice (same layers, same weights)."""
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", env, n_steps=s.n_steps, batch_size=s.batch_size, n_epochs=s.n_epochs,
                learning_rate=s.learning_rate, clip_range=s.clip_range, seed=s.seed, device="cpu",
                policy_kwargs={"net_arch": {"pi": list(s.hidden), "vf": list(s.hidden)},
                               "activation_fn": torch.nn.ReLU}, verbose=0)
    actor = [*linear_layers(model.policy.mlp_extractor.policy_net), model.policy.action_net]
    with torch.no_grad():
        for dst, src in zip(actor, novice.layers, strict=True):
            dst.weight.copy_(src.weight)
            dst.bias.copy_(src.bias)
        model.policy.log_std.copy_(torch.log(torch.tensor(INIT_STD)))
    return model


def actor_parameters(model) -> list[torch.nn.Parameter]:
    p = model.policy
    return [*p.mlp_extractor.policy_net.parameters(), *p.action_net.parameters(), p.log_std]


def novice_from_ppo(model, novice: MLPPolicy) -> MLPPolicy:
    """A copy of ``novice`` (card, input scaling) with PPO's actor mean as its weights."""
    out = MLPPolicy(novice.obs_dim, novice.act_dim, novice.hidden, novice.normalization,
                    OBS_SCALE, novice.obs_spec, novice.action_spec)
    actor = [*linear_layers(model.policy.mlp_extractor.policy_net), model.policy.action_net]
    with torch.no_grad():
        for dst, src in zip(out.layers, actor, strict=True):
            dst.weight.copy_(src.weight)
            dst.bias.copy_(src.bias)
    return out


def paired_changes(before, after) -> dict[str, int]:
    """Episodes that overtook only before / only after (the same starts and episode ids)."""
    b = np.asarray(before.outcomes) == "overtake"
    a = np.asarray(after.outcomes) == "overtake"
    return {"lost": int((b & ~a).sum()), "gained": int((~b & a).sum())}


def row(name: str, r) -> str:
    def cell(k: str) -> str:
        lo, hi = r.ci[k]
        return f"{r.rates[k]:.2f} [{lo:.2f}, {hi:.2f}]"
    return (f"| {name} | {cell('overtake')} | {cell('collision')} | {cell('timeout')} | "
            f"{r.mean_progress_m:.1f} |")


def main(argv: Sequence[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--small", action="store_true", help="tiny settings (seconds)")
    ap.add_argument("--ppo-steps", type=int, help="env steps of PPO after the critic warm-up")
    ap.add_argument("--rollouts", type=int, help="MEGA-DAgger rollouts (default 40)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    s = SMALL if args.small else Settings()
    overrides = {k: v for k, v in (("ppo_steps", args.ppo_steps), ("rollouts", args.rollouts))
                 if v is not None}
    s = replace(s, seed=args.seed, **overrides)
    torch.set_num_threads(1)
    torch.manual_seed(s.seed)
    track = load_track(DEFAULT_TRACK)
    t0 = time.perf_counter()
    novice = train_novice(track, s)
    t_il = time.perf_counter() - t0
    before = evaluate(PolicyController(novice, "mega-dagger"), track, n=s.eval_n, seed=s.eval_seed)

    env = make_env(track)
    model = ppo_from_novice(novice, env, s)
    probe = np.stack([env.reset(seed=k)[0] for k in range(8)])
    mean, _ = model.predict(probe, deterministic=True)
    want = np.clip(novice.predict(probe / OBS_SCALE), env.action_space.low, env.action_space.high)
    init_gap = float(np.abs(mean - want).max())

    t1 = time.perf_counter()
    for p in actor_parameters(model):
        p.requires_grad_(False)
    model.learn(total_timesteps=s.critic_steps)
    for p in actor_parameters(model):
        p.requires_grad_(True)
    model.learn(total_timesteps=s.ppo_steps, reset_num_timesteps=False)
    t_ppo = time.perf_counter() - t1
    tuned = novice_from_ppo(model, novice)
    after = evaluate(PolicyController(tuned, "mega-dagger + ppo"), track, n=s.eval_n, seed=s.eval_seed)
    changes = paired_changes(before, after)

    print(f"track {track.name}; MEGA-DAgger {s.rollouts} rollouts ({t_il:.0f} s); PPO "
          f"{s.critic_steps} critic + {s.ppo_steps} steps ({t_ppo:.0f} s); evaluation "
          f"{s.eval_n} paired episodes, seed {s.eval_seed}")
    print(f"PPO's initial deterministic action vs the novice's command: max |diff| {init_gap:.2e}")
    print("| policy | overtake [95% CI] | collision [95% CI] | timeout [95% CI] | mean progress (m) |")
    print("|---|---|---|---|---|")
    print(row("MEGA-DAgger", before))
    print(row("MEGA-DAgger + PPO", after))
    print(f"paired: {changes['gained']} episodes overtook only after PPO, {changes['lost']} only before")
    return {"before": before, "after": after, "init_gap": init_gap, "changes": changes,
            "novice": novice, "tuned": tuned}


if __name__ == "__main__":
    main(sys.argv[1:])
