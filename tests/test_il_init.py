"""``megadagger.il``'s public names: one table (``_LAZY``, name -> submodule) from which
``__all__`` is made, the type checkers' imports agree with it, and every name resolves to the
object of the submodule it names."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import megadagger.il as il


def _type_checking_imports() -> dict[str, str]:
    """name -> submodule of the ``if TYPE_CHECKING:`` imports of ``il/__init__.py``."""
    tree = ast.parse(Path(il.__file__).read_text())
    block = next(n for n in tree.body if isinstance(n, ast.If)
                 and isinstance(n.test, ast.Name) and n.test.id == "TYPE_CHECKING")
    return {a.asname or a.name: imp.module for imp in block.body
            if isinstance(imp, ast.ImportFrom) for a in imp.names}


def test_all_is_the_lazy_table_and_the_type_checking_imports_agree():
    assert il.__all__ == sorted(il._LAZY)
    assert _type_checking_imports() == il._LAZY
    assert len(il.__all__) == len(set(il.__all__))


def test_every_public_name_is_the_object_of_its_submodule():
    for name, mod in il._LAZY.items():
        sub = importlib.import_module(f"megadagger.il.{mod}")
        assert getattr(il, name) is getattr(sub, name), name
    assert set(dir(il)) >= set(il.__all__)
