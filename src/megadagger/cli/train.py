"""``megadagger train``: train a novice on the overtaking scenario with one of the methods.

Writes into ``--out``:

* ``config.json``: the resolved method configuration, track, experts, seed, package versions and
  the git commit (if the package runs from a checkout);
* ``log.jsonl``: one JSON record per rollout (expert, outcome, steps, recorded/kept samples, loss,
  resolver summary, wall time);
* ``checkpoints/``: atomic checkpoints every ``--checkpoint-every`` rollouts (and at the end);
* ``dataset.parquet`` and ``policy/`` at the end.

A killed run resumes from its latest checkpoint when the same command is run again (``--resume``,
the default); rollouts logged after that checkpoint are dropped from the log and replayed, so the
result equals an uninterrupted run. ``--no-resume`` starts over and deletes the previous run's
checkpoints and log.
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import typer
from rich.console import Console

from megadagger.cli.common import (
    HEAD_THREADS_HELP,
    apply_head_threads,
    check_device,
    check_finite,
    check_out_dir,
    fail,
    warn_ignored,
)
from megadagger.experts.lane_switcher import DEFAULT_EXPERT_SEEDS
from megadagger.il.methods import METHODS
from megadagger.tracks.builtin import DEFAULT_TRACK

console = Console()

METHOD_NAMES = tuple(METHODS)


def _parse_seeds(text: str | None, experts: int) -> tuple[int, ...]:
    if text is None:
        if not 1 <= experts <= len(DEFAULT_EXPERT_SEEDS):
            raise typer.BadParameter(
                f"with the default expert seeds --experts must be in 1..{len(DEFAULT_EXPERT_SEEDS)}"
                f", got {experts}; give --expert-seeds for more", param_hint="--experts")
        return DEFAULT_EXPERT_SEEDS[:experts]
    try:
        seeds = tuple(int(s) for s in text.split(",") if s.strip() != "")
    except ValueError:
        raise typer.BadParameter(f"{text!r}: expected comma-separated integers",
                                 param_hint="--expert-seeds") from None
    if any(s < 0 for s in seeds):
        raise typer.BadParameter(f"{text!r}: expert seeds must be >= 0", param_hint="--expert-seeds")
    if len(seeds) != experts:
        raise typer.BadParameter(f"{len(seeds)} seeds given for --experts {experts}",
                                 param_hint="--expert-seeds")
    return seeds


SCHEDULES = ("round-robin", "single", "blocks")


def _check_schedule(value: str | None) -> str | None:
    if value is not None and value not in SCHEDULES:
        raise typer.BadParameter(f"{value!r}: choose one of {', '.join(SCHEDULES)}")
    return value


def train_cmd(
    ctx: typer.Context,
    method: str = typer.Option("mega-dagger", "--method", "-m",
                               help=f"One of: {', '.join(METHOD_NAMES)}."),
    track: str | None = typer.Option(None, "--track", "-t",
                                     help="Built-in name, F1TENTH track directory or map YAML "
                                     f"(default {DEFAULT_TRACK}; with --dataset: evaluate there)."),
    rollouts: int = typer.Option(1000, "--rollouts", "-n", min=1, help="Number of rollouts."),
    experts: int = typer.Option(5, "--experts", min=1, help="Number of imperfect experts."),
    expert_seeds: str | None = typer.Option(None, "--expert-seeds",
                                            help="Comma-separated expert seeds (default: the "
                                            "paper's 5392,6313,5065,7682,4864)."),
    p_undesired: float = typer.Option(0.5, "--p-undesired", min=0.0, max=1.0,
                                      callback=check_finite, help="P(U) of every expert."),
    seed: int = typer.Option(0, "--seed", min=0, help="Run seed (init, minibatches, episodes)."),
    out: Path = typer.Option(..., "--out", "-o", callback=check_out_dir,  # noqa: B008
                             help="Run directory."),
    checkpoint_every: int = typer.Option(100, "--checkpoint-every", min=1,
                                         help="Checkpoint every k rollouts."),
    updates_per_round: int | None = typer.Option(None, "--updates-per-round", min=1,
                                                 help="Adam steps per training round "
                                                 "(default: the method's, 1000)."),
    schedule: str | None = typer.Option(None, "--schedule", callback=_check_schedule,
                                        help="Which expert supervises each rollout: round-robin, single or blocks (default: "
                                        "the method's: all in turn for mega-dagger, expert 0 "
                                        "for the single-expert baselines)."),
    device: str = typer.Option("cpu", "--device", callback=check_device,
                               help="Torch device for training: cpu, cuda, cuda:N or mps."),
    resume: bool = typer.Option(True, "--resume/--no-resume",
                                help="Continue from OUT/checkpoints if present."),
    dataset: Path | None = typer.Option(None, "--dataset",  # noqa: B008
                                        help="Train offline from a recording (drive or "
                                        "import-bag) instead of collecting rollouts."),
    eval_episodes: int = typer.Option(100, "--eval-episodes", min=1,
                                      help="With --dataset and --track: evaluation episodes."),
    head_threads: int | None = typer.Option(None, "--head-threads", min=1, help=HEAD_THREADS_HELP),
) -> None:
    """Train a novice on the racing task with any method of the learning core (see --method)."""
    apply_head_threads(head_threads)
    if dataset is not None:
        from megadagger.cli.train_offline import train_offline

        warn_ignored(ctx, ["rollouts", "experts", "expert_seeds", "p_undesired", "schedule"],
                     "with --dataset (it sets the live collection of rollouts)")
        if track is None:
            warn_ignored(ctx, ["eval_episodes"], "with --dataset and no --track (nothing is evaluated)")

        train_offline(dataset, method, out, seed, track, updates_per_round, checkpoint_every,
                      resume, device, eval_episodes)
        return
    warn_ignored(ctx, ["eval_episodes"], "without --dataset (a live run does not evaluate its novice)")
    track = DEFAULT_TRACK if track is None else track
    from megadagger.experiments.training_run import TrainingRun
    from megadagger.il import CheckpointError, check_resumable, run_training
    from megadagger.scenarios.task import RacingTask

    if method not in METHOD_NAMES:
        raise typer.BadParameter(f"unknown method {method!r}; choose from "
                                 f"{', '.join(METHOD_NAMES)}", param_hint="--method")
    seeds = _parse_seeds(expert_seeds, experts)
    from megadagger.cli.evaluate import load_track_or_exit, track_expert_settings

    tr = load_track_or_exit(track)
    expert_kw, _ = track_expert_settings(tr)
    cfg, settings = _method_config(method, tr, rollouts, device, updates_per_round, schedule)
    if cfg.experts == "single" and experts > 1:
        console.print(f"{method} learns from expert 0 only (seed {seeds[0]}); --schedule "
                      "round-robin lets it learn from all of them")

    track_id = str(tr.source) if tr.source is not None else tr.name
    run_info = {"track": track_id, "expert_seeds": list(seeds), "p_undesired": p_undesired}
    config = {
        "method": method, **run_info, "rollouts": rollouts, "seed": seed,
        "checkpoint_every": checkpoint_every, "method_config": cfg.to_json(),
        "track_settings": [st.to_json() for st in settings], "command": sys.argv,
    }
    run = TrainingRun(out)
    try:
        start = run.begin(config, resume=resume, outputs=("dataset.parquet", "policy"),
                          check=lambda ck: check_resumable(ck, cfg, seed, rollouts, run_info))
    except CheckpointError as e:
        fail(f"{e}; use another --out or --no-resume to start over")
    if start:
        console.print(f"resuming {out} from rollout {start}")

    task = RacingTask(tr, p_undesired=p_undesired, expert_seeds=seeds, **expert_kw)
    t0 = time.perf_counter()
    with _rollout_progress(f"{method} on {tr.name}", rollouts, start, checkpoint_every) as on_rollout:
        try:
            with run.logging(on_rollout) as callback:
                res = run_training(task, cfg, rollouts, seed, checkpoint_dir=run.checkpoint_dir,
                                   checkpoint_every=checkpoint_every, resume=resume,
                                   callback=callback, run_info=run_info)
        except CheckpointError as e:
            fail(f"{e}; use another --out or --no-resume to start over")
    wall = time.perf_counter() - t0
    res.dataset.save(out / "dataset.parquet")
    res.policy.save(out / "policy")
    _print_summary(method, rollouts - start, wall, res.dataset)
    console.print(f"wrote {out / 'policy'}, {out / 'dataset.parquet'}, {run.log_path}")


def _method_config(method: str, tr: Any, rollouts: int, device: str, updates_per_round: int | None,
                   schedule: str | None) -> tuple[Any, list[Any]]:
    """The method's configuration for the racing task on track ``tr`` (per-track training values,
    e.g. the filter threshold on the paper's maps, then the command's options), and the track's
    settings, each printed. Exits with the error of a bad combination."""
    from megadagger.il import MethodConfigError, prepare_method
    from megadagger.scenarios.task import RacingTask
    from megadagger.tracks.settings import track_settings

    settings = list(track_settings(tr).values())  # validated by track_expert_settings before
    overrides: dict[str, Any] = {"device": device}
    for st in settings:
        if st.key.startswith("training."):
            overrides[st.key.split(".", 1)[1]] = st.value
    for st in settings:
        console.print(f"track setting {st.key} = {st.value:g} (default {st.default:g}; {st.source})")
    if updates_per_round is not None:
        overrides["updates_per_round"] = updates_per_round
    if schedule is not None:
        overrides["experts"] = schedule.replace("-", "_")
    try:
        cfg = prepare_method(method, overrides, task=RacingTask, rollouts=rollouts)
    except MethodConfigError as e:
        fail(str(e))
    return cfg, settings


@contextlib.contextmanager
def _rollout_progress(label: str, rollouts: int, start: int,
                      checkpoint_every: int) -> Iterator[Callable[[int, Any, dict[str, Any]], None]]:
    """A ``callback(done, policy, record)`` that shows the rollouts done: a progress bar on a
    terminal (stopped on exit), else a line every ``checkpoint_every`` rollouts and at the end."""
    progress = None
    bar = None
    if sys.stdout.isatty():
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

        progress = Progress("[progress.description]{task.description}", BarColumn(),
                            MofNCompleteColumn(), TimeRemainingColumn(), console=console)
        progress.start()
        bar = progress.add_task(label, total=rollouts, completed=start)

    def on_rollout(done: int, policy, record: dict[str, Any]) -> None:
        if progress is not None:
            progress.update(bar, completed=done)
        elif done % checkpoint_every == 0 or done == rollouts:
            console.print(f"rollout {done}/{rollouts}  kept samples {record['dataset_kept']}  "
                          f"last loss {record['loss']:.4g}")

    try:
        yield on_rollout
    finally:
        if progress is not None:
            progress.stop()


def _print_summary(method: str, rollouts: int, wall: float, ds: Any) -> None:
    """Print the run's samples by status (:func:`megadagger.experiments.units.dataset_summary`)
    and its rollouts' outcomes; ``rollouts`` run in this invocation, ``wall`` seconds."""
    from megadagger.experiments.units import dataset_summary, rollout_outcomes

    s = dataset_summary(ds)
    summary = {k.removeprefix("status_"): v for k, v in s.items() if k.startswith("status_")}
    summary["replaced_conflict"] = s["replaced"]
    console.print(f"{method}: {rollouts} rollouts in {wall:.1f} s; {len(ds)} samples "
                  f"recorded, {summary['kept']} kept")
    console.print("samples: " + ", ".join(f"{k} {v}" for k, v in summary.items()))
    outcomes = rollout_outcomes(ds)
    console.print("rollout outcomes: " + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())))


def register(app: typer.Typer) -> None:
    """Add the ``train`` command to the main app."""
    app.command("train")(train_cmd)
