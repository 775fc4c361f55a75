"""``megadagger export-dataset`` / ``import-dataset``: recordings as standard (Minari) datasets."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console

from megadagger.cli.common import check_out_dir, check_out_file, fail

console = Console()


def _default_id(path: Path) -> str:
    stem = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in path.stem) or "recording"
    return f"megadagger/overtaking/{stem}-v0"


def export_dataset_cmd(
    dataset: Path = typer.Argument(..., help="Recording (Parquet dataset) to export."),  # noqa: B008
    fmt: str = typer.Option("minari", "--format", help="Output format: minari."),
    out: Path = typer.Option(..., "--out", "-o", callback=check_out_dir,  # noqa: B008
                             help="Root directory (MINARI_DATASETS_PATH)."),
    dataset_id: str | None = typer.Option(None, "--dataset-id",
                                          help="Minari id (default megadagger/overtaking/"
                                          "<file stem>-v0)."),
) -> None:
    """Export a recording as a Minari dataset (load with MINARI_DATASETS_PATH=OUT)."""
    from megadagger.il import Dataset, DatasetError
    from megadagger.io.minari_io import MinariError, export_minari

    if fmt != "minari":
        fail(f"--format {fmt!r}: only 'minari' is supported")
    try:
        ds = Dataset.load(dataset)
        did = dataset_id or _default_id(dataset)
        path = export_minari(ds, out, did)
    except (DatasetError, MinariError) as e:
        fail(str(e))
    console.print(f"wrote Minari dataset {did!r} ({len(ds.rollouts)} episodes, {len(ds)} steps) "
                  f"to {path}; load it with MINARI_DATASETS_PATH={out} and "
                  f"minari.load_dataset({did!r})")


def import_dataset_cmd(
    root: Path = typer.Argument(..., help="Minari root directory (MINARI_DATASETS_PATH)."),  # noqa: B008
    dataset_id: str = typer.Option(..., "--dataset-id", help="Minari dataset id."),
    fmt: str = typer.Option("minari", "--format", help="Input format: minari."),
    out: Path = typer.Option(..., "--out", "-o", callback=check_out_file,  # noqa: B008
                             help="Parquet dataset to write."),
) -> None:
    """Import a Minari dataset (one exported by export-dataset, or any Box-space one)."""
    from megadagger.io.minari_io import MinariError, import_minari

    if fmt != "minari":
        fail(f"--format {fmt!r}: only 'minari' is supported")
    if out.exists():
        fail(f"{out} exists; choose another --out")
    try:
        ds = import_minari(root, dataset_id)
    except MinariError as e:
        fail(str(e))
    ds.save(out)
    console.print(f"wrote {out}: {len(ds.rollouts)} rollouts, {len(ds)} steps")


def register(app: typer.Typer) -> None:
    """Add ``export-dataset`` and ``import-dataset``."""
    app.command("export-dataset")(export_dataset_cmd)
    app.command("import-dataset")(import_dataset_cmd)
