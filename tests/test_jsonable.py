"""One JSON hook (``megadagger.jsonable``): numpy and paths by hand, NaN to null, and no copies
of the helpers elsewhere in ``src/``."""

from __future__ import annotations

import ast
import json
import math
from pathlib import Path

import numpy as np
import pytest

import megadagger
from megadagger.jsonable import json_default, json_safe


def test_numpy_values_paths_and_non_finite_floats_by_hand():
    obj = {"i": np.int64(3), "f": np.float32(0.5), "b": np.bool_(True), "a": np.arange(3),
           "p": Path("runs") / "x", "t": (1.0, math.inf), "n": [np.float64("nan"), -math.inf]}
    text = json.dumps(json_safe(obj), default=json_default, allow_nan=False, sort_keys=True)
    assert json.loads(text) == {"i": 3, "f": 0.5, "b": True, "a": [0, 1, 2],
                                "p": str(Path("runs") / "x"), "t": [1.0, None], "n": [None, None]}
    with pytest.raises(TypeError, match="not JSON-able: object"):
        json_default(object())
    assert json_default({1, 2}, lenient=True) == "{1, 2}"


def test_the_json_helpers_are_defined_only_in_jsonable():
    root = Path(megadagger.__file__).parent
    defs = sorted(f"{p.relative_to(root).as_posix()}:{n.name}" for p in root.rglob("*.py")
                  for n in ast.walk(ast.parse(p.read_text()))
                  if isinstance(n, ast.FunctionDef)
                  and n.name.strip("_") in ("json_default", "json_safe", "finite"))
    assert defs == ["jsonable.py:json_default", "jsonable.py:json_safe"]
