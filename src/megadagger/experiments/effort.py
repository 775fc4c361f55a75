"""Human effort per method: how much supervising a training run asked of its experts.

Gated methods trade performance for supervision, so the report puts the effort beside the
rates. Every training rollout's record in ``log.jsonl`` counts, over the steps it ran
(:func:`megadagger.il.collect.control_effort`):

* ``expert_steps``: steps the expert drove;
* ``takeovers``: stretches of expert control begun (behaviour cloning: 1 per rollout; DAgger's
  per-step mixture: one per run of expert steps);
* ``context_switches``: changes of who is in control from one step to the next.

:func:`effort_rows` summarises them per experiment, setting (ablation arm or swept value), track
and method, as means per training rollout over every trial's rollouts
(:func:`megadagger.il.collect.summarise_effort`, which other tasks' runs use too). Logs written
before the last two counts existed give ``None`` for them (the report shows "—"); the expert
steps were always logged. The counts live only in the per-rollout logs: the ``training`` table keeps its
columns.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from megadagger.il.collect import EFFORT_KEYS, summarise_effort

from .rolloutlog import read_rollout_log

__all__ = ["EFFORT_KEYS", "effort_lines", "effort_rows", "summarise_effort"]

def _setting(pu: Any) -> str:
    arm = getattr(pu, "arm", "") or ""
    if arm:
        return arm
    u = pu.unit
    if u.parameter and not math.isnan(u.parameter_value):
        return f"{u.parameter} = {u.parameter_value:g}"
    return ""


def effort_rows(out: str | Path) -> list[dict[str, Any]]:
    """One row per (experiment, setting, track, method) of the training units that ``out``'s
    ``manifest.json`` plans and that have a ``units/<id>/log.jsonl``; once any planned unit has
    finished (``result.json``), only finished units count, so a unit still running is left out
    as in the report's other tables (which are then collected from the finished units; with none
    finished the report keeps its saved tables, and every log counts): ``trials`` (such units),
    ``rollouts`` (logged, all trials) and the per-rollout means of :data:`EFFORT_KEYS`
    (:func:`summarise_effort`). In the protocols' order of experiments and planned units.
    Empty without a manifest or a ``units`` folder."""
    from megadagger.experiments.protocol import Protocol
    from megadagger.experiments.runner import plan_units
    from megadagger.experiments.units import unit_dir

    out = Path(out)
    mpath = out / "manifest.json"
    if not (mpath.exists() and (out / "units").is_dir()):
        return []
    manifest = json.loads(mpath.read_text())
    groups: dict[tuple[str, str, str, str], list[list[dict[str, Any]]]] = {}
    seen: set[tuple[str, str, str, str, str]] = set()
    planned = [pu for data in manifest.get("protocols", {}).values()
               for pu in plan_units(Protocol.from_manifest(data))]
    finished = {pu.unit.uid for pu in planned if (unit_dir(out, pu.unit.uid) / "result.json").exists()}
    for pu in planned:
        u = pu.unit
        if pu.role != "curve" or u.kind != "train":
            continue
        key = (pu.experiment, _setting(pu), u.track, u.method)
        if key + (u.uid,) in seen:
            continue
        seen.add(key + (u.uid,))
        running = bool(finished) and u.uid not in finished
        log = [] if running else read_rollout_log(unit_dir(out, u.uid) / "log.jsonl")
        if log:
            groups.setdefault(key, []).append(log)
    rows = []
    for (experiment, setting, track, method), logs in groups.items():
        s = summarise_effort(r for log in logs for r in log)
        rows.append({"experiment": experiment, "setting": setting, "track": track,
                     "method": method, "trials": len(logs), "rollouts": int(s["rollouts"] or 0),
                     **{k: s[k] for k in EFFORT_KEYS}})
    return rows


def _cell(v: float | None, digits: int) -> str:
    return "—" if v is None else f"{v:.{digits}f}"


def effort_lines(rows: list[dict[str, Any]], method_label: Callable[[str], str],
                 track_label: Callable[[str], str]) -> list[str]:
    """The report's "Human effort" section (markdown lines) for :func:`effort_rows`' rows;
    ``[]`` when there are none."""
    if not rows:
        return []
    lines = ["## Human effort\n",
             "What supervising each training run asked of the experts, per training rollout (mean over "
             "every logged rollout of every trial): the steps the expert drove, its takeovers (stretches "
             "of expert control begun; behaviour cloning has one per rollout) and the context switches "
             "(changes of who is in control from one step to the next). Runs logged before takeovers and "
             "switches were counted show —.\n",
             "| experiment | setting | track | method | trials | rollouts | expert steps | takeovers "
             "| context switches |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['experiment']} | {r['setting'] or '—'} | {track_label(r['track'])} "
                     f"| {method_label(r['method'])} | {r['trials']} | {r['rollouts']} "
                     f"| {_cell(r['expert_steps'], 1)} | {_cell(r['takeovers'], 2)} "
                     f"| {_cell(r['context_switches'], 2)} |")
    lines.append("")
    return lines
