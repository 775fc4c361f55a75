"""No function in ``src/`` is longer than :data:`LIMIT` lines (a long function is cut into named steps)."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
LIMIT = 100  # lines, from ``def`` (decorators excluded) to the function's last line


def long_functions(root: Path, limit: int) -> list[str]:
    """``"file:line name (N lines)"`` for every function or method under ``root`` longer than
    ``limit`` lines (``end_lineno - lineno + 1``; nested functions count in their parent too)."""
    out = []
    for path in sorted(root.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = node.end_lineno - node.lineno + 1
                if n > limit:
                    out.append(f"{path.relative_to(root)}:{node.lineno} {node.name} ({n} lines)")
    return sorted(out)


def test_long_functions_counts_def_to_last_line(tmp_path):
    body = "\n".join(f"    x{i} = {i}" for i in range(4))  # def + 4 lines = 5 lines
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "m.py").write_text(
        "import os\n\n\n@staticmethod\ndef five():\n" + body + "\n\n\n"
        "class C:\n    async def two(self):\n        return 1\n\n\n"
        "def outer():\n    def inner():\n        return 2\n    return inner\n")
    assert long_functions(tmp_path, 5) == []
    assert long_functions(tmp_path, 4) == ["pkg/m.py:5 five (5 lines)"]
    assert long_functions(tmp_path, 1) == sorted(
        ["pkg/m.py:5 five (5 lines)", "pkg/m.py:13 two (2 lines)", "pkg/m.py:17 outer (4 lines)",
         "pkg/m.py:18 inner (2 lines)"])


def test_no_function_in_src_is_longer_than_the_limit():
    offenders = long_functions(SRC, LIMIT)
    assert not offenders, (f"{len(offenders)} function(s) longer than {LIMIT} lines; cut them into "
                           "named steps:\n" + "\n".join(offenders))
