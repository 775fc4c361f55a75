"""Which checkpoint policies a finished results folder keeps, and pruning the others.

A training unit saves the policy of every checkpoint it evaluates
(``units/<id>/policies/<rollout>/``, about 0.4 MB each for the paper's MLP). The evaluations are
JSON and stay; of the policies, a results folder keeps per training unit only those a user would
deploy or a later unit needs:

* the **final** checkpoint (the last one evaluated);
* the **held-out best**: the checkpoint picked for this unit's trial on the other trials of its
  curve (:func:`megadagger.experiments.results.held_out_best`; the policy the report scores as
  "best"). A curve is the set of training units that differ only in trial and seed; with a single
  trial there is no held-out pick;
* the unit's **own best** checkpoint (:func:`megadagger.experiments.units.best_checkpoint`), which
  the ``policy`` units of Table III and Fig. 7 evaluate.

Everything else can be made again, bit for bit on the same CPU kind, by re-running the unit at
the commit its ``result.json`` names with ``megadagger reproduce ... --keep-checkpoints``.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["PruneSummary", "kept_checkpoints", "prune_checkpoint_policies"]


@dataclass
class PruneSummary:
    """What :func:`prune_checkpoint_policies` removed (or would remove, with ``dry_run``)."""

    removed: list[Path] = field(default_factory=list)
    bytes_removed: int = 0
    kept: dict[str, list[int]] = field(default_factory=dict)  # unit id -> checkpoints kept


def _finished_training_units(out: Path) -> list[dict[str, Any]]:
    units = []
    for f in sorted((out / "units").glob("train-*/result.json")):
        r = json.loads(f.read_text())
        if r.get("unit", {}).get("kind") == "train" and r.get("checkpoints"):
            units.append(r)
    return units


def _curve_key(unit: dict[str, Any]) -> str:
    """The unit without its trial and seed: units with equal keys are trials of one curve."""
    return json.dumps({k: v for k, v in unit.items() if k not in ("trial", "seed")}, sort_keys=True, default=str)


def _rates(members: list[dict[str, Any]], checkpoints: list[int], metric: str) -> np.ndarray:
    """(trials, checkpoints) array of one evaluation metric of a curve's units."""
    return np.array([[next(float(e[metric]) for e in r["checkpoints"] if int(e["checkpoint"]) == ck)
                      for ck in checkpoints] for r in members])


def kept_checkpoints(out: str | Path) -> dict[str, list[int]]:
    """Per finished training unit of ``out`` (id -> sorted checkpoints): the final, the held-out
    best and the unit's own best checkpoint (see the module docstring)."""
    from megadagger.experiments.results import held_out_best
    from megadagger.experiments.units import best_checkpoint

    results = _finished_training_units(Path(out))
    curves: dict[str, list[dict[str, Any]]] = {}
    for r in results:
        curves.setdefault(_curve_key(r["unit"]), []).append(r)
    kept: dict[str, list[int]] = {}
    for members in curves.values():
        members.sort(key=lambda r: r["unit"]["trial"])
        for r in members:
            cks = [int(e["checkpoint"]) for e in r["checkpoints"]]
            kept[r["uid"]] = sorted({max(cks), int(best_checkpoint(r["checkpoints"])["checkpoint"])})
        common = sorted(set.intersection(*({int(e["checkpoint"]) for e in r["checkpoints"]} for r in members)))
        if len(members) < 2 or not common:
            continue
        picks, _, _ = held_out_best(common, _rates(members, common, "overtake_rate"),
                                    _rates(members, common, "collision_rate"))
        for r, ck in zip(members, picks, strict=True):
            kept[r["uid"]] = sorted({*kept[r["uid"]], int(ck)})
    return kept


def prune_checkpoint_policies(out: str | Path, *, dry_run: bool = False) -> PruneSummary:
    """Remove every checkpoint policy of ``out``'s finished training units that
    :func:`kept_checkpoints` does not keep. Unfinished units are left alone (a resumed run needs
    them). With ``dry_run`` nothing is removed; the summary says what would be."""
    out = Path(out)
    summary = PruneSummary(kept=kept_checkpoints(out))
    for uid, keep in summary.kept.items():
        pol = out / "units" / uid / "policies"
        if not pol.is_dir():
            continue
        for d in sorted(p for p in pol.iterdir() if p.is_dir()):
            if d.name.isdigit() and int(d.name) not in keep:
                summary.bytes_removed += sum(f.stat().st_size for f in d.rglob("*") if f.is_file())
                summary.removed.append(d)
                if not dry_run:
                    shutil.rmtree(d)
    return summary
