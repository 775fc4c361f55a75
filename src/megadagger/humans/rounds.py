"""Rounds of driving and retraining: ``megadagger drive --rounds N --method M``.

Each round every operator drives ``episodes`` episodes (appended to the recording, saved after
the round); with a method, the novice is then retrained on everything recorded so far (the
offline replay of :mod:`megadagger.il.offline`, continued in one :class:`TrainingRun` in the
rounds directory) and drives the next round. ``rounds.json`` there lists per round the person's
effort, the driven episodes' outcomes, the trained policy and, optionally, its evaluation.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from megadagger.jsonable import json_default, json_safe

__all__ = ["DriveRounds", "reset_rounds_dir", "run_rounds", "train_round"]

HELP_TAKEOVER = ("hold SPACE or an arrow to drive (arrows: steer, speed); release to hand back; "
                 "P pauses; ESC quits")
HELP_DRIVE = "arrows: steer and speed; P pauses; ESC quits"


@dataclass
class DriveRounds:
    """What the rounds of a drive session do.

    Attributes:
        operators: operator names, one per input.
        inputs: the inputs as given (``keyboard``, ``gamepad``, ``virtual:P(U)``).
        kinds: the parsed inputs, ``(kind, P(U) or None)`` each
            (:func:`megadagger.humans.operators.parse_input`).
        episodes: episodes per operator and round.
        rounds: number of rounds.
        seed: episode seeds and training seed.
        out: the recording (Parquet dataset) written after each round.
        rounds_dir: where the rounds' policies, checkpoints, log and ``rounds.json`` go.
        method: retrain after every round with this method (hg-dagger or mega-dagger);
            ``None``: record only.
        updates_per_round: Adam steps per training round (``None``: the method's).
        eval_episodes: evaluate each round's novice on this many episodes (0: none).
    """

    operators: list[str]
    inputs: list[str]
    kinds: list[tuple[str, Any]]
    episodes: int
    rounds: int
    seed: int
    out: Path
    rounds_dir: Path
    method: str | None = None
    updates_per_round: int | None = None
    eval_episodes: int = 0


def reset_rounds_dir(rdir: Path, append: bool) -> None:
    """Create ``rdir``; unless ``append``, remove the checkpoints, log and ``rounds.json`` of an
    earlier session there (its round policies stay until overwritten)."""
    if not append and rdir.exists():
        for p in (rdir / "checkpoints", rdir / "log.jsonl", rdir / "rounds.json"):
            if p.is_dir():
                shutil.rmtree(p)
            elif p.exists():
                p.unlink()
    rdir.mkdir(parents=True, exist_ok=True)


def run_rounds(plan: DriveRounds, track: Any, ds: Any, novice: Any, policy: Path | None, *,
               window: Any = None, pacer: Any = None, log: Callable[[str], None] = print,
               warn: Callable[[str], None] = print) -> None:
    """Drive ``plan.rounds`` rounds on ``track``, appending to the dataset ``ds`` (saved to
    ``plan.out`` after each round that added episodes); ``novice`` (loaded from ``policy``, or
    ``None``: the person drives every step) is replaced by each round's trained novice.

    Stops after the round in which an operator quit (fewer episodes than asked); that round is
    not trained on. ``log`` prints progress, ``warn`` an operator's warnings.
    """
    summary: list[dict[str, Any]] = []
    n_before = len(ds.rollouts)
    for rnd in range(plan.rounds):
        first = len(ds.rollouts)
        quit_all = _drive_round(plan, rnd, track, ds, novice, policy, window, pacer, log, warn)
        if len(ds.rollouts) > n_before:
            ds.save(plan.out)
        rec = _round_record(rnd, ds, first, policy)
        if plan.method is not None and len(ds.rollouts) > 0 and not quit_all:
            policy = plan.rounds_dir / f"round-{rnd + 1}" / "policy"
            novice = train_round(ds, plan.method, plan.seed, plan.rounds_dir, policy,
                                 plan.updates_per_round)
            rec["trained_policy"] = str(policy)
            if plan.eval_episodes:
                rec["evaluation"] = _evaluate_round(novice, track, rnd, plan, log)
        summary.append(rec)
        if plan.method is not None:
            (plan.rounds_dir / "rounds.json").write_text(json.dumps(json_safe(summary), indent=1,
                                                                    default=json_default) + "\n")
        if quit_all:
            break


def _drive_round(plan: DriveRounds, rnd: int, track: Any, ds: Any, novice: Any,
                 policy: Path | None, window: Any, pacer: Any, log: Callable[[str], None],
                 warn: Callable[[str], None]) -> bool:
    """Every operator drives ``plan.episodes`` episodes in turn; True when one quit early."""
    from megadagger.humans import DriveOptions, OperatorTask, drive_episodes, make_operator

    help_line = HELP_TAKEOVER if novice is not None else HELP_DRIVE
    for name, spec, (kind, p_u) in zip(plan.operators, plan.inputs, plan.kinds, strict=True):
        op = make_operator(kind, p_u, log=warn)
        task = OperatorTask(track, op, name, window=window, pacer=pacer,
                            hud={"input": spec, "help": help_line if kind != "virtual"
                                 else "virtual operator"})
        opt = DriveOptions(name=name, input=spec if kind != "gamepad" or
                           op.kind == "gamepad" else "keyboard", episodes=plan.episodes,
                           seed=plan.seed, round=rnd, policy=str(policy) if policy else None,
                           method=plan.method, save_to=plan.out)
        got = drive_episodes(task, novice, ds, opt, log=log)
        if len(got) < plan.episodes:
            return True
    return False


def _round_record(rnd: int, ds: Any, first: int, policy: Path | None) -> dict[str, Any]:
    """The round's entry of ``rounds.json``: the policy that drove, the person's effort and the
    outcomes of the episodes recorded since rollout index ``first``."""
    from megadagger.humans import effort

    new_ids = [int(r["rollout_id"]) for r in ds.rollouts[first:]]
    rec: dict[str, Any] = {"round": rnd, "policy": str(policy) if policy else None,
                           **effort(ds, new_ids)}
    outc: dict[str, int] = {}
    for r in ds.rollouts[first:]:
        outc[str(r["outcome"])] = outc.get(str(r["outcome"]), 0) + 1
    rec["driven_outcomes"] = outc
    return rec


def _evaluate_round(novice: Any, track: Any, rnd: int, plan: DriveRounds,
                    log: Callable[[str], None]) -> dict[str, Any]:
    """Evaluate the round's novice on ``plan.eval_episodes`` episodes (seed ``plan.seed + 1``)."""
    from megadagger.scenarios import PolicyController, evaluate

    ev = evaluate(PolicyController(novice), track, n=plan.eval_episodes, seed=plan.seed + 1)
    log(f"round {rnd + 1}: novice overtakes {ev.rates['overtake']:.2f}, "
        f"collides {ev.rates['collision']:.2f} on {plan.eval_episodes} episodes")
    return ev.to_json() | {"seed": plan.seed + 1}


def train_round(ds: Any, method: str, seed: int, rdir: Path, policy_dir: Path,
                updates_per_round: int | None) -> Any:
    """Continue the offline replay of ``ds`` (a :class:`TrainingRun` in ``rdir``: its
    checkpoints and log) and save the novice."""
    from megadagger.experiments.training_run import TrainingRun
    from megadagger.humans import OperatorTask
    from megadagger.il import prepare_method
    from megadagger.il.offline import recorded_rollouts, run_offline_training

    overrides = {} if updates_per_round is None else {"updates_per_round": updates_per_round}
    cfg = prepare_method(method, overrides, task=OperatorTask,  # racing gate, recorded
                         rollouts=len(recorded_rollouts(ds)))
    run = TrainingRun(rdir)
    run.begin({"method": method, "offline": True, "seed": seed,
               "method_config": cfg.to_json()}, resume=True)
    from megadagger.car import ObservationSpec

    with run.logging() as cb:
        res = run_offline_training(ds, cfg, seed, checkpoint_dir=run.checkpoint_dir,
                                   checkpoint_every=10**9, resume=True, callback=cb,
                                   policy_kwargs={"obs_spec": ObservationSpec().to_json()})
    res.policy.save(policy_dir)
    res.policy.eval()
    return res.policy
