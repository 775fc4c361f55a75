"""Statistics for the results: means with 95% confidence intervals."""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

from megadagger.scenarios.evaluate import wilson_interval

__all__ = ["mean_ci", "rate_ci"]


def mean_ci(values: np.ndarray, level: float = 0.95) -> tuple[float, float, float]:
    """Mean and two-sided Student-t interval over independent trials (NaN bounds for one trial)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return (math.nan, math.nan, math.nan)
    m = float(v.mean())
    if v.size < 2:
        return (m, math.nan, math.nan)
    half = float(stats.t.ppf(0.5 + level / 2, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return (m, m - half, m + half)


def rate_ci(rates: np.ndarray, n_per_trial: int) -> tuple[float, float, float, str]:
    """Mean rate over trials with a 95% interval.

    Three or more trials: the Student-t interval over trial means (training-seed variation).
    Fewer: the Wilson interval of all episodes pooled (evaluation sampling only) — said in the
    returned label so reports can tell readers which one they see.
    """
    r = np.asarray(rates, dtype=np.float64)
    if r.size >= 3:
        m, lo, hi = mean_ci(r)
        return (m, max(0.0, lo), min(1.0, hi), "t over trials")
    k = int(round(float(r.sum()) * n_per_trial))
    lo, hi = wilson_interval(k, n_per_trial * r.size)
    return (float(r.mean()), lo, hi, "Wilson, pooled episodes")
