"""``megadagger reproduce`` and ``megadagger report``."""

from __future__ import annotations

import json
import sys
import time
from enum import StrEnum
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from megadagger.cli.common import (
    HEAD_THREADS_HELP,
    apply_head_threads,
    check_out_dir,
    check_results_dir,
    print_error,
    warn_ignored,
)
from megadagger.experiments import DEFAULT_EXPERIMENTS, ProtocolError, builtin_protocols, reproduce
from megadagger.experiments.runner import UnitFailed
from megadagger.tracks import MapError, TrackError


def _headline(rows, console: Console, manifest: dict | None = None) -> None:
    """Print each method comparison's best / mean / final overtake rates per track and method
    (every experiment of kind ``method-comparison`` in ``manifest``; without one, the paper's).

    Tracks are shown by name; the number columns never shrink below their content (the name
    columns wrap instead), so no number is cut on a narrow terminal.
    """
    from megadagger.experiments.results import comparison_experiments

    for experiment in comparison_experiments(rows, manifest) or ["method-comparison"]:
        _headline_of(rows, console, experiment)


def _headline_of(rows, console: Console, experiment: str) -> None:
    """:func:`_headline` of one experiment (its name before each table unless it is the paper's)."""
    from megadagger.experiments.paper import track_labels
    from megadagger.experiments.report import METHOD_LABELS
    from megadagger.experiments.results import headline_table

    head = headline_table(rows, experiment)
    if not head:
        return
    where = "" if experiment == "method-comparison" else f"{experiment}, "
    held = all(r["selection"] == "held out" for r in head)
    labels = track_labels(sorted({r["track"] for r in head}))

    def ci(r, key: str) -> str:
        return f"{r[key]:.2f} [{r[key + '_lo']:.2f}, {r[key + '_hi']:.2f}]"

    for track in dict.fromkeys(r["track"] for r in head):
        sel = [r for r in head if r["track"] == track]
        trials = sorted({r["trials"] for r in sel})
        table = Table(title=f"{where}{labels[track]}: overtake rate, mean of {'/'.join(map(str, trials))} trial(s) [95% CI]",
                      title_justify="left")
        finals = sorted({r["final_checkpoint"] for r in sel})
        cols = ("method", "ckpt", "best" + (" (held out)" if held else ""), "coll.", "mean over ckpts",
                f"final ({'/'.join(map(str, finals))})")
        for i, col in enumerate(cols):
            # wrap (at a space, or fold) rather than crop: every digit stays on screen at any width
            table.add_column(col, overflow="fold", justify="left" if i == 0 else "right")
        for r in sel:
            table.add_row(METHOD_LABELS.get(r["method"], r["method"]), str(r["checkpoint"]), ci(r, "overtake"),
                          f"{r['collision']:.2f}", ci(r, "mean_overtake"),
                          ci(r, "final_overtake"))
        console.print(table)
    console.print(f"CI: {head[0]['ci']}. coll.: collision rate at the best checkpoint. " + (
        "Best: each trial scored at the checkpoint picked on the other trials (held out); 'ckpt' is the "
        "one picked on all trials." if held else
        "Best: picked on the same episodes that score it (one trial), so optimistic; compare the final "
        "checkpoint's."))


_EXPERIMENT_HELP = (f"Experiment(s) to run: {', '.join(builtin_protocols())}, or a protocol YAML path. "
                    "Repeatable.")


class Fidelity(StrEnum):
    paper = "paper"
    authors_code = "authors-code"


def reproduce_cmd(
    ctx: typer.Context,
    experiment: list[str] = typer.Option(
        list(DEFAULT_EXPERIMENTS), "--experiment", "-e",
        help=_EXPERIMENT_HELP),
    profile: str = typer.Option("quick", help="quick (minutes on 2 cores), paper (full scale), or a profile the protocol defines."),
    tracks: list[str] = typer.Option(None, "--tracks", "-t", help="Override the protocol's tracks: built-in names or F1TENTH directories. Repeatable."),
    out: Path = typer.Option(..., "--out", "-o", callback=check_out_dir, help="Results directory (created)."),
    workers: int = typer.Option(None, min=1, help="Parallel worker processes (default: all cores)."),
    head_threads: int = typer.Option(None, "--head-threads", min=1, help=HEAD_THREADS_HELP),
    ray_address: str = typer.Option(None, "--ray-address", help="Run units as Ray tasks: a cluster address, or 'local' to start a local Ray instance."),
    fidelity: Fidelity = typer.Option(None, "--fidelity", case_sensitive=False,
                                 help="paper: the paper's text (each protocol's default); authors-code: the "
                                      "authors' code wherever it differs (docs/experiments.md, Fidelity)."),
    resume: bool = typer.Option(False, "--resume", help="Continue a previous run in --out without recomputing finished units."),
    report: bool = typer.Option(True, "--report/--no-report", help="Write report.md/report.html when done."),
    keep_checkpoints: bool = typer.Option(
        False, "--keep-checkpoints",
        help="Keep every checkpoint's policy (needed to `megadagger rescore` them). By default a finished "
             "run keeps, per training unit, the final, the held-out best and its own best."),
) -> None:
    """Reproduce the paper's experiments (default: method-comparison + experts-table) and print the headline table."""
    console = Console()
    if ray_address is not None and ray_address != "local":
        warn_ignored(ctx, ["workers"], "with --ray-address of a cluster (the cluster sets the workers)")
    if not out.exists():
        warn_ignored(ctx, ["resume"], f"while {out} does not exist (a new run starts)")
    apply_head_threads(head_threads)
    t0 = time.time()
    try:
        tables = reproduce(experiment, profile=profile, tracks=tracks or None, out=out,
                           workers=workers, ray_address=ray_address, resume=resume,
                           fidelity=fidelity.value if fidelity is not None else None,
                           keep_checkpoints=keep_checkpoints)
    except (ProtocolError, FileExistsError, TrackError, MapError) as exc:
        print_error(str(exc))
        raise typer.Exit(2) from None
    except UnitFailed as exc:
        print_error(f"{exc}\nFinished units are kept; fix the cause and rerun with --resume. "
                    "The traceback follows.")
        raise
    console.print(f"results in {out} ({time.time() - t0:.0f} s)")
    if report:
        from megadagger.experiments.report import write_report

        path = write_report(out)
        console.print(f"report: {path}")
    mpath = Path(out) / "manifest.json"
    _headline(tables["results"], console, json.loads(mpath.read_text()) if mpath.exists() else None)



def rescore_cmd(
    results: Path = typer.Argument(..., exists=True, file_okay=False,
                                   help="A results directory whose training units kept their checkpoint policies."),
    out: Path = typer.Option(..., "--out", "-o", callback=check_out_dir,
                             help="Where the re-scored evaluations and rescore.md go (created; resumable)."),
    rule: list[str] = typer.Option(None, "--rule", "-r",
                                   help="Evaluation rule(s), cumulative towards the authors' scripts: paper, "
                                        "contact-ends, lidar-overtake, ittc-walls, slow-opponent, authors "
                                        "(default: all). Repeatable."),
    method: list[str] = typer.Option(None, "--method", "-m", help="Only these methods' units. Repeatable."),
    workers: int = typer.Option(1, min=1, help="Parallel worker processes."),
) -> None:
    """Evaluate every checkpoint of RESULTS again under other evaluation rules (no training) and
    write OUT/rescore.md: how much the evaluation alone moves each method's curve."""
    from megadagger.experiments.rescore import RULE_ORDER, RULES, rescore, write_rescore_report

    rules = tuple(rule) if rule else RULE_ORDER
    bad = [r for r in rules if r not in RULES]
    if bad:
        print_error(f"unknown --rule {bad[0]!r}; choose from {', '.join(RULE_ORDER)}")
        raise typer.Exit(2)
    try:
        rescore(results, out, rules, methods=tuple(method) if method else None, workers=workers)
    except ValueError as exc:
        print_error(str(exc))
        raise typer.Exit(2) from None
    print(write_rescore_report(out), file=sys.stdout)



def prune_cmd(
    results: Path = typer.Argument(..., exists=True, file_okay=False, callback=check_results_dir,
                                   help="A results directory written by `megadagger reproduce`."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Only list what would be removed."),
) -> None:
    """Remove the checkpoint policies of RESULTS' finished training units that are neither the final,
    the held-out best nor the unit's own best (evaluations, tables and reports stay)."""
    from megadagger.experiments.weights import prune_checkpoint_policies

    s = prune_checkpoint_policies(results, dry_run=dry_run)
    kept = sum(len(v) for v in s.kept.values())
    verb = "would remove" if dry_run else "removed"
    print(f"{verb} {len(s.removed)} checkpoint policies ({s.bytes_removed / 1e6:.1f} MB) in "
          f"{len(s.kept)} training units; {kept} kept", file=sys.stdout)



def report_cmd(
    directory: Path = typer.Argument(..., exists=True, file_okay=False,
                                     help="A results directory written by `megadagger reproduce`."),
) -> None:
    """Write DIR/report.md and DIR/report.html (figures, tables beside the paper's numbers)."""
    from megadagger.experiments.report import write_report

    try:
        path = write_report(directory)
    except FileNotFoundError as exc:
        print_error(str(exc))
        raise typer.Exit(2) from None
    print(path, file=sys.stdout)


def register(app: typer.Typer) -> None:
    """Add ``reproduce``, ``rescore``, ``prune`` and ``report`` to ``app``."""
    app.command("reproduce")(reproduce_cmd)
    app.command("rescore")(rescore_cmd)
    app.command("prune")(prune_cmd)
    app.command("report")(report_cmd)
