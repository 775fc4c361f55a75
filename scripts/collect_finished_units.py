"""Copy the finished units of a running (or stopped) results folder into another one, for committing.

    python scripts/collect_finished_units.py RUN_DIR RESULTS_DIR [--no-policies]

A long run (``megadagger reproduce --profile paper ... --resume``) can span days. This copies
what is final in RUN_DIR so far into RESULTS_DIR: ``manifest.json``, ``runner.log`` and every unit
with a ``result.json``. Of a training unit's checkpoint policies it copies only the final one and
the unit's own best (which Table III's and Fig. 7's policy units evaluate); the held-out best is
known only when every trial has finished (``megadagger prune`` then keeps it). Units still
running are not copied. ``megadagger reproduce --out RESULTS_DIR --resume`` continues from the
copy. With ``--no-policies`` no policy is copied at all (quick-scale runs, whose README then says
how to make the policies again).

With ``--units-only`` the manifest and ``runner.log`` are left alone, and only the log's lines of
the units copied are appended to RESULTS_DIR's: for a run of another protocol that plans some of
RESULTS_DIR's own units (same ids), e.g. ``docs/results/leaders-first.yaml``, which runs the
human-gated methods of ``method-comparison`` first. Copied into the folder of the run they belong
to, its ``--resume`` skips them.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path


def collect(run: Path, dest: Path, *, policies: bool = True, units_only: bool = False) -> list[str]:
    from megadagger.experiments.units import best_checkpoint

    copied = []
    dest.mkdir(parents=True, exist_ok=True)
    if not units_only:
        for name in ("manifest.json", "runner.log"):
            if (run / name).is_file():
                shutil.copy2(run / name, dest / name)
    for res in sorted((run / "units").glob("*/result.json")):
        src = res.parent
        out = dest / "units" / src.name
        if (out / "result.json").is_file():
            continue
        result = json.loads(res.read_text())
        keep: set[str] = set()
        if result.get("checkpoints"):
            cks = result["checkpoints"]
            keep = {f"{max(int(c['checkpoint']) for c in cks):07d}", f"{int(best_checkpoint(cks)['checkpoint']):07d}"}
        tmp = out.with_name(f".{src.name}.tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        def others(d: str, names: list[str], keep: set[str] = keep, src: Path = src) -> list[str]:
            if not policies and Path(d) == src:
                return [n for n in names if n in ("policies", "checkpoints")]
            return [n for n in names if Path(d).name == "policies" and n not in keep]

        shutil.copytree(src, tmp, ignore=others)
        tmp.rename(out)  # result.json arrives with its whole unit
        copied.append(src.name)
    if units_only and copied and (run / "runner.log").is_file():
        lines = [ln for ln in (run / "runner.log").read_text().splitlines()
                 if any(f" done {uid} " in f"{ln} " for uid in copied)]
        with (dest / "runner.log").open("a") as log:
            log.writelines(f"{ln} (run by {run.name}, copied here)\n" for ln in lines)
    return copied


def main(argv: list[str] | None = None) -> None:
    paragraphs = (__doc__ or "").split("\n\n")  # the summary and the text, not the usage line
    ap = argparse.ArgumentParser(description="\n\n".join(paragraphs[:1] + paragraphs[2:]),
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path, metavar="RUN_DIR",
                    help="the results folder a run writes (--out of reproduce)")
    ap.add_argument("results_dir", type=Path, metavar="RESULTS_DIR",
                    help="the folder to copy its finished units into")
    ap.add_argument("--no-policies", action="store_true", help="copy no policy weights at all")
    ap.add_argument("--units-only", action="store_true",
                    help="copy the finished units only, not the manifest and runner.log (a run of "
                         "another protocol that shares RESULTS_DIR's units)")
    args = ap.parse_args(argv)
    if not (args.run_dir / "manifest.json").is_file():
        ap.error(f"{args.run_dir}: no manifest.json (not a results folder of megadagger reproduce)")
    for uid in collect(args.run_dir, args.results_dir, policies=not args.no_policies,
                       units_only=args.units_only):
        print(uid)


if __name__ == "__main__":
    main()
