"""The dependency direction the architecture promises, checked on the installed package."""

from __future__ import annotations

import subprocess
import sys

FORBIDDEN_FOR_IL = ("megadagger.sim", "megadagger.tracks", "megadagger.experts", "megadagger.scenarios",
                    "megadagger.experiments", "megadagger.car")


def _modules_after_import(module: str) -> set[str]:
    code = f"import sys, {module}; print('\\n'.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    return set(out.split())


def test_learning_core_imports_no_racing_package() -> None:
    loaded = _modules_after_import("megadagger.il")
    bad = sorted(m for m in loaded if m.startswith(FORBIDDEN_FOR_IL))
    assert not bad, f"megadagger.il pulled in {bad}"


def test_simulator_knows_nothing_about_learning_or_racing_tasks() -> None:
    loaded = _modules_after_import("megadagger.sim")
    bad = sorted(m for m in loaded if m.startswith(("megadagger.il", "megadagger.experts",
                                                    "megadagger.scenarios", "megadagger.experiments")))
    assert not bad, f"megadagger.sim pulled in {bad}"
