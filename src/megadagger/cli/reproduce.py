"""``megadagger reproduce`` and ``megadagger report``."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from megadagger.cli.common import check_out_dir, print_error
from megadagger.experiments import DEFAULT_EXPERIMENTS, ProtocolError, builtin_protocols, reproduce
from megadagger.experiments.runner import UnitFailed
from megadagger.tracks import MapError, TrackError


def _headline(rows, console: Console) -> None:
    from megadagger.experiments.results import headline_table

    table = Table(title="Method comparison: best checkpoint (mean over trials, 95% CI)")
    for col in ("track", "method", "checkpoint", "trials", "overtake rate", "collision rate"):
        table.add_column(col, no_wrap=True)
    head = headline_table(rows)
    for r in head:
        table.add_row(r["track"], r["method"], str(r["checkpoint"]), str(r["trials"]),
                      f"{r['overtake']:.2f} [{r['overtake_lo']:.2f}, {r['overtake_hi']:.2f}]",
                      f"{r['collision']:.2f} [{r['collision_lo']:.2f}, {r['collision_hi']:.2f}]")
    if head:
        console.print(table)
        console.print(f"CI: {head[0]['ci']}. The checkpoint is picked on these same episodes, so its "
                      "rate is optimistic; the report also gives the final checkpoint's.")


_EXPERIMENT_HELP = (f"Experiment(s) to run: {', '.join(builtin_protocols())}, or a protocol YAML path. "
                    "Repeatable.")


def register(app: typer.Typer) -> None:
    @app.command("reproduce")
    def reproduce_cmd(
        experiment: list[str] = typer.Option(
            list(DEFAULT_EXPERIMENTS), "--experiment", "-e",
            help=_EXPERIMENT_HELP),
        profile: str = typer.Option("quick", help="quick (minutes on 2 cores), paper (full scale), or a profile the protocol defines."),
        tracks: list[str] = typer.Option(None, "--tracks", "-t", help="Override the protocol's tracks: built-in names or F1TENTH directories. Repeatable."),
        out: Path = typer.Option(..., "--out", "-o", callback=check_out_dir, help="Results directory (created)."),
        workers: int = typer.Option(None, min=1, help="Parallel worker processes (default: all cores)."),
        ray_address: str = typer.Option(None, "--ray-address", help="Run units as Ray tasks: a cluster address, or 'local' to start a local Ray instance."),
        resume: bool = typer.Option(False, "--resume", help="Continue a previous run in --out without recomputing finished units."),
        report: bool = typer.Option(True, "--report/--no-report", help="Write report.md/report.html when done."),
    ) -> None:
        """Reproduce the paper's experiments (default: method-comparison + experts-table) and print the headline table."""
        console = Console(width=max(Console().width, 110))
        t0 = time.time()
        try:
            tables = reproduce(experiment, profile=profile, tracks=tracks or None, out=out,
                               workers=workers, ray_address=ray_address, resume=resume)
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
        _headline(tables["results"], console)

    @app.command("report")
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
