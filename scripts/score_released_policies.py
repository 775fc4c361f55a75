"""Score policies trained by other code (PyTorch state dicts) on the overtaking scenario.

    python scripts/score_released_policies.py ROOT --track TRACK --out OUT [--rule authors ...]

ROOT holds the checkpoints in folders, one folder per training run: every file named
``iter_<N>_model.pkl`` (the authors' naming; ``--pattern`` for another) under ROOT is one
checkpoint, N its rollout count, and its folder relative to ROOT names its run. Each is imported
with :func:`megadagger.il.torch_import.import_state_dict` (``torch.load(weights_only=True)``: no
pickled objects are run) with the authors' observation (``ranges[::10]`` of 1080 beams) and
evaluated on the same episodes as a training unit's checkpoints (``--rollouts``, ``--seed``) under
each rule of ``megadagger rescore`` (``--rule``; ``slow-opponent`` is a protocol's
``evaluation.rules: authors``, ``authors`` adds their start list).

OUT gets one JSON file per run and rule (``<run>--<rule>.json``: per checkpoint the outcome rates
and counts, the file's SHA-256, provenance) and ``scores.md``, a table of the overtake rate per
checkpoint with the mean over checkpoints. A file already scored (same run, rule, checkpoint and
SHA-256) is not evaluated again, so an interrupted call resumes where it stopped.

Used for the authors' released checkpoints (docs/results/map2-authors/released-policies).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import sys
import time
from pathlib import Path
from typing import Any


def find_checkpoints(root: Path, pattern: str) -> dict[str, dict[int, Path]]:
    """``{run: {checkpoint: file}}`` for the files under ``root`` matching ``pattern`` (a regex
    with one group, the checkpoint number), the run being the file's folder relative to ``root``."""
    rx = re.compile(pattern)
    runs: dict[str, dict[int, Path]] = {}
    for f in sorted(root.rglob("*")):
        m = rx.fullmatch(f.name)
        if f.is_file() and m:
            run = f.parent.relative_to(root).as_posix() or "."
            runs.setdefault(run, {})[int(m.group(1))] = f
    return runs


def _safe(run: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", run).strip("_") or "root"


def score(root: Path, track_name: str, out: Path, rules: list[str], rollouts: int, seed: int,
          pattern: str, quiet: bool = False) -> list[dict[str, Any]]:
    """Score every checkpoint of every run under each rule; returns the rows of ``scores.md``."""
    from megadagger.car import ObservationSpec
    from megadagger.experiments.provenance import provenance
    from megadagger.experiments.rescore import rule_kwargs
    from megadagger.experiments.units import _single_thread, atomic_write_json, resolve_track
    from megadagger.il.torch_import import import_state_dict
    from megadagger.scenarios import PolicyController, evaluate

    runs = find_checkpoints(root, pattern)
    if not runs:
        raise SystemExit(f"{root}: no file matches {pattern!r}")
    track = resolve_track(track_name)
    obs = ObservationSpec().to_json()
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for rule in rules:
        kw = rule_kwargs(rule)
        for run, cks in runs.items():
            f_out = out / f"{_safe(run)}--{rule}.json"
            doc = json.loads(f_out.read_text()) if f_out.exists() else {}
            done = {int(r["checkpoint"]): r for r in doc.get("checkpoints", [])}
            for ck, f in sorted(cks.items()):
                sha = hashlib.sha256(f.read_bytes()).hexdigest()
                if ck in done and done[ck]["sha256"] == sha:
                    continue
                t0 = time.perf_counter()
                pol = import_state_dict(f, obs_spec=obs)
                with _single_thread():
                    r = evaluate(PolicyController(pol, name=f"{run} at {ck}"), track, rollouts, seed, **kw)
                done[ck] = {"checkpoint": ck, "file": f.relative_to(root).as_posix(), "sha256": sha,
                            **{k: v for k, v in r.to_json().items() if k != "collisions"},
                            "wall_s": round(time.perf_counter() - t0, 1)}
                doc = {"run": run, "track": track_name, "rule": rule, "rule_kwargs": _jsonable(kw),
                       "rollouts": rollouts, "seed": seed,
                       "checkpoints": [done[c] for c in sorted(done)], "provenance": provenance()}
                atomic_write_json(f_out, doc)
                if not quiet:
                    print(f"{run} {rule} {ck}: overtakes {r.rates['overtake']:.0%}, "
                          f"wall {r.rates['collision_wall']:.0%}, opponent "
                          f"{r.rates['collision_opponent']:.0%} ({done[ck]['wall_s']:.0f} s)", flush=True)
            rates = [done[c]["overtake_rate"] for c in sorted(done)]
            rows.append({"run": run, "rule": rule, "checkpoints": sorted(done), "overtake": rates,
                         "mean": sum(rates) / len(rates),
                         "opponent": [done[c]["collision_opponent_rate"] for c in sorted(done)]})
    _write_table(out / "scores.md", rows, track_name, rollouts, seed)
    return rows


def _jsonable(kw: dict[str, Any]) -> dict[str, Any]:
    from dataclasses import asdict, is_dataclass

    return {k: (asdict(v) if is_dataclass(v) else v) for k, v in kw.items()}


def _write_table(path: Path, rows: list[dict[str, Any]], track: str, rollouts: int, seed: int) -> None:
    import os

    cks = sorted({c for r in rows for c in r["checkpoints"]})
    head = "| run | rule | " + " | ".join(str(c) for c in cks) + " | mean |"
    lines = [f"# Released checkpoints scored on {track}", "",
             f"Overtake rate per checkpoint, {rollouts} episodes (start-list seed {seed}); "
             "in brackets the share of episodes ended by contact with the opponent.", "",
             head, "|" + "---|" * (len(cks) + 3)]
    for r in rows:
        by = dict(zip(r["checkpoints"], zip(r["overtake"], r["opponent"], strict=True), strict=True))
        cells = [f"{by[c][0]:.0%} ({by[c][1]:.0%})" if c in by else "–" for c in cks]
        lines.append(f"| {r['run']} | {r['rule']} | " + " | ".join(cells) + f" | {r['mean']:.1%} |")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("root", type=Path, help="folder holding the runs' checkpoint files")
    ap.add_argument("--track", required=True, help="built-in name or F1TENTH track directory")
    ap.add_argument("--out", type=Path, required=True, help="folder for the JSON files and scores.md")
    ap.add_argument("--rule", action="append", dest="rules",
                    help="evaluation rule of `megadagger rescore` (repeatable; default authors)")
    ap.add_argument("--rollouts", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pattern", default=r"iter_(\d+)_model\.pkl",
                    help="regex of a checkpoint file's name; its group is the checkpoint number")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    from megadagger.experiments.rescore import RULES

    rules = a.rules or ["authors"]
    bad = [r for r in rules if r not in RULES]
    if bad:
        ap.error(f"unknown rule(s) {bad}; choose from {list(RULES)}")
    if a.rollouts < 1:
        ap.error("--rollouts must be >= 1")
    score(a.root, a.track, a.out, rules, a.rollouts, a.seed, a.pattern, a.quiet)
    print(f"wrote {a.out / 'scores.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
