"""What every run records about where its numbers came from: versions, git commit, machine."""

from __future__ import annotations

import functools
import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path

from megadagger import numerics

__all__ = ["provenance"]

PACKAGES = ("megadagger", "numpy", "numba", "scipy", "torch", "gymnasium", "pydantic", "pyarrow")


def _git_commit(package_dir: Path | None = None) -> str | None:
    """HEAD of the repository holding ``package_dir``, with ``+dirty`` if that directory differs.

    Only the package's own files count: results written into the same repository (as under
    ``docs/results/``) do not make the code that produced them "dirty". None outside a git checkout,
    and None where the repository around ``package_dir`` does not track it: a package installed
    from a wheel into a virtual environment inside some other repository is not that
    repository's code (its version is in ``provenance()["versions"]["megadagger"]``).
    """
    here = Path(__file__).resolve().parents[1] if package_dir is None else Path(package_dir)
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        if out.returncode != 0:
            return None
        tracked = subprocess.run(["git", "ls-files", "--", "."], cwd=here, capture_output=True,
                                 text=True, timeout=5)
        if tracked.returncode != 0 or not tracked.stdout.strip():
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", "."], cwd=here,
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return out.stdout.strip() + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


@functools.cache
def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; else ``platform.processor()``), for figures and tables:
    results can differ in the last bits between CPU kinds."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


@functools.cache
def provenance() -> dict[str, object]:
    """Package versions, git commit (``+dirty`` if the package source has uncommitted changes), Python,
    machine, the numerics mode and the numerics platform (:func:`megadagger.numerics.platform`:
    the CPU model name alone does not tell an AVX2 machine from an AVX-512 one of the same name).

    ``git_commit`` is None when the package does not run from a git checkout (installed from a
    wheel or an sdist); ``versions["megadagger"]`` then identifies the code.

    Computed once per process, at its first call: the commit of the code that process loaded, even
    if the checkout moves on while it runs.
    """
    versions = {}
    for p in PACKAGES:
        try:
            versions[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            versions[p] = None
    return {"versions": versions, "git_commit": _git_commit(), "python": sys.version.split()[0],
            "platform": platform.platform(), "cpus": os.cpu_count(), "cpu_model": cpu_model(),
            "numerics": numerics.current(), "numerics_platform": numerics.platform()}
