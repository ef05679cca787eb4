"""Statistics over seeds: means with Student-t confidence intervals and differences of means.

A training run is one sample: the unit of replication is the seed, not the episode (episodes of one
policy are correlated through its parameters). Every interval here is over per-seed means.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import stats as sp_stats


def mean_ci(values: Sequence[float], level: float = 0.95) -> dict[str, float | int | None]:
    """Mean of per-seed values with its two-sided Student-t interval.

    Args:
        values: one number per seed (NaN entries are dropped).
        level: confidence level in (0, 1).

    Returns:
        ``{"mean", "sd", "lo", "hi", "n"}``; ``sd``/``lo``/``hi`` are None for fewer than two
        seeds (an interval needs a spread), everything is None for none.
    """
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level}")
    v = np.asarray([x for x in values if x is not None], np.float64)
    v = v[~np.isnan(v)]
    n = int(v.size)
    if n == 0:
        return {"mean": None, "sd": None, "lo": None, "hi": None, "n": 0}
    m = float(v.mean())
    if n < 2:
        return {"mean": m, "sd": None, "lo": None, "hi": None, "n": 1}
    sd = float(v.std(ddof=1))
    half = float(sp_stats.t.ppf(0.5 + level / 2, n - 1)) * sd / math.sqrt(n)
    return {"mean": m, "sd": sd, "lo": m - half, "hi": m + half, "n": n}


def diff_ci(a: Sequence[float], b: Sequence[float], level: float = 0.95) -> dict:
    """Difference of means ``mean(a) - mean(b)`` with Welch's t interval.

    Returns:
        ``{"diff", "lo", "hi", "n_a", "n_b", "df"}``; the interval is None unless both samples
        have at least two values (and a non-zero pooled spread).
    """
    x = np.asarray(a, np.float64)
    y = np.asarray(b, np.float64)
    x, y = x[~np.isnan(x)], y[~np.isnan(y)]
    out = {"diff": None, "lo": None, "hi": None, "n_a": int(x.size), "n_b": int(y.size), "df": None}
    if x.size == 0 or y.size == 0:
        return out
    d = float(x.mean() - y.mean())
    out["diff"] = d
    if x.size < 2 or y.size < 2:
        return out
    va, vb = x.var(ddof=1) / x.size, y.var(ddof=1) / y.size
    se = math.sqrt(va + vb)
    if se == 0:
        out.update(lo=d, hi=d)
        return out
    df = (va + vb) ** 2 / (va**2 / (x.size - 1) + vb**2 / (y.size - 1))
    half = float(sp_stats.t.ppf(0.5 + level / 2, df)) * se
    out.update(lo=d - half, hi=d + half, df=float(df))
    return out


def verdict(diff: dict, expect_positive: bool = True) -> str:
    """The claim's status from a difference of means (claim: the difference is positive, or
    negative with ``expect_positive=False``): "held" when the 95 % interval excludes 0 in the
    claimed direction, "not held" when it excludes 0 the other way, else "undecided"."""
    if diff.get("diff") is None:
        return "not yet tested"
    lo, hi = diff.get("lo"), diff.get("hi")
    if lo is None or hi is None:
        return "undecided (one seed)"
    sign = 1.0 if expect_positive else -1.0
    lo_s, hi_s = sorted((sign * lo, sign * hi))
    if lo_s > 0:
        return "held"
    if hi_s < 0:
        return "not held"
    return "undecided"
