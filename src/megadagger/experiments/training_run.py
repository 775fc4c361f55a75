"""One training run's directory: the only code that lays out, starts, resumes and logs a run.

``megadagger train`` (online and ``--dataset``) and the experiment units (:mod:`.units`) both run
training through :class:`TrainingRun`, so a run directory looks the same whoever made it::

    <root>/config.json     what was run: method config, task, seed, sizes, package versions,
                           git commit, command, start time (and which start it resumed)
    <root>/log.jsonl       one record per rollout (rollout, expert, outcome, steps, samples,
                           loss, wall_s, resolver summary last)
    <root>/checkpoints/    atomic checkpoints (megadagger.il.checkpoint); a unit keeps the two
                           newest, ``megadagger train`` all of them

What a resume may continue is decided once, by :func:`megadagger.il.checkpoint.check_resumable`
(method configuration, seed, ``run_info`` naming the task); this module only finds where the
run stopped, repairs the log to match the checkpoint (:mod:`.rolloutlog`) and records the resume
in ``config.json``. Outputs that are specific to an entry point (a unit's evaluations, the CLI's
final ``policy/``) are written by that entry point.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from megadagger.jsonable import json_default, json_safe

from .provenance import provenance
from .rolloutlog import resume_rollout_log

__all__ = ["TrainingRun", "log_record"]

RolloutCallback = Callable[[int, Any, dict[str, Any]], None]


def _dumps(obj: Any, **kw: Any) -> str:
    """JSON with NaN/inf written as null (strict JSON readers reject NaN)."""
    return json.dumps(json_safe(obj), default=json_default, allow_nan=False, **kw)


def log_record(record: dict[str, Any], wall_s: float | None = None) -> dict[str, Any]:
    """The ``log.jsonl`` record of one rollout's history record: ``rollout`` first, ``wall_s``
    (seconds the rollout took, None when rebuilt from a checkpoint), the resolver summary last."""
    rest = {k: v for k, v in record.items() if k not in ("rollout", "resolver")}
    return {"rollout": record["rollout"], **rest, "wall_s": wall_s,
            "resolver": record.get("resolver")}


@dataclass
class TrainingRun:
    """The directory of one training run.

    Args:
        root: the run directory (created).
        keep_checkpoints: keep only this many newest checkpoints (None: all).
    """

    root: Path
    keep_checkpoints: int | None = None

    def __post_init__(self) -> None:
        self.root = Path(self.root)

    @property
    def config_path(self) -> Path:
        return self.root / "config.json"

    @property
    def log_path(self) -> Path:
        return self.root / "log.jsonl"

    @property
    def checkpoint_dir(self) -> Path:
        return self.root / "checkpoints"

    def begin(self, config: dict[str, Any], *, resume: bool, outputs: tuple[str, ...] = (),
              check: Callable[[Any], None] | None = None) -> int:
        """Prepare the directory and write ``config.json``; returns the rollouts already done.

        With ``resume`` the run continues after its newest intact checkpoint: ``check(ck)``
        (e.g. :func:`megadagger.il.checkpoint.check_resumable` for the run's method, seed, length
        and task) is called first and may refuse it, leaving the directory as it was; then the
        log is cut back to (or rebuilt from) that checkpoint's history, and ``config.json``
        records the start it resumes (``resumed_from``). Without ``resume``, the checkpoints, the
        log and the named ``outputs`` (paths relative to the root) of an earlier run are deleted
        first.
        """
        from megadagger.il import find_checkpoint

        start = 0
        ck = find_checkpoint(self.checkpoint_dir) if resume else None
        if ck is not None and check is not None:
            check(ck)  # before anything in the directory changes
        self.root.mkdir(parents=True, exist_ok=True)
        if resume:
            history = ck.history if ck is not None else []
            start = len(history)
            resume_rollout_log(self.log_path, history, lambda h: log_record(h, None), _dumps)
        else:
            for name in ("checkpoints", "log.jsonl", *outputs):
                p = self.root / name
                if p.is_dir():
                    shutil.rmtree(p)
                elif p.exists():
                    p.unlink()
        full = {**config, **_provenance(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        if start:
            full["resumed_from"] = self._previous_start()
            full["resumed_at_rollout"] = start
        self.write_json("config.json", full)
        return start

    def _previous_start(self) -> str | None:
        try:
            old = json.loads(self.config_path.read_text())
        except (OSError, UnicodeDecodeError, ValueError):
            return None
        return old.get("started") if isinstance(old, dict) else None

    def write_json(self, name: str, obj: Any) -> Path:
        """Write ``<root>/<name>`` atomically (a temporary file, then a rename)."""
        path = self.root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(_dumps(obj, indent=1) + "\n")
        os.replace(tmp, path)
        return path

    @contextmanager
    def logging(self, on_rollout: RolloutCallback | None = None) -> Iterator[RolloutCallback]:
        """A ``callback(rollouts_done, policy, record)`` for the training loop that appends the
        rollout's record to ``log.jsonl`` (with its wall time), then calls ``on_rollout``, then
        drops checkpoints beyond ``keep_checkpoints`` (and once more when the block ends). The
        log is closed on leaving."""
        f = self.log_path.open("a")
        t_last = [time.perf_counter()]

        def callback(done: int, policy: Any, record: dict[str, Any]) -> None:
            now = time.perf_counter()
            f.write(_dumps(log_record(record, now - t_last[0])) + "\n")
            f.flush()
            t_last[0] = now
            if on_rollout is not None:
                on_rollout(done, policy, record)
            self.prune_checkpoints()

        try:
            yield callback
        finally:
            f.close()
        self.prune_checkpoints()  # the loop checkpoints after the callback: once more at the end

    def prune_checkpoints(self) -> None:
        """Keep the ``keep_checkpoints`` newest checkpoints (a resume falls back to an older one
        when the newest is found broken, so keep at least two)."""
        if self.keep_checkpoints is None or not self.checkpoint_dir.exists():
            return
        ckpts = sorted(p for p in self.checkpoint_dir.glob("rollout-*") if p.is_dir())
        for old in ckpts[:-self.keep_checkpoints]:
            shutil.rmtree(old, ignore_errors=True)

    def drop_checkpoints(self) -> None:
        """Delete the checkpoints (a finished unit keeps only its results)."""
        shutil.rmtree(self.checkpoint_dir, ignore_errors=True)


def _provenance() -> dict[str, Any]:
    p = provenance()
    return {"versions": {"python": p["python"], **p["versions"]}, "git_commit": p["git_commit"]}
