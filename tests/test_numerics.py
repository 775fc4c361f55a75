"""The numerics modes (``megadagger.numerics``) and the command line's ``--numerics`` switch.

The golden numbers of the portable mode are checked in ``tests/test_golden_numbers.py``; here the
switch itself: which variables it sets, that it refuses without changing anything, that the
command line restarts itself so the libraries start in the mode, and test isolation.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from megadagger import numerics

PORTABLE = {"MKL_CBWR": "COMPATIBLE", "ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2",
            "DNNL_MAX_CPU_ISA": "AVX2", "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"}


def _clean_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items()
            if k not in PORTABLE and not k.startswith("MEGADAGGER_NUMERICS")}


def test_portable_sets_exactly_the_documented_variables_and_fast_sets_none() -> None:
    env: dict[str, str] = {"PATH": "/bin"}
    numerics.apply("portable", env)
    assert env == {"PATH": "/bin", **PORTABLE}
    env = {"PATH": "/bin"}
    numerics.apply("fast", env)
    assert env == {"PATH": "/bin"}


def test_the_current_mode_is_read_from_the_environment_and_recorded_in_provenance() -> None:
    assert numerics.current({}) == "fast"
    assert numerics.current(dict(PORTABLE)) == "portable"
    assert numerics.current({"MKL_CBWR": "AVX2"}) == "custom"
    assert numerics.current({**PORTABLE, "MKL_CBWR": "AUTO"}) == "custom"
    from megadagger.experiments.provenance import provenance

    assert provenance()["numerics"] == numerics.current()


def test_provenance_names_the_numerics_platform_not_only_the_cpu_model() -> None:
    """Two machines sold under one model name ("AMD EPYC") can be AVX2 and AVX-512 ones, whose
    default-mode numbers differ; every result records which one made it."""
    import torch

    from megadagger.experiments.provenance import provenance
    from megadagger.il.fused_adam import sgemm_backend

    plat = provenance()["numerics_platform"]
    vendor, capability, blas = str(plat).rsplit("-", 2)
    assert capability == torch.backends.cpu.get_cpu_capability()
    assert blas == sgemm_backend().name
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        vendors = {ln.split(":", 1)[1].strip() for ln in cpuinfo.read_text().splitlines()
                   if ln.startswith("vendor_id")}
        assert vendors == {vendor}


@pytest.mark.parametrize(("mode", "env", "needle"), [
    ("exact", {}, "unknown numerics mode 'exact'"),
    ("portable", {"MKL_CBWR": "AVX2"}, "MKL_CBWR='AVX2'"),
    ("portable", {"NPY_DISABLE_CPU_FEATURES": "AVX512F"}, "NPY_DISABLE_CPU_FEATURES"),
])
def test_a_refused_mode_changes_nothing(mode, env, needle) -> None:
    before = dict(env)
    with pytest.raises(ValueError, match=needle):
        numerics.apply(mode, env)
    assert env == before


def test_applying_after_numpy_is_loaded_asks_for_a_new_process_once() -> None:
    import numpy  # noqa: F401  (loaded: the variables come too late for this process)

    env: dict[str, str] = {}
    assert numerics.apply("portable", env) is True
    assert numerics.apply("portable", env) is False  # already in place: the re-run goes on


PROBE = f"KEYS = {sorted(PORTABLE)!r}\n" + """
import json, os, sys
import numpy, torch  # loaded before the switch is read, as any import of megadagger does
from megadagger import numerics
from megadagger.cli.main import app

@app.command("probe")
def probe() -> None:
    torch.ones(8, 8) @ torch.ones(8, 8)
    print(json.dumps({"env": {k: os.environ.get(k) for k in KEYS},
                      "mkl": numerics.mkl_branch(),
                      "numpy_avx512": [f for f in ("X86_V4", "AVX512_ICL", "AVX512_SPR")
                                       if numpy._core._multiarray_umath.__cpu_features__.get(f)],
                      "reexec": os.environ.get("MEGADAGGER_NUMERICS_REEXEC")}))
app()
"""


def _probe(args: list[str], env: dict[str, str]) -> dict:
    r = subprocess.run([sys.executable, "-c", PROBE, *args, "probe"], env=env,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("how", ["option", "env"])
def test_the_cli_switch_restarts_the_process_with_mkl_on_its_compatible_branch(how) -> None:
    env = _clean_env()
    args = ["--numerics", "portable"] if how == "option" else []
    if how == "env":
        env["MEGADAGGER_NUMERICS"] = "portable"
    got = _probe(args, env)
    assert got["env"] == PORTABLE
    assert got["reexec"] == "1"  # numpy and torch were loaded: it ran again, once
    assert got["numpy_avx512"] == []  # NumPy's dispatch holds to AVX2 loops (also on AVX-512)
    if got["mkl"] is not None:  # a PyTorch built with MKL
        assert got["mkl"] == "COMPATIBLE"


def test_the_fast_default_leaves_the_libraries_alone() -> None:
    got = _probe([], _clean_env())
    assert got["env"] == dict.fromkeys(PORTABLE)
    assert got["reexec"] is None
    assert got["mkl"] in (None, "BRANCH_OFF")


def test_an_unknown_mode_is_refused_by_the_cli() -> None:
    r = subprocess.run([sys.executable, "-m", "megadagger.cli.main", "--numerics", "exact",
                        "tracks", "list"], env=_clean_env(), capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "unknown numerics mode 'exact'" in r.stderr


def test_a_changed_environment_does_not_leak_into_the_next_test_part_1() -> None:
    os.environ["MKL_CBWR"] = "AVX2"  # would make numerics.apply refuse in the next test
    import torch

    torch.set_num_threads(1)


def test_a_changed_environment_does_not_leak_into_the_next_test_part_2() -> None:
    import torch

    assert "MKL_CBWR" not in os.environ or os.environ["MKL_CBWR"] != "AVX2"
    assert torch.get_num_threads() == THREADS_AT_IMPORT


def _threads() -> int:
    import torch

    return torch.get_num_threads()


THREADS_AT_IMPORT = _threads()
