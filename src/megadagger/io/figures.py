"""Figures written to disk in one way: whole, durably, or not at all (an error naming the path)."""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from pathlib import Path
from typing import Any

__all__ = ["save_figure"]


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
