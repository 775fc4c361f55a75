"""Numerics modes: the fast path (default) or numbers that are the same on every x86 CPU kind.

The learned policies' numbers depend on float rounding, and the libraries pick their code paths
by CPU: MKL (PyTorch's BLAS, also the trainer's ``sgemm``) and oneDNN take AVX-512 kernels on an
Intel Xeon and AVX2 ones on an AMD EPYC, PyTorch's own vector kernels dispatch the same way, and
NumPy takes AVX-512 loops where it finds them. Closed-loop driving amplifies the last-bit
differences, so the golden numbers of the two CPU kinds differ (24 of 193).

``portable`` holds every library to code paths both kinds run the same way:

* ``MKL_CBWR=COMPATIBLE``: MKL's conditional-numerical-reproducibility branch built from SSE2
  without approximate reciprocals. It is the one branch MKL honours on non-Intel CPUs too: asked
  for ``AVX2`` on an AMD EPYC, MKL falls back to its ``AUTO`` branch (``mkl_serv_cbwr_get``
  reports 2, not 10), which is not the code an Intel CPU runs for ``AVX2``.
* ``ATEN_CPU_CAPABILITY=avx2``: PyTorch's vector kernels at AVX2 width (reductions sum in the
  same order on both kinds).
* ``ONEDNN_MAX_CPU_ISA=AVX2`` (and its older name ``DNNL_MAX_CPU_ISA``): oneDNN kernels no wider.
* ``NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL AVX512_SPR"``: NumPy's AVX2 loops.

The libraries read these variables once, when they load or first run, so they must be set before
NumPy or PyTorch is imported. :func:`apply` sets them in ``os.environ`` and says whether that came
too late for this process; the command line then re-executes itself once with them
(:func:`reexec`). ``fast`` (the default) sets nothing and leaves the libraries their fastest
paths: the committed results were made in it. The cost of ``portable`` is measured by
``bench/bench_numerics.py``.

Select the mode with ``megadagger --numerics portable <command> ...`` or the environment variable
``MEGADAGGER_NUMERICS=portable``.
"""

from __future__ import annotations

import ctypes
import os
import sys
from collections.abc import MutableMapping

__all__ = ["ENV_VAR", "MODES", "apply", "current", "environment", "mkl_branch", "platform",
           "reexec"]

ENV_VAR = "MEGADAGGER_NUMERICS"
MODES = ("fast", "portable")
_REEXEC_MARK = "MEGADAGGER_NUMERICS_REEXEC"

_PORTABLE = {
    "MKL_CBWR": "COMPATIBLE",
    "ATEN_CPU_CAPABILITY": "avx2",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    "DNNL_MAX_CPU_ISA": "AVX2",
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
}

# MKL's named constants for mkl_cbwr_get (oneMKL developer reference, "CNR control")
MKL_BRANCHES = {0: "OFF", 1: "BRANCH_OFF", 2: "AUTO", 3: "COMPATIBLE", 4: "SSE2", 8: "SSE4_2",
                9: "AVX", 10: "AVX2", 12: "AVX512", 14: "AVX512_E1"}


def environment(mode: str) -> dict[str, str]:
    """The environment variables ``mode`` sets (``{}`` for ``fast``); ``ValueError`` if unknown."""
    if mode not in MODES:
        raise ValueError(f"unknown numerics mode {mode!r}: use one of {', '.join(MODES)}")
    return dict(_PORTABLE) if mode == "portable" else {}


def current(environ: MutableMapping[str, str] | None = None) -> str:
    """The mode the environment is in: ``"portable"`` when all its variables hold their values,
    ``"fast"`` when none is set, else ``"custom"`` (some set by hand). Recorded in provenance."""
    env = os.environ if environ is None else environ
    set_ = [k for k in _PORTABLE if k in env]
    if not set_:
        return "fast"
    return "portable" if all(env.get(k) == v for k, v in _PORTABLE.items()) else "custom"


def apply(mode: str, environ: MutableMapping[str, str] | None = None) -> bool:
    """Set the variables of ``mode`` in ``environ`` (default ``os.environ``).

    Returns ``True`` when a variable changed while NumPy or PyTorch is already imported in this
    process, so that the change only takes effect in a new process (:func:`reexec`). Refuses,
    changing nothing, an unknown mode and a variable the caller already set to another value
    (``ValueError`` naming it): a user's explicit ``MKL_CBWR=AVX2`` is not silently overridden.
    """
    env = os.environ if environ is None else environ
    wanted = environment(mode)
    clash = [k for k, v in wanted.items() if env.get(k, v) != v]
    if clash:
        raise ValueError(f"numerics mode {mode!r} needs "
                         + ", ".join(f"{k}={wanted[k]!r}" for k in clash) + ", but the environment "
                         "sets " + ", ".join(f"{k}={env[k]!r}" for k in clash) + ": unset it")
    changed = [k for k, v in wanted.items() if env.get(k) != v]
    for k in changed:
        env[k] = wanted[k]
    return bool(changed) and any(m in sys.modules for m in ("numpy", "torch"))


def reexec() -> None:
    """Replace this process by a fresh run of the same command line with the current environment.

    Refuses (``RuntimeError``) to do it twice in a row, so a mode that never takes cannot loop.
    """
    if os.environ.get(_REEXEC_MARK):
        raise RuntimeError("the numerics mode still needs a new process after re-executing once")
    os.environ[_REEXEC_MARK] = "1"
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(sys.executable, [sys.executable, *sys.orig_argv[1:]])


def mkl_branch() -> str | None:
    """The MKL code branch this process runs (``"COMPATIBLE"``, ``"BRANCH_OFF"``, ...).

    ``None`` where the loaded PyTorch carries no MKL. Imports PyTorch.
    """
    try:
        import torch

        lib_dir = os.path.join(os.path.dirname(torch.__file__), "lib")
        names = [n for n in os.listdir(lib_dir) if n.startswith("libtorch_cpu.")]
        get = ctypes.CDLL(os.path.join(lib_dir, names[0])).mkl_serv_cbwr_get
    except (ImportError, OSError, AttributeError, IndexError):
        return None
    get.restype, get.argtypes = ctypes.c_int, [ctypes.c_int]
    code = get(1)  # MKL_CBWR_BRANCH
    return MKL_BRANCHES.get(code, str(code))


def platform() -> str:
    """The *numerics platform* this process runs on, e.g. ``"AuthenticAMD-AVX512-mkl"``: the CPU
    vendor, PyTorch's CPU capability and the trainer's ``sgemm`` backend. In the default mode a
    learned policy's numbers are the same bit for bit on machines of one platform and may differ
    between platforms (two "AMD EPYC" machines may be AVX2 and AVX-512 ones). Imports PyTorch."""
    import torch

    from megadagger.il.fused_adam import sgemm_backend

    vendor = "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            vendor = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("vendor_id")),
                          vendor)
    except OSError:
        pass
    return f"{vendor}-{torch.backends.cpu.get_cpu_capability()}-{sgemm_backend().name}"
