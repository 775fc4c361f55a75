"""Names, colours and number formats shared by every section of the report.

Importing this module selects matplotlib's non-interactive ``Agg`` backend before pyplot is
loaded; the sections take ``plt`` from here.
"""

from __future__ import annotations

import contextlib
import math
import warnings
from collections.abc import Iterator
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["COLORS", "METHOD_LABELS", "PAPER_ORDER", "SUMMARIES", "plt"]

METHOD_LABELS = {"mega-dagger": "MEGA-DAgger", "hg-dagger-filter": "HG-DAgger + filter",
                 "hg-dagger": "HG-DAgger", "dagger": "DAgger", "bc": "BC",
                 "hg-dagger-random-trunc": "HG-DAgger + random truncation", "iwr": "IWR",
                 "ensemble-dagger": "EnsembleDAgger", "thrifty-dagger": "ThriftyDAgger",
                 "ileed": "ILEED-style", "ileed-filter": "ILEED-style + filter"}
COLORS = {"mega-dagger": "C3", "hg-dagger-filter": "C0", "hg-dagger": "C2", "dagger": "C1", "bc": "C4",
          "hg-dagger-random-trunc": "C7", "iwr": "C5",
          "ensemble-dagger": "C6", "thrifty-dagger": "C8", "ileed": "C9", "ileed-filter": "tab:olive"}


# The paper's Fig. 6 order (a lower tier above every higher tier): MEGA-DAgger > HG-DAgger + filter >
# HG-DAgger > DAgger, BC ("DAgger and BC worst"; the paper does not order those two).
PAPER_ORDER = {"mega-dagger": 0, "hg-dagger-filter": 1, "hg-dagger": 2, "dagger": 3, "bc": 3}
# the summaries of a learning curve that the verdicts check: key, words, headline_table column
SUMMARIES = (("best", "best checkpoint (held out)", "overtake"),
             ("mean", "mean over checkpoints", "mean_overtake"),
             ("final", "final checkpoint", "final_overtake"))


def _pct(x: float) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f}%"


def _fmt_ci(m: float, lo: float, hi: float) -> str:
    if math.isnan(lo):
        return _pct(m)
    return f"{_pct(m)} [{100 * lo:.0f}, {100 * hi:.0f}]"


def _verdict(ok: bool | None) -> str:
    return {True: "**agrees**", False: "**differs**", None: "not measured"}[ok]


def _holds(ok: bool, *values: float) -> bool | None:
    """``ok``, unless a value it was computed from is NaN or inf: then None ("not measured"), so
    that a non-finite rate never passes (nor fails) a comparison with the paper."""
    return bool(ok) if all(math.isfinite(float(v)) for v in values) else None



def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)


def _fmt_diff(m: float, lo: float, hi: float) -> str:
    """A difference of rates in percentage points with its interval (no interval with one pair)."""
    if not math.isfinite(m):
        return "–"
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return f"{100 * m:+.1f} pp (1 pair)"
    return f"{100 * m:+.1f} pp [{100 * lo:+.1f}, {100 * hi:+.1f}]"


def _std(v: np.ndarray) -> str:
    return f"{v.std(ddof=1):.3f}" if v.size > 1 else "–"


def _label(name: str) -> str:
    if name.startswith("expert-"):
        return f"Expert {name.split('-')[1]}"
    return METHOD_LABELS.get(name, name)


def _rolling_nanmean(y: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over ``window`` points, ignoring NaN (rounds without an update)."""
    valid = ~np.isnan(y)
    sums = np.concatenate([[0.0], np.cumsum(np.where(valid, y, 0.0))])
    counts = np.concatenate([[0], np.cumsum(valid)])
    end = np.arange(1, y.size + 1)
    start = np.maximum(0, end - window)
    n = counts[end] - counts[start]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, (sums[end] - sums[start]) / np.maximum(n, 1), np.nan)


@contextlib.contextmanager
def _quiet_nanmean() -> Iterator[None]:
    """Silence numpy's 'mean of empty slice' warning (all-NaN columns are expected)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=RuntimeWarning)
        yield


def _slug(s: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in Path(s).name)
