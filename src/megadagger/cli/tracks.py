"""``megadagger tracks``: list, show and generate tracks."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from megadagger.cli.common import (
    DPI_HELP,
    check_dpi,
    check_finite,
    check_image_size,
    check_out_dir,
    check_out_file,
)

tracks_app = typer.Typer(help="Built-in tracks, F1TENTH track files and the track generator.", no_args_is_help=True)
console = Console()


def register(app: typer.Typer) -> None:
    """Add the ``tracks`` command group to the main app."""
    app.add_typer(tracks_app, name="tracks")


def _summary_row(name: str, summary: dict[str, float], default: bool) -> list[str]:
    lanes = int(summary["n_lanes"])
    speeds = ", ".join(f"{summary[f'lane{k}_speed_mean']:.2f}/{summary[f'lane{k}_speed_min']:.2f}" for k in range(lanes))
    return [name + (" (default)" if default else ""), f"{summary['length_m']:.1f}", f"{summary['width_mean_m']:.2f}",
            f"{summary['min_radius_m']:.2f}", str(lanes), speeds]


@tracks_app.command("list")
def list_cmd() -> None:
    """List the built-in tracks with their measured figures."""
    from megadagger.tracks import DEFAULT_TRACK, builtin_names, load_track

    table = Table(title="Built-in tracks")
    for col in ("name", "lap m", "width m", "min radius m", "lanes", "lane speed mean/min m/s"):
        table.add_column(col)
    for name in builtin_names():
        table.add_row(*_summary_row(name, load_track(name).summary(), name == DEFAULT_TRACK))
    console.print(table)


@tracks_app.command("show")
def show_cmd(
    name_or_path: str = typer.Argument(..., help="Built-in name, F1TENTH track directory or map YAML."),
    out: Path = typer.Option(Path("track.png"), "--out", "-o", callback=check_out_file,  # noqa: B008
                             help="PNG to write."),
    dpi: int = typer.Option(110, "--dpi", callback=check_dpi,
                            help=f"Figure resolution (10 inches wide; {DPI_HELP})."),
) -> None:
    """Draw the map, the centerline and the lanes coloured by speed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.collections import LineCollection

    from megadagger.tracks import load_track

    track = load_track(name_or_path)  # TrackError -> one-line error (cli.common)
    occ = track.map
    ox, oy, _ = occ.origin
    pts = np.vstack([track.centerline.xy] + [ln.xy for ln in track.lanes])
    lo, hi = pts.min(axis=0) - 3.0, pts.max(axis=0) + 3.0
    extent = (ox, ox + occ.width * occ.resolution, oy, oy + occ.height * occ.resolution)
    figsize = (10.0, 10 * float(hi[1] - lo[1]) / float(hi[0] - lo[0]) + 0.8)
    check_image_size("--dpi", *figsize, dpi)
    fig, ax = plt.subplots(figsize=figsize)
    ax.imshow(np.where(occ.occupied, 0.0, 1.0), origin="lower", cmap="gray", extent=extent, vmin=0, vmax=1,
              interpolation="nearest")
    cl = np.vstack([track.centerline.xy, track.centerline.xy[:1]])
    ax.plot(cl[:, 0], cl[:, 1], "--", color="0.5", lw=0.8, label="centerline")
    vmin = min(float(ln.speed.min()) for ln in track.lanes)
    vmax = max(float(ln.speed.max()) for ln in track.lanes)
    lc = None
    for ln in track.lanes:
        xy = np.vstack([ln.xy, ln.xy[:1]])
        segs = np.stack([xy[:-1], xy[1:]], axis=1)
        lc = LineCollection(segs, cmap="viridis", norm=plt.Normalize(vmin, vmax), linewidths=2.0)
        lc.set_array(ln.speed)
        ax.add_collection(lc)
    lane0 = track.lane(0)
    ax.annotate("", xy=lane0.xy[8], xytext=lane0.xy[0], arrowprops={"arrowstyle": "->", "color": "red", "lw": 2})
    ax.plot(*lane0.xy[0], "o", color="red", label="start (lane 0, s = 0)")
    if lc is not None:
        fig.colorbar(lc, ax=ax, label="lane speed (m/s)", shrink=0.7)
    s = track.summary()
    ax.set_title(f"{track.name}: lap {s['length_m']:.1f} m, width {s['width_mean_m']:.2f} m, "
                 f"{track.n_lanes} lanes")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper right", fontsize=8)
    from megadagger.io.figures import save_figure

    save_figure(fig, out, dpi=dpi, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    console.print(f"wrote {out}")


@tracks_app.command("generate")
def generate_cmd(
    seed: int = typer.Option(0, min=0, help="Random seed."),
    length: float = typer.Option(160.0, callback=check_finite, help="Lap length in m (150-500)."),
    out: Path = typer.Option(..., "--out", "-o", callback=check_out_dir,  # noqa: B008
                             help="Directory to write the F1TENTH files into."),
    width: float = typer.Option(3.0, callback=check_finite, help="Corridor width wall to wall, m."),
    min_radius: float = typer.Option(2.0, callback=check_finite,
                                     help="Minimum centerline radius, m."),
    direction: str = typer.Option("ccw", help="Driving direction: ccw or cw."),
    name: str | None = typer.Option(None, help="Track name (default gen-s<seed>-<length>m)."),
) -> None:
    """Generate a track and write it in F1TENTH form."""
    from megadagger.tracks import export_track, generate_track

    track = generate_track(seed, length, width, min_radius, direction, name)
    export_track(track, out)
    table = Table(title=f"Generated {track.name} (attempt {track.meta['attempt']})")
    for col in ("name", "lap m", "width m", "min radius m", "lanes", "lane speed mean/min m/s"):
        table.add_column(col)
    table.add_row(*_summary_row(track.name, track.summary(), False))
    console.print(table)
    console.print(f"wrote {out}")
