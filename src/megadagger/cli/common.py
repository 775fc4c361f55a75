"""Small helpers shared by the command modules: JSON, argument checks, and error reporting.

Error reporting happens in one place: :func:`install_error_handler` wraps every command so that

* an exception of a *user-error* type (:func:`user_error_types`: bad track/map/dataset/policy/
  bag/protocol/checkpoint files, bad scans) prints ``error: <message>`` on stderr, without a
  traceback, and exits with code 1; other exceptions are bugs and keep their traceback;
* warnings raised by the library while the command runs print as ``warning: <message>`` (once
  each) instead of Python's ``file:line: UserWarning: ...`` form.

Messages are printed as plain :class:`rich.text.Text`, never as console markup, so text in square
brackets (``[x, y, yaw]``) is printed as it is.

The argument checks (``check_*``) are typer callbacks: typer runs them while parsing, before the
command body, so an impossible argument is refused (exit code 2, the option named) before any file
is written.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, NoReturn

import typer
from rich.console import Console
from rich.text import Text

from megadagger.jsonable import json_default, json_safe  # re-exported: the CLI's JSON helpers

__all__ = [
    "DPI_HELP",
    "check_device",
    "check_dpi",
    "check_finite",
    "check_image_size",
    "check_out_dir",
    "check_out_file",
    "check_results_dir",
    "explicit_options",
    "fail",
    "install_error_handler",
    "json_default",
    "json_safe",
    "print_error",
    "print_warning",
    "user_error_types",
    "warn_ignored",
]

_err = Console(stderr=True, highlight=False)


# ------------------------------------------------------------------------------ messages

def print_error(message: str) -> None:
    """``error: <message>`` on stderr; the message is plain text (no markup), never wrapped."""
    _err.print(Text.assemble(("error: ", "bold red"), str(message)), soft_wrap=True)


def print_warning(message: str) -> None:
    """``warning: <message>`` on stderr; plain text, never wrapped."""
    _err.print(Text.assemble(("warning: ", "bold yellow"), str(message)), soft_wrap=True)


def fail(message: str, code: int = 1) -> NoReturn:
    """Print ``error: <message>`` and exit with ``code`` (a user's mistake: no traceback)."""
    print_error(message)
    raise typer.Exit(code)


def user_error_types() -> tuple[type[BaseException], ...]:
    """The exception types that report a user's mistake (bad input), not a bug."""
    from megadagger.deploy.drive import ScanError
    from megadagger.experiments.protocol import ProtocolError
    from megadagger.il.checkpoint import CheckpointError
    from megadagger.il.dataset import DatasetError
    from megadagger.il.policy import PolicyLoadError
    from megadagger.io.bags import BagError
    from megadagger.scenarios.controllers import NonFiniteCommandError
    from megadagger.tracks.errors import TrackError
    from megadagger.tracks.occupancy import MapError

    return (TrackError, MapError, DatasetError, PolicyLoadError, BagError, ProtocolError,
            CheckpointError, ScanError, NonFiniteCommandError)


@contextmanager
def _warnings_as_messages() -> Iterator[None]:
    seen: set[str] = set()

    def show(message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ANN001
        text = str(message)
        if text not in seen:
            seen.add(text)
            print_warning(text)

    with warnings.catch_warnings():
        warnings.simplefilter("always")
        # third-party deprecation chatter is not the user's business
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        warnings.filterwarnings("ignore", category=FutureWarning)
        warnings.showwarning = show
        yield


_OS_CAUSES = ("No space left on device", "Permission denied", "File too large", "Disk quota exceeded",
              "Read-only file system")


def os_error_message(exc: OSError) -> str:
    """``<path>: <reason>`` of an OS error, and what to do next."""
    where = exc.filename if exc.filename is not None else "a file"
    reason = exc.strerror or str(exc)
    return f"{where}: {reason}; free space or fix the permission, then run the command again (finished work is kept)"


def _os_cause(exc: BaseException) -> str | None:
    text = str(exc)
    return next((c for c in _OS_CAUSES if c in text), None)


def _guard(fn: Callable[..., Any]) -> Callable[..., Any]:
    if getattr(fn, "_megadagger_guarded", False):
        return fn

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        errors = user_error_types()
        with _warnings_as_messages():
            try:
                return fn(*args, **kwargs)
            except errors as exc:
                fail(str(exc))
            except OSError as exc:
                # disk full, permission denied, file too large, ...: one line naming the path; the
                # state on disk stays resumable (every write is atomic)
                fail(os_error_message(exc))
            except Exception as exc:
                if type(exc).__name__ == "SafetensorError" and _os_cause(exc):  # safetensors wraps OS errors
                    fail(f"{_os_cause(exc)} (writing weights); free space or fix the permission and resume")
                raise

    wrapper._megadagger_guarded = True  # type: ignore[attr-defined]
    return wrapper


def install_error_handler(app: typer.Typer) -> None:
    """Wrap every command of ``app`` (and of its sub-apps) with the user-error handler."""
    for info in app.registered_commands:
        if info.callback is not None:
            info.callback = _guard(info.callback)
    for group in app.registered_groups:
        if group.typer_instance is not None:
            install_error_handler(group.typer_instance)


# ------------------------------------------------------------------------ argument checks

def _param_hint(param: Any) -> str | None:
    opts = getattr(param, "opts", None)
    return " / ".join(opts) if opts else None


def check_finite(ctx: typer.Context, param: typer.CallbackParam, value: float | None) -> float | None:
    """Typer callback: a float option must be finite (``nan``/``inf`` pass ``min=``/``max=``)."""
    if value is not None and not math.isfinite(value):
        raise typer.BadParameter(f"must be a finite number, got {value!r}",
                                 param_hint=_param_hint(param))
    return value


def check_device(ctx: typer.Context, param: typer.CallbackParam, value: str | None) -> str | None:
    """Typer callback: a torch device this machine has: ``cpu``, ``cuda``, ``cuda:N`` or ``mps``."""
    if value is None:
        return value
    import torch

    hint = _param_hint(param)
    try:
        dev = torch.device(value)
    except (RuntimeError, TypeError, ValueError):
        raise typer.BadParameter(f"unknown device {value!r}; expected cpu, cuda, cuda:N or mps",
                                 param_hint=hint) from None
    if dev.type == "cpu":
        return value
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise typer.BadParameter(f"{value!r}: torch sees no CUDA device here; use cpu",
                                     param_hint=hint)
        n = torch.cuda.device_count()
        if dev.index is not None and not 0 <= dev.index < n:
            raise typer.BadParameter(f"{value!r}: this machine has {n} CUDA device(s) "
                                     f"(cuda:0..cuda:{n - 1})", param_hint=hint)
        return value
    if dev.type == "mps":
        if not torch.backends.mps.is_available():
            raise typer.BadParameter(f"{value!r}: torch sees no MPS device here; use cpu",
                                     param_hint=hint)
        return value
    raise typer.BadParameter(f"unsupported device {value!r}; expected cpu, cuda, cuda:N or mps",
                             param_hint=hint)


def _writable_dir(d: Path) -> bool:
    """Whether a file can be created in the existing directory ``d``: the permission bits, then
    a real try (an empty temporary file, removed at once), which also catches a read-only file
    system and the directories that refuse even the superuser (``/proc``)."""
    if not os.access(d, os.W_OK | os.X_OK):
        return False
    import tempfile

    try:
        fd, tmp = tempfile.mkstemp(prefix=".megadagger-write-check-", dir=d)
    except OSError:
        return False
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(tmp)
    return True


def _creatable(path: Path) -> str | None:
    """Why a directory ``path`` (not existing) cannot be created, or None if it can."""
    p = path.absolute()
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                return f"cannot be created: {parent} is a file, not a directory"
            if not _writable_dir(parent):
                return f"cannot be created: no permission to write in {parent}"
            return None
    return None


def check_out_dir(ctx: typer.Context, param: typer.CallbackParam, value: Path | None) -> Path | None:
    """Typer callback: an output *directory*: an existing directory or one that can be created."""
    if value is None:
        return value
    hint = _param_hint(param)
    if value.exists():
        if not value.is_dir():
            raise typer.BadParameter(f"{value} is an existing file; expected a directory "
                                     "(give a new or existing directory)", param_hint=hint)
        if not _writable_dir(value):
            raise typer.BadParameter(f"{value}: no permission to write in this directory",
                                     param_hint=hint)
        return value
    why = _creatable(value)
    if why is not None:
        raise typer.BadParameter(f"{value} {why}", param_hint=hint)
    return value


def check_out_file(ctx: typer.Context, param: typer.CallbackParam, value: Path | None) -> Path | None:
    """Typer callback: an output *file*: not an existing directory, its folder creatable."""
    if value is None:
        return value
    hint = _param_hint(param)
    if value.is_dir():
        raise typer.BadParameter(f"{value} is an existing directory; expected a file name",
                                 param_hint=hint)
    if value.exists() and not os.access(value, os.W_OK):
        raise typer.BadParameter(f"{value}: no permission to overwrite this file", param_hint=hint)
    parent = value.absolute().parent
    if parent.exists() and not parent.is_dir():
        raise typer.BadParameter(f"{value}: {parent} is a file, not a directory", param_hint=hint)
    if not parent.exists():
        why = _creatable(parent)
        if why is not None:
            raise typer.BadParameter(f"{value}: its folder {why}", param_hint=hint)
    elif not _writable_dir(parent):
        raise typer.BadParameter(f"{value}: no permission to write in {parent}", param_hint=hint)
    return value


def check_results_dir(ctx: typer.Context, param: typer.CallbackParam, value: Path | None) -> Path | None:
    """Typer callback: a results directory of ``megadagger reproduce`` (it holds ``manifest.json``)."""
    if value is not None and not (value / "manifest.json").is_file():
        raise typer.BadParameter(f"{value} is not a results directory of `megadagger reproduce` "
                                 "(it has no manifest.json)", param_hint=_param_hint(param) or "RESULTS")
    return value


# ---------------------------------------------------------------------------- image sizes

def _limits() -> tuple[int, int]:
    from megadagger.io.figures import MAX_DPI, MAX_FRAME_PIXELS

    return MAX_DPI, MAX_FRAME_PIXELS


DPI_HELP = (f"at most {_limits()[0]} dpi, and at most {_limits()[1] // 1_000_000} megapixels per "
            "image or frame")


def check_dpi(ctx: typer.Context, param: typer.CallbackParam, value: int | None) -> int | None:
    """Typer callback: a resolution in 10..``MAX_DPI`` dots per inch (``io.figures``)."""
    max_dpi, _ = _limits()
    if value is not None and not 10 <= value <= max_dpi:
        raise typer.BadParameter(f"must be in 10..{max_dpi} dpi, got {value}", param_hint=_param_hint(param))
    return value


def check_image_size(option: str, width_in: float, height_in: float, dpi: float, frames: int = 1,
                     frames_in_memory: bool = False) -> None:
    """Refuse (``typer.BadParameter`` naming ``option``, exit code 2) a figure of ``width_in`` x
    ``height_in`` inches at ``dpi`` (``frames`` of them) that is larger than
    :func:`megadagger.io.figures.image_size_problem` allows. Call it where the figure's size is
    known and before the work that the figure shows (an evaluation, a rollout)."""
    from megadagger.io.figures import image_size_problem

    why = image_size_problem(width_in, height_in, dpi, frames, frames_in_memory)
    if why is not None:
        raise typer.BadParameter(why, param_hint=option)


# ------------------------------------------------------------- options a mode does not use

def _option_name(ctx: Any, name: str) -> str:
    for p in ctx.command.params:
        if p.name == name:
            long = [o for o in p.opts if o.startswith("--")]
            return (long or p.opts)[0]
    raise KeyError(f"{ctx.command.name} has no parameter {name!r}")


def explicit_options(ctx: typer.Context, *names: str) -> list[str]:
    """Of the running command's parameters ``names`` (Python names, e.g. ``"p_undesired"``), the
    option strings (``--p-undesired``) the user set on the command line or through an environment
    variable (not left at their defaults), in the order given."""
    given = ("COMMANDLINE", "ENVIRONMENT")
    return [_option_name(ctx, n) for n in names
            if getattr(ctx.get_parameter_source(n), "name", None) in given]


def warn_ignored(ctx: typer.Context, names: list[str] | tuple[str, ...], because: str) -> list[str]:
    """Warn ``warning: --x has no effect <because>`` on stderr for each of the command's
    parameters ``names`` the user set, and return their option strings. ``because`` names the
    mode, e.g. ``"with --dataset"``. The one check for options that a mode does not use; a
    command calls it with its ``typer.Context`` before any work."""
    opts = explicit_options(ctx, *names)
    for opt in opts:
        print_warning(f"{opt} has no effect {because}")
    return opts


HEAD_THREADS_HELP = ("Threads that train an ensemble novice's heads side by side (EnsembleDAgger, "
                     "ThriftyDAgger; default: MEGADAGGER_HEAD_THREADS, else 1). The weights do not "
                     "depend on it; give each worker process this many cores.")


def apply_head_threads(threads: int | None) -> None:
    """Set ``MEGADAGGER_HEAD_THREADS`` for this process and the worker processes it starts
    (:func:`megadagger.il.ensemble.head_threads` reads it); ``None`` leaves it as it is."""
    if threads is not None:
        from megadagger.il.ensemble import HEAD_THREADS_ENV

        os.environ[HEAD_THREADS_ENV] = str(int(threads))
