"""Golden numbers: a tiny run of every method and of the experts must give the committed numbers.

Fails when any method's (or the scenario's, the experts', the trainer's) numerics change. If the
change is deliberate, re-make the numbers with ``python scripts/golden_numbers.py --write`` and
commit them with the reason and the re-made committed results (see that script's docstring).
Integers and outcomes must match exactly; real numbers to a relative 1e-4, which absorbs float
rounding of a different BLAS or CPU but not a change of any algorithm.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "golden_numbers.py"


def _script():
    spec = importlib.util.spec_from_file_location("golden_numbers", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _same(a, b) -> bool:
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if a is None or b is None or isinstance(a, str) or isinstance(b, str):
        return a == b
    if isinstance(a, int) and isinstance(b, int):
        return a == b
    if math.isnan(float(a)) or math.isnan(float(b)):  # e.g. time to overtake without overtakes
        return math.isnan(float(a)) and math.isnan(float(b))
    return math.isclose(float(a), float(b), rel_tol=1e-4, abs_tol=1e-9)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    mod = _script()
    return mod, json.loads(mod.GOLDEN.read_text())["platforms"], mod.compute(
        tmp_path_factory.mktemp("golden") / "run")


def _moved(got: dict, golden: dict, keys) -> list[str]:
    return [k for k in keys if not _same(got.get(k), golden[k])]


def test_expert_numbers_are_the_same_on_every_platform(run) -> None:
    mod, platforms, got = run
    assert platforms, "tests/data/golden_numbers.json holds no platform"
    for name, golden in platforms.items():
        keys = [k for k in golden if mod.is_platform_independent(k)]
        assert len(keys) >= 5 * 8, name  # five experts, eight metrics each
        moved = _moved(got, golden, keys)
        assert not moved, (f"expert numbers moved against platform {name}, e.g. {moved[0]}: "
                           f"{golden[moved[0]]} -> {got.get(moved[0])}; the simulator, scenario or "
                           "experts changed: if deliberate, re-make the golden numbers "
                           "(scripts/golden_numbers.py --write) and the committed results")


def test_tiny_run_reproduces_this_platforms_golden_numbers(run) -> None:
    mod, platforms, got = run
    here = mod.platform()
    if here not in platforms:
        pytest.skip(f"no golden numbers for numerics platform {here} (have: {', '.join(platforms)}); "
                    "add them with: python scripts/golden_numbers.py --write")
    golden = platforms[here]
    assert set(got) == set(golden), ("different units or metrics: "
                                     f"{sorted(set(got) ^ set(golden))[:6]}")
    moved = _moved(got, golden, golden)
    assert not moved, (
        f"{len(moved)} golden numbers moved, e.g. {moved[0]}: {golden[moved[0]]} -> {got[moved[0]]}."
        " If the change of numerics is deliberate, run scripts/golden_numbers.py --write and"
        " re-make the committed results")


@pytest.mark.parametrize(("a", "b", "same"), [
    (0.5, 0.50004, True), (0.5, 0.5001, False), (3, 3, True), (3, 4, False),
    ("collision_wall", "timeout", False), ([1, 0.25], [1, 0.25], True), ([1, 2], [1], False),
    (None, None, True), (None, 0.0, False), (float("nan"), float("nan"), True),
    (float("nan"), 0.0, False)])
def test_comparison_rule(a, b, same):
    assert _same(a, b) is same


SHARED_GOLDEN = ROOT.parent / "shared" / "reference" / "golden"


def test_tiny_run_reproduces_the_shared_reference_for_this_platform(run) -> None:
    """The reference numbers made elsewhere for this platform (``../shared/reference/golden``,
    default MKL mode) guard the numerics on CPU kinds the project's own file lacks."""
    mod, _, got = run
    here = mod.platform()
    f = SHARED_GOLDEN / f"{here}.default.json"
    if not SHARED_GOLDEN.is_dir():
        pytest.skip(f"{SHARED_GOLDEN} is absent (a clone without the shared reference data)")
    if not f.is_file():
        pytest.skip(f"no shared golden numbers for numerics platform {here} in {SHARED_GOLDEN}")
    golden = json.loads(f.read_text())["platforms"][here]
    assert set(got) == set(golden), f"different units or metrics: {sorted(set(got) ^ set(golden))[:6]}"
    moved = _moved(got, golden, golden)
    assert not moved, (f"{len(moved)} of {len(golden)} numbers differ from {f.name}, e.g. {moved[0]}: "
                       f"{golden[moved[0]]} -> {got[moved[0]]}")


def test_portable_mode_equals_the_shared_amd_avx2_reference(tmp_path) -> None:
    """In the portable numerics mode (``--numerics portable``) every CPU kind gives the numbers the
    shared reference made on the AMD EPYC (AVX2) platform with ``MKL_CBWR=COMPATIBLE``, 193 of 193.

    Runs on every CPU kind: on an Intel AVX-512 machine it is the check that the mode makes the
    numbers portable. The run is a fresh process started with the switch only (the portable
    variables taken out of its environment), so the test covers the switch itself.
    """
    f = SHARED_GOLDEN / "AuthenticAMD-AVX2-mkl.mkl-cbwr-compatible.json"
    if not f.is_file():
        reason = f"{f} is absent (a clone without the shared reference data)"
        print(f"skipped: {reason}")
        pytest.skip(reason)
    from megadagger import numerics

    drop = set(numerics.environment("portable")) | {numerics.ENV_VAR}
    env = {k: v for k, v in os.environ.items() if k not in drop and not k.startswith(numerics.ENV_VAR)}
    out = tmp_path / "numbers.json"
    r = subprocess.run([sys.executable, str(SCRIPT), "--numerics", "portable", "--numbers", str(out),
                        "--out", str(tmp_path / "run")], env=env, capture_output=True, text=True,
                       timeout=1800)
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(out.read_text())
    golden = json.loads(f.read_text())["platforms"]["AuthenticAMD-AVX2-mkl"]
    numbers = got["numbers"]
    assert set(numbers) == set(golden), f"different units or metrics: {sorted(set(numbers) ^ set(golden))[:6]}"
    moved = _moved(numbers, golden, golden)
    assert not moved, (f"portable mode on {got['platform']} (MKL branch {got['mkl_branch']}): "
                       f"{len(moved)} of {len(golden)} numbers differ from {f.name}, e.g. {moved[0]}: "
                       f"{golden[moved[0]]} -> {numbers[moved[0]]}")
    assert len(golden) == 193
    assert got["mkl_branch"] in (None, "COMPATIBLE")
