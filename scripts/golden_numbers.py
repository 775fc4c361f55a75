"""Golden numbers: a tiny run of every method and of the experts whose results pin the numerics.

``tests/test_golden_numbers.py`` recomputes these numbers and compares them with
``tests/data/golden_numbers.json``. A change of the simulator, the scenario, the experts, a method
or the trainer that moves any of them fails that test, so a change of results is always a
deliberate one: re-run this script with ``--write`` and commit the new file together with the
reason and the re-made committed results (README table, docs/results/quick).

Numbers that involve a learned policy depend on float rounding, which differs between BLAS
libraries and between CPU kinds (MKL takes other code paths on AVX2 and AVX-512 machines), and
closed-loop driving amplifies it. So the file keeps one set of numbers per *numerics platform*
(:func:`platform`: CPU vendor, PyTorch's CPU capability, the trainer's BLAS); the expert-only numbers
involve no BLAS and must be the same on every platform.

What it runs (about 20 s on one core): the ``tiny`` profile of ``method-comparison`` with all five
of the paper's methods on the default track (4 rollouts, 5 Adam steps per rollout, checkpoints
at 2 and 4 evaluated on 4 episodes), and the five imperfect experts of ``experts-table`` on 4
episodes. Recorded per unit: the overtake and collision rate at each checkpoint, the stored
dataset's composition and, per rollout, its outcome, length, expert steps, samples kept, the
training set's size, the labels conflict resolution rewrote and the mean training loss.

Usage: python scripts/golden_numbers.py [--write] [--out DIR] [--numerics MODE] [--numbers FILE]
(--write adds or replaces this platform's numbers and keeps the others'; after a deliberate change,
re-make them on every platform you can and drop the stale ones). ``--numerics portable`` runs in
the portable numerics mode (:mod:`megadagger.numerics`; the script re-executes itself once so that
the libraries start in it); ``--numbers FILE`` writes this platform, the MKL branch that ran and
the numbers as JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path
from typing import Any

GOLDEN = Path(__file__).resolve().parent.parent / "tests" / "data" / "golden_numbers.json"
METHODS = ["mega-dagger", "hg-dagger-filter", "hg-dagger", "dagger", "bc"]


def platform() -> str:
    """The numerics platform these numbers hold on, e.g. ``GenuineIntel-AVX512-mkl``
    (:func:`megadagger.numerics.platform`)."""
    from megadagger import numerics

    return numerics.platform()


def is_platform_independent(key: str) -> bool:
    """Numbers that no learned policy (so no BLAS) takes part in: the imperfect experts' evaluation."""
    return key.startswith("experts-table/expert-")


def compute(out: Path) -> dict[str, Any]:
    """Run the tiny experiments into ``out`` and return the numbers that pin them."""
    from megadagger.experiments.results import load_results, training_log
    from megadagger.experiments.runner import reproduce

    reproduce(["method-comparison", "experts-table"], profile="tiny", out=out, workers=1,
              quiet=True, overrides={"methods": METHODS})
    tables = load_results(out)
    numbers: dict[str, Any] = {}
    for r in sorted(tables["results"], key=lambda r: (r["experiment"], r["method"], r["trial"],
                                                      r["checkpoint"], r["metric"])):
        key = f"{r['experiment']}/{r['method']}/trial{r['trial']}/ck{r['checkpoint']}/{r['metric']}"
        numbers[key] = float(r["value"])
    for unit in sorted((out / "units").iterdir()):
        log = training_log(unit)
        if log:
            numbers[f"loss/{unit.name}"] = [None if not math.isfinite(x) else float(x)
                                            for x in (rec["loss"] for rec in log)]
            numbers[f"rollouts/{unit.name}"] = [
                [rec["outcome"], rec["num_steps"], rec["expert_steps"], rec["num_kept"],
                 rec["dataset_kept"], rec["relabelled"]] for rec in log]
    return numbers


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help=f"write {GOLDEN.name}")
    ap.add_argument("--out", type=Path, default=None, help="keep the run in this directory")
    ap.add_argument("--numerics", choices=["fast", "portable"], default="fast",
                    help="numerics mode (megadagger.numerics); 'portable' cannot be --written")
    ap.add_argument("--numbers", type=Path, default=None,
                    help="write {platform, mkl_branch, numerics, numbers} to this JSON file")
    a = ap.parse_args()
    if a.write and a.numerics != "fast":
        ap.error("--write keeps the fast path's numbers per platform; the portable mode's are "
                 "compared with the shared reference instead")
    from megadagger import numerics

    if numerics.apply(a.numerics):
        numerics.reexec()  # NumPy is loaded already; the libraries read the variables at start
    with tempfile.TemporaryDirectory() as tmp:
        numbers = compute(a.out or Path(tmp) / "golden")
    stored = json.loads(GOLDEN.read_text()) if GOLDEN.exists() else {"platforms": {}}
    stored.setdefault("platforms", {})[platform()] = numbers
    text = json.dumps(stored, indent=1, sort_keys=True) + "\n"
    if a.numbers is not None:
        a.numbers.write_text(json.dumps({"platform": platform(), "numerics": a.numerics,
                                         "mkl_branch": numerics.mkl_branch(),
                                         "numbers": numbers}, indent=1, sort_keys=True) + "\n")
        print(f"wrote {len(numbers)} numbers ({a.numerics} numerics) to {a.numbers}")
    elif a.write:
        GOLDEN.write_text(text)
        print(f"wrote {len(numbers)} numbers for platform {platform()} to {GOLDEN}")
    else:
        print(json.dumps(numbers, indent=1, sort_keys=True))


if __name__ == "__main__":
    main()
