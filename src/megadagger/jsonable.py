"""JSON for the files the package writes: one ``default=`` hook and one NaN-to-null pass.

* :func:`json_default`: ``json.dumps(..., default=json_default)`` writes numpy scalars as numbers,
  numpy arrays as lists and paths as strings; anything else is a ``TypeError`` (or, with
  ``lenient=True``, its ``str``);
* :func:`json_safe`: the same object with every non-finite float (Python or numpy) replaced by
  ``None``, since strict JSON has no NaN or infinity.

Imports nothing from megadagger, so every layer, the learning core included, uses it.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

__all__ = ["json_default", "json_safe"]


def json_default(o: Any, lenient: bool = False) -> Any:
    """``json.dumps(default=...)``: numpy scalars -> their Python value, numpy arrays -> lists,
    paths -> strings.

    Raises:
        TypeError: another type (``lenient``: its ``str`` instead).
    """
    if isinstance(o, np.integer | np.floating | np.bool_):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, os.PathLike):
        return os.fspath(o)
    if lenient:
        return str(o)
    raise TypeError(f"not JSON-able: {type(o).__name__}")


def json_safe(o: Any) -> Any:
    """``o`` with every non-finite float (NaN, ±inf; Python or numpy) replaced by ``None``,
    recursively through dicts, lists and tuples (tuples become lists); finite numpy floats
    become Python floats. Other values are returned as they are."""
    if isinstance(o, float | np.floating):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: json_safe(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [json_safe(v) for v in o]
    return o
