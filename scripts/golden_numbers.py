"""Golden numbers: a tiny run of every method and of the experts whose results pin the numerics.

``tests/test_golden_numbers.py`` recomputes these numbers and compares them with
``tests/data/golden_numbers.json``. A change of the simulator, the scenario, the experts, a method
or the trainer that moves any of them fails that test, so a change of results is always a
deliberate one: re-run this script with ``--write`` and commit the new file together with the
reason and the re-made committed results (README table, docs/results/quick).

What it runs (about 20 s on one core): the ``tiny`` profile of ``method-comparison`` with all five
of the paper's methods on the default track (4 rollouts, 5 Adam steps per rollout, checkpoints
at 2 and 4 evaluated on 4 episodes), and the five imperfect experts of ``experts-table`` on 4
episodes. Recorded per unit: the overtake and collision rate at each checkpoint, the stored
dataset's composition and, per rollout, its outcome, length, expert steps, samples kept, the
training set's size, the labels conflict resolution rewrote and the mean training loss.

Usage: python scripts/golden_numbers.py [--write] [--out DIR]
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
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        numbers = compute(a.out or Path(tmp) / "golden")
    text = json.dumps(numbers, indent=1, sort_keys=True) + "\n"
    if a.write:
        GOLDEN.write_text(text)
        print(f"wrote {len(numbers)} numbers to {GOLDEN}")
    else:
        print(text)


if __name__ == "__main__":
    main()
