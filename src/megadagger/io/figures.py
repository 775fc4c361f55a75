"""Figures written to disk in one way: whole, durably, or not at all (an error naming the path)."""

from __future__ import annotations

import contextlib
import math
import os
import stat
import tempfile
from pathlib import Path
from typing import Any

__all__ = ["MAX_ANIMATION_PIXELS", "MAX_DPI", "MAX_FRAME_PIXELS", "image_size_problem", "save_figure"]

MAX_DPI = 1200
"""Largest resolution (dots per inch) a command accepts for a figure or an animation."""
MAX_FRAME_PIXELS = 50_000_000
"""Largest image (or animation frame) in pixels, width x height: 50 MP is 200 MB as RGBA."""
MAX_ANIMATION_PIXELS = 1_000_000_000
"""Largest sum of pixels over the frames of an animation that is held in memory until it is
written (a GIF: matplotlib's pillow writer keeps every frame): 1 gigapixel is 4 GB as RGBA."""


def image_size_problem(width_in: float, height_in: float, dpi: float, frames: int = 1,
                       frames_in_memory: bool = False) -> str | None:
    """Why an image of ``width_in`` x ``height_in`` inches at ``dpi`` is too large, or ``None``.

    ``frames`` frames of that size are checked against :data:`MAX_ANIMATION_PIXELS` when
    ``frames_in_memory`` (all of them are held before the file is written). The message says the
    size in pixels and the largest resolution that fits.
    """
    if not (math.isfinite(dpi) and 0 < dpi <= MAX_DPI):
        return f"the resolution must be in (0, {MAX_DPI}] dpi, got {dpi:g}"
    if not (math.isfinite(width_in) and math.isfinite(height_in) and width_in > 0 and height_in > 0):
        return f"the figure would be {width_in:g} x {height_in:g} inches, not a finite positive size"
    w, h = int(round(width_in * dpi)), int(round(height_in * dpi))
    per_frame = w * h
    if per_frame > MAX_FRAME_PIXELS:
        fit = int(dpi * math.sqrt(MAX_FRAME_PIXELS / per_frame))
        return (f"the image would be {w} x {h} pixels ({per_frame / 1e6:.0f} MP) at {dpi:g} dpi, more "
                f"than the {MAX_FRAME_PIXELS / 1e6:.0f} MP allowed; at most {fit} dpi fits")
    total = per_frame * max(1, int(frames))
    if frames_in_memory and total > MAX_ANIMATION_PIXELS:
        fit = int(dpi * math.sqrt(MAX_ANIMATION_PIXELS / total))
        return (f"{frames} frames of {w} x {h} pixels at {dpi:g} dpi are {total / 1e9:.1f} gigapixels, "
                f"held in memory until the file is written (at most {MAX_ANIMATION_PIXELS / 1e9:.0f} gigapixel); "
                f"at most {fit} dpi fits, or render fewer seconds or frames per second")
    return None


def save_figure(fig: Any, path: str | os.PathLike[str], **savefig_kwargs: Any) -> Path:
    """Write the matplotlib figure ``fig`` to ``path`` atomically; returns ``path``.

    The image goes to a temporary file in the same folder, is flushed and ``fsync``-ed, then
    renamed over ``path``: a full disk, a missing permission or a kill leaves the previous file
    (or none) and no partial image, and the ``OSError`` propagates (the command line prints it as
    one ``error:`` line naming the path). A path that exists and is not a regular file (a device
    such as ``/dev/full``, a pipe) is written in place, never replaced, and its write errors
    propagate too. The format is taken from the suffix unless ``format=`` is given.
    """
    path = Path(path)
    try:
        return _save(fig, path, savefig_kwargs)
    except OSError as exc:
        temporary = exc.filename is not None and Path(exc.filename).name.startswith(f".{path.name}.")
        if exc.filename is None or temporary:  # name the file the figure was going to
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
        raise


def _save(fig: Any, path: Path, savefig_kwargs: dict[str, Any]) -> Path:
    kwargs = dict(savefig_kwargs)
    kwargs.setdefault("format", path.suffix.lstrip(".").lower() or "png")
    try:
        special = not stat.S_ISREG(os.stat(path).st_mode)
    except FileNotFoundError:
        special = False
    if special:
        with open(path, "wb") as f:
            fig.savefig(f, **kwargs)
            f.flush()
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            fig.savefig(f, **kwargs)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes it private; an image is for reading
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return path
