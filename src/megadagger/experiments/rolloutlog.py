"""The per-rollout training log, ``log.jsonl``: one JSON record per training rollout.

Training units (and ``megadagger train``) append a record after every rollout, with ``rollout``
0-based, and checkpoint every few rollouts. A resumed run continues from its last checkpoint, so
the records after that checkpoint are written again: :func:`resume_rollout_log` drops them (and a
last line cut by a kill) before the run appends, and rebuilds records of checkpointed rollouts
that the log lost from the checkpoint's history (so the log is never silently shorter than the
run); :func:`read_rollout_log` keeps the later of any duplicates (logs written before trimming
existed).
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["read_rollout_log", "resume_rollout_log", "trim_rollout_log"]


def _records(path: Path) -> list[tuple[int, str, dict[str, Any] | None]]:
    out = []
    for i, line in enumerate(path.read_text().splitlines()):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            rec = None
        if not (isinstance(rec, dict) and isinstance(rec.get("rollout"), int)):
            rec = None
        out.append((i + 1, line, rec))
    return out


def trim_rollout_log(path: str | Path, keep_below: int) -> int:
    """Keep only the records of rollouts ``< keep_below`` (0-based); returns how many remain.

    Unreadable lines (a record cut by a kill) are dropped. The file is replaced atomically; a
    missing file is left missing.
    """
    path = Path(path)
    if not path.exists():
        return 0
    kept = [line for _, line, rec in _records(path) if rec is not None and rec["rollout"] < keep_below]
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text("".join(k + "\n" for k in kept))
    tmp.replace(path)
    return len(kept)


def resume_rollout_log(path: str | Path, history: list[dict[str, Any]],
                       to_record: Callable[[dict[str, Any]], dict[str, Any]],
                       dumps: Callable[[dict[str, Any]], str] = json.dumps) -> int:
    """Make the log hold exactly one record per rollout of ``history`` (a checkpoint's, 0-based
    rollouts ``0 .. len(history)-1``) before a resumed run appends to it.

    A record already in the log is kept as it is; a missing one (the log was deleted, its last
    line cut by a kill, a line garbled) is rebuilt as ``to_record(history[r])`` and written with
    ``dumps``, with a warning saying how many were rebuilt. Records of later rollouts (they are
    replayed) and unreadable lines are dropped. The file is replaced atomically. Returns the
    number of records rebuilt.
    """
    path = Path(path)
    have: dict[int, str] = {}
    if path.exists():
        for _, line, rec in _records(path):
            if rec is not None and 0 <= rec["rollout"] < len(history):
                have[rec["rollout"]] = line
    lines, rebuilt = [], 0
    for r, h in enumerate(history):
        if r in have:
            lines.append(have[r])
        else:
            lines.append(dumps(to_record(h)))
            rebuilt += 1
    if rebuilt:
        what = "is missing" if not path.exists() else f"lacks {rebuilt} of them"
        warnings.warn(f"{path}: the checkpoint holds {len(history)} rollouts but the log {what}; "
                      "rebuilt the missing records from the checkpoint's history", stacklevel=2)
    if path.exists() or lines:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text("".join(k + "\n" for k in lines))
        tmp.replace(path)
    return rebuilt


def read_rollout_log(path: str | Path) -> list[dict[str, Any]]:
    """The records of a log in rollout order, one per rollout (the later of duplicates).

    Unreadable lines are skipped with a warning naming the file and line. A missing file gives [].
    """
    path = Path(path)
    if not path.exists():
        return []
    by_rollout: dict[int, dict[str, Any]] = {}
    for lineno, _, rec in _records(path):
        if rec is None:
            warnings.warn(f"{path}: line {lineno} is not a rollout record; skipped", stacklevel=2)
            continue
        by_rollout[rec["rollout"]] = rec
    return [by_rollout[k] for k in sorted(by_rollout)]
