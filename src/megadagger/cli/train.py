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

import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import typer
from rich.console import Console

from megadagger.cli.common import (
    check_device,
    check_finite,
    check_out_dir,
    fail,
    json_default,
    json_safe,
)
from megadagger.experiments.provenance import provenance
from megadagger.experts.lane_switcher import DEFAULT_EXPERT_SEEDS
from megadagger.tracks.builtin import DEFAULT_TRACK

console = Console()

METHOD_NAMES = ("bc", "dagger", "hg-dagger", "hg-dagger-filter", "hg-dagger-random-trunc",
                "mega-dagger")
# config fields that must match for a resume (the rollout count may grow)
_RESUME_KEYS = ("method", "track", "expert_seeds", "p_undesired", "seed")


def _provenance() -> dict[str, Any]:
    p = provenance()
    return {"versions": {"python": p["python"], **p["versions"]}, "git_commit": p["git_commit"]}


def _read_config(path: Path) -> dict[str, Any] | None:
    """The previous run's config.json, or None (with a warning) if it is missing or unreadable."""
    import warnings

    if not path.exists():
        return None
    try:
        old = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        warnings.warn(f"{path}: not readable JSON ({e}); it will be rewritten (the checkpoint "
                      "still guards the method, seed and configuration)", stacklevel=2)
        return None
    if not isinstance(old, dict):
        warnings.warn(f"{path}: not a JSON object; it will be rewritten", stacklevel=2)
        return None
    return old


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


def train_cmd(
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
    device: str = typer.Option("cpu", "--device", callback=check_device,
                               help="Torch device for training: cpu, cuda, cuda:N or mps."),
    resume: bool = typer.Option(True, "--resume/--no-resume",
                                help="Continue from OUT/checkpoints if present."),
    dataset: Path | None = typer.Option(None, "--dataset",  # noqa: B008
                                        help="Train offline from a recording (drive or "
                                        "import-bag) instead of collecting rollouts."),
    eval_episodes: int = typer.Option(100, "--eval-episodes", min=1,
                                      help="With --dataset and --track: evaluation episodes."),
) -> None:
    """Train a novice with BC, DAgger, HG-DAgger(+filter) or MEGA-DAgger on the racing task."""
    if dataset is not None:
        from megadagger.cli.train_offline import train_offline

        train_offline(dataset, method, out, seed, track, updates_per_round, checkpoint_every,
                      resume, device, eval_episodes)
        return
    track = DEFAULT_TRACK if track is None else track
    from megadagger.experiments.rolloutlog import resume_rollout_log, trim_rollout_log
    from megadagger.il import (
        METHODS,
        Relabel,
        Status,
        config_for_task,
        find_checkpoint,
        run_training,
    )
    from megadagger.scenarios.task import RacingTask

    if method not in METHODS:
        raise typer.BadParameter(f"unknown method {method!r}; choose from "
                                 f"{', '.join(sorted(METHODS))}", param_hint="--method")
    seeds = _parse_seeds(expert_seeds, experts)
    from megadagger.cli.evaluate import load_track_or_exit, track_expert_settings

    tr = load_track_or_exit(track)
    expert_kw, _ = track_expert_settings(tr)
    from megadagger.tracks.settings import track_settings

    settings = list(track_settings(tr).values())  # validated by track_expert_settings above
    overrides: dict[str, Any] = {"device": device}
    for st in settings:  # per-track training values (e.g. the filter threshold on the paper's maps)
        if st.key.startswith("training."):
            overrides[st.key.split(".", 1)[1]] = st.value
    for st in settings:
        console.print(f"track setting {st.key} = {st.value:g} (default {st.default:g}; {st.source})")
    if updates_per_round is not None:
        overrides["updates_per_round"] = updates_per_round
    cfg = config_for_task(METHODS[method].with_(**overrides), RacingTask)  # resolved, recorded

    out.mkdir(parents=True, exist_ok=True)
    ck_dir = out / "checkpoints"
    log = out / "log.jsonl"
    cfg_path = out / "config.json"
    track_id = str(tr.source) if tr.source is not None else tr.name
    config = {
        "method": method, "track": track_id, "rollouts": rollouts, "expert_seeds": list(seeds),
        "p_undesired": p_undesired, "seed": seed, "checkpoint_every": checkpoint_every,
        "method_config": cfg.to_json(), "track_settings": [st.to_json() for st in settings],
        **_provenance(),
        "command": sys.argv, "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    start = 0
    # the newest intact checkpoint (a broken newer one is skipped with a warning)
    ck = find_checkpoint(ck_dir) if resume else None
    if ck is not None:
        old = _read_config(cfg_path)
        if old is not None:
            for key in _RESUME_KEYS:
                if old.get(key) != config[key]:
                    fail(f"{out} holds a run with {key} = {old.get(key)!r}, not "
                         f"{config[key]!r}; use another --out or --no-resume to start over")
            now = json.loads(json.dumps(json_safe(config["method_config"]), default=json_default))
            if old.get("method_config") != now:
                fail(f"{out} holds a run with another method configuration (e.g. "
                     "--updates-per-round); use another --out or --no-resume")
            config["resumed_from"] = old.get("started")
        start = ck.rollouts_done
        if start > rollouts:
            fail(f"{out} already has {start} rollouts, more than --rollouts {rollouts}")
        resume_rollout_log(log, ck.history, lambda h: {**h, "wall_s": None},
                           lambda r: json.dumps(json_safe(r), default=json_default))
        console.print(f"resuming {out} from rollout {start}")
    elif not resume:
        for p in (ck_dir, log, out / "dataset.parquet", out / "policy"):
            if p.is_dir():
                shutil.rmtree(p)
            elif p.exists():
                p.unlink()
    else:
        trim_rollout_log(log, 0)
    cfg_path.write_text(json.dumps(json_safe(config), indent=2, default=json_default) + "\n")

    task = RacingTask(tr, p_undesired=p_undesired, expert_seeds=seeds, **expert_kw)
    t_last = [time.perf_counter()]
    log_f = log.open("a")
    progress = None
    bar = None
    if sys.stdout.isatty():
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

        progress = Progress("[progress.description]{task.description}", BarColumn(),
                            MofNCompleteColumn(), TimeRemainingColumn(), console=console)
        progress.start()
        bar = progress.add_task(f"{method} on {tr.name}", total=rollouts, completed=start)
    counts: dict[str, int] = {}

    def callback(done: int, policy, record: dict[str, Any]) -> None:
        now = time.perf_counter()
        rec = dict(record)
        rec["wall_s"] = now - t_last[0]
        t_last[0] = now
        log_f.write(json.dumps(json_safe(rec), default=json_default) + "\n")
        log_f.flush()
        oc = str(record.get("outcome"))
        counts[oc] = counts.get(oc, 0) + 1
        if progress is not None:
            progress.update(bar, completed=done)
        elif done % checkpoint_every == 0 or done == rollouts:
            console.print(f"rollout {done}/{rollouts}  kept samples {record['dataset_kept']}  "
                          f"last loss {record['loss']:.4g}")

    t0 = time.perf_counter()
    try:
        res = run_training(task, cfg, rollouts, seed, checkpoint_dir=ck_dir,
                           checkpoint_every=checkpoint_every, resume=resume, callback=callback)
    finally:
        log_f.close()
        if progress is not None:
            progress.stop()
    wall = time.perf_counter() - t0
    res.dataset.save(out / "dataset.parquet")
    res.policy.save(out / "policy")

    ds = res.dataset
    status = ds.column("status")
    relabel = ds.column("relabel")
    summary = {s.name.lower(): int((status == s).sum()) for s in Status}
    summary["replaced_conflict"] = int((relabel == Relabel.CONFLICT).sum())
    outcomes: dict[str, int] = {}
    for r in ds.rollouts:
        outcomes[str(r.get("outcome"))] = outcomes.get(str(r.get("outcome")), 0) + 1
    console.print(f"{method}: {rollouts - start} rollouts in {wall:.1f} s; {len(ds)} samples "
                  f"recorded, {summary['kept']} kept")
    console.print("samples: " + ", ".join(f"{k} {v}" for k, v in summary.items()))
    console.print("rollout outcomes: " + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())))
    console.print(f"wrote {out / 'policy'}, {out / 'dataset.parquet'}, {log}")


def register(app: typer.Typer) -> None:
    """Add the ``train`` command to the main app."""
    app.command("train")(train_cmd)
