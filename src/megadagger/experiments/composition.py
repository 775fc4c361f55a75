"""What reached the training set: the data composition of each training unit.

From a unit's per-rollout log (``log.jsonl``) and its spec: samples recorded per rollout (the
expert-labelled steps), samples kept per rollout, how many rollouts the data filter (or the cut
after collisions) left whole, cut or empty, how many had nothing labelled at all (a gated rollout
the expert never took over), the removal ratio r_β, and the share of the kept
samples that came from *undesired* episodes (recomputed from the expert seeds and episode seeds,
as :meth:`megadagger.experts.LaneSwitcher.undesired_draws` draws them).

The authors' own removal log for HG-DAgger + filter on Map 1 at P(U) = 0.5 is summarised in
:data:`AUTHORS_MAP1_REMOVAL_LOG`, so a report can set ours beside theirs.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from megadagger.experiments.rolloutlog import read_rollout_log
from megadagger.experts.lane_switcher import undesired_draw

__all__ = ["AUTHORS_MAP1_REMOVAL_LOG", "COMPOSITION_FIELDS", "composition_lines", "data_composition"]

#: the authors' ``scripts/test_data/fixed_training_ds_length_comp/0.5_data_removal_log.csv``
#: (M4D-SC1ENTIST/MEGA-DAgger at c0dbe5e; HG-DAgger + filter, Map 1, P(U) = 0.5, one run of 991
#: rollouts), summarised: per-rollout "steps before / after removal". Their log has no
#: undesired-episode flag; every one of their rollouts recorded steps (none has 0 before removal).
AUTHORS_MAP1_REMOVAL_LOG: dict[str, float] = {
    "rollouts": 991, "recorded_per_rollout": 171.2, "kept_per_rollout": 125.0,
    "uncut_share": 307 / 991, "empty_share": 280 / 991, "unlabelled_share": 0.0, "kept_share_uncut": 0.874,
    "r_beta": 0.270,
}

COMPOSITION_FIELDS = ("recorded_per_rollout", "kept_per_rollout", "uncut_share", "cut_share",
                      "empty_share", "unlabelled_share", "kept_share_uncut", "kept_share_undesired", "r_beta")


def data_composition(unit_path: str | Path) -> dict[str, Any] | None:
    """The data composition of one training unit (``None`` without a log).

    Returns ``rollouts`` and the :data:`COMPOSITION_FIELDS`: means per rollout of recorded and kept
    samples; shares of rollouts kept whole (``uncut``: at least one sample recorded, none removed),
    ``cut`` (some removed, some kept), ``empty`` (samples recorded, none kept: the filter or the
    cut removed them all) and ``unlabelled`` (nothing recorded with a label: a gated rollout in
    which the expert never took over, or a robot-gated one that never asked; no filter involved);
    the four shares sum to 1. Shares of the kept samples from
    uncut rollouts and from undesired episodes; ``r_beta`` = removed / recorded over the run.
    "Recorded" leaves out the samples logged without a label (``num_not_labelled`` in the log:
    the novice's own steps under ThriftyDAgger) when every record of the log counts them;
    ``unlabelled_counted`` is False otherwise (a log written, or partly written, before that
    count existed), and then the recorded samples still include them.
    """
    d = Path(unit_path)
    log = d / "log.jsonl"
    if not log.is_file():
        return None
    recs = read_rollout_log(log)
    if not recs:
        return None
    spec = json.loads((d / "unit.json").read_text())
    ex = spec["spec"]["experts"]
    p_u = spec["parameter_value"] if spec.get("parameter") == "p_undesired" else ex["p_undesired"]
    seeds = ex["seeds"]
    # the samples a method logs but never trains on (ThriftyDAgger's own steps) are not labelled
    # and no filter removed them: left out of "recorded" where the log counts them for every
    # rollout (a run resumed across the change has both kinds of record: then none is subtracted,
    # and the report's note about them still holds)
    counted = all("num_not_labelled" in r for r in recs)
    recorded = np.array([int(r.get("num_recorded") or 0)
                         - (int(r["num_not_labelled"] or 0) if counted else 0) for r in recs])
    kept = np.array([int(r.get("num_kept") or 0) for r in recs])
    undesired = np.array([undesired_draw(seeds[int(r["expert_id"])], r["seed"], p_u) for r in recs])
    uncut = (recorded > 0) & (kept == recorded)
    unlabelled = recorded <= 0
    empty = (kept == 0) & ~unlabelled
    total_kept = int(kept.sum())
    n = len(recs)
    return {
        "rollouts": n,
        "unlabelled_counted": counted,
        "recorded_per_rollout": float(recorded.mean()),
        "kept_per_rollout": float(kept.mean()),
        "uncut_share": float(uncut.mean()),
        "cut_share": float((~uncut & ~empty & ~unlabelled).mean()),
        "empty_share": float(empty.mean()),
        "unlabelled_share": float(unlabelled.mean()),
        "kept_share_uncut": float(kept[uncut].sum() / total_kept) if total_kept else float("nan"),
        "kept_share_undesired": float(kept[undesired].sum() / total_kept) if total_kept else float("nan"),
        "r_beta": float(1.0 - total_kept / recorded.sum()) if recorded.sum() else float("nan"),
    }


def composition_lines(out: str | Path, manifest: dict[str, Any], label) -> list[str]:
    """Markdown lines of a "Data composition" section for a results directory: one row per
    (experiments, arm, method, track), means over its finished training units, each unit counted
    once even when several experiments share it (its row names them all); the authors' Map 1 removal log
    beside them where HG-DAgger + filter ran on Map 1. Empty without training logs."""
    from megadagger.experiments.protocol import Protocol
    from megadagger.experiments.runner import plan_units

    out = Path(out)
    # every finished training unit once, with the experiments that plan it (several experiments
    # can share a unit: it is one row, not one per experiment)
    units: dict[str, tuple[str, Any]] = {}  # uid -> (arm, unit)
    planned_by: dict[str, set[str]] = {}
    for name, pd in (manifest.get("protocols") or {}).items():
        try:
            planned = plan_units(Protocol.from_manifest(pd))
        except Exception:  # noqa: BLE001 - a manifest from another version: no section rather than no report
            continue
        for pu in planned:
            u = pu.unit
            if u.kind != "train" or not (out / "units" / u.uid / "result.json").is_file():
                continue
            arm = pu.arm or (f"{u.parameter} = {u.parameter_value:g}" if u.parameter else "")
            units.setdefault(u.uid, (arm, u))
            planned_by.setdefault(u.uid, set()).add(name)
    groups: dict[tuple[str, str, str, str], list[dict[str, Any]]] = {}
    unlabelled: dict[tuple[str, str], list[float]] = {}  # (method, track) -> NOT_LABELLED share per unit
    for uid, (arm, u) in units.items():
        c = data_composition(out / "units" / uid)
        if c is None:
            continue
        groups.setdefault((", ".join(sorted(planned_by[uid])), arm, u.method, u.track), []).append(c)
        if not c["unlabelled_counted"]:  # an older log: name its unlabelled share instead
            ds = json.loads((out / "units" / uid / "result.json").read_text()).get("dataset", {})
            if ds.get("status_not_labelled") and ds.get("collected"):
                unlabelled.setdefault((u.method, u.track), []).append(ds["status_not_labelled"] / ds["collected"])
    if not groups:
        return []
    head = ("| experiment | arm | method | track | trials | recorded / rollout | kept / rollout | rollouts uncut | "
            "cut | empty | nothing labelled | kept from uncut rollouts | kept from undesired episodes | r_β |")
    lines = ["## Data composition\n",
             "What reached the training set, per training unit, averaged over its trials: samples recorded per rollout "
             "(expert-labelled steps), kept per rollout, the shares of rollouts kept whole, cut and left empty by the "
             "data filter (and the cut after collisions), the share with nothing labelled at all (no takeover, or no "
             "query, in the whole rollout: nothing for the filter to cut), the shares of the kept samples from uncut "
             "rollouts and from undesired episodes, and the removal ratio r_β.\n",
             head, "|" + "---|" * 14]

    def pct(v: float) -> str:
        return "–" if not np.isfinite(v) else f"{100 * v:.0f}%"

    map1 = False
    for (name, arm, method, track), cs in sorted(groups.items()):
        m = {k: float(np.nanmean([c[k] for c in cs])) for k in COMPOSITION_FIELDS}
        lines.append(f"| {name} | {arm or '–'} | {method} | {label(track)} | {len(cs)} | {m['recorded_per_rollout']:.0f} | "
                     f"{m['kept_per_rollout']:.0f} | {pct(m['uncut_share'])} | {pct(m['cut_share'])} | "
                     f"{pct(m['empty_share'])} | {pct(m['unlabelled_share'])} | {pct(m['kept_share_uncut'])} | {pct(m['kept_share_undesired'])} | "
                     f"{m['r_beta']:.2f} |")
        map1 |= method == "hg-dagger-filter" and "Map 1" in label(track)
    if map1:
        a = AUTHORS_MAP1_REMOVAL_LOG
        lines.append(f"| the authors' removal log | – | hg-dagger-filter | Map 1 | 1 | {a['recorded_per_rollout']:.0f} | "
                     f"{a['kept_per_rollout']:.0f} | {pct(a['uncut_share'])} | "
                     f"{pct(1 - a['uncut_share'] - a['empty_share'] - a['unlabelled_share'])} | "
                     f"{pct(a['empty_share'])} | {pct(a['unlabelled_share'])} | "
                     f"{pct(a['kept_share_uncut'])} | – | {a['r_beta']:.2f} |")
    for (method, track), shares in sorted(unlabelled.items()):
        lines.append(f"\n{method} on {label(track)}: {pct(float(np.mean(shares)))} of the recorded samples are the "
                     "novice's own steps, logged without a label (`NOT_LABELLED`: a robot-gated method that trains "
                     "only on the expert's answers). They count above as removed and their rollouts as cut, but no "
                     "filter cut them.")
    lines.append("")
    return lines
