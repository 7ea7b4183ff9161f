"""Summary statistics over seeds in the style of rliable (Agarwal et al., 2021), in plain numpy.

- :func:`iqm`: the interquartile mean, the mean of the middle 50 % of the values. Like rliable (which
  calls ``scipy.stats.trim_mean(x, 0.25)``), ``floor(0.25 * n)`` values are cut from each end of the
  sorted array, so for n = 5 seeds it is the mean of the middle three and for n < 4 the plain mean.
- :func:`bootstrap_ci`: a percentile bootstrap confidence interval over seeds: resample the n values
  with replacement ``n_resamples`` times (a fixed RNG seed, so the interval is reproducible), compute
  the statistic of each resample, and take the ``(1 - confidence) / 2`` and ``(1 + confidence) / 2``
  quantiles of those statistics.
- :func:`summarize`: everything the thesis tables report for one variant.

With 5 seeds these intervals are wide and optimistic (a bootstrap cannot see beyond the 5 values it
is given); they are reported to show the spread, not as significance tests.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

DEFAULT_RESAMPLES = 10_000
DEFAULT_CONFIDENCE = 0.95
DEFAULT_SEED = 0


def _as_1d(x) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 1:
        a = a.reshape(-1)
    if a.size == 0:
        raise ValueError("need at least one value")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"values must be finite, got {a}")
    return a


def iqm(x, axis: int = -1) -> np.ndarray | float:
    """Interquartile mean along ``axis``: sort, drop ``floor(n / 4)`` values at each end, average."""
    a = np.sort(np.asarray(x, dtype=np.float64), axis=axis)
    n = a.shape[axis]
    if n == 0:
        raise ValueError("need at least one value")
    k = int(np.floor(0.25 * n))
    middle = np.take(a, np.arange(k, n - k), axis=axis)
    out = middle.mean(axis=axis)
    return float(out) if np.ndim(out) == 0 else out


def mean(x, axis: int = -1) -> np.ndarray | float:
    out = np.asarray(x, dtype=np.float64).mean(axis=axis)
    return float(out) if np.ndim(out) == 0 else out


STATISTICS: dict[str, Callable] = {"mean": mean, "iqm": iqm}


def bootstrap_ci(x, statistic: str | Callable = "mean", *, n_resamples: int = DEFAULT_RESAMPLES,
                 confidence: float = DEFAULT_CONFIDENCE, seed: int = DEFAULT_SEED) -> tuple[float, float]:
    """Percentile bootstrap ``(low, high)`` interval of ``statistic`` over the values ``x``.

    ``statistic``: "mean", "iqm", or a function ``f(samples [R, n], axis=-1) -> [R]``.
    The same ``seed`` always gives the same interval; a constant array gives a point interval.
    """
    a = _as_1d(x)
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if n_resamples < 1:
        raise ValueError(f"n_resamples must be >= 1, got {n_resamples}")
    f = STATISTICS[statistic] if isinstance(statistic, str) else statistic
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, a.size, size=(n_resamples, a.size))
    values = np.asarray(f(a[idx], axis=-1), dtype=np.float64)
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(values, [alpha, 1.0 - alpha])
    # A constant array: every resample statistic is the same number up to float rounding of the sum.
    if np.ptp(a) == 0.0:
        low = high = float(a[0])
    return float(low), float(high)


def summarize(x, *, n_resamples: int = DEFAULT_RESAMPLES, confidence: float = DEFAULT_CONFIDENCE,
              seed: int = DEFAULT_SEED) -> dict[str, float | int]:
    """``n, mean, iqm, ci_low, ci_high`` (bootstrap CI of the mean), ``min, max, std`` of ``x``."""
    a = _as_1d(x)
    low, high = bootstrap_ci(a, "mean", n_resamples=n_resamples, confidence=confidence, seed=seed)
    return {"n": int(a.size), "mean": float(a.mean()), "iqm": iqm(a), "ci_low": low, "ci_high": high,
            "min": float(a.min()), "max": float(a.max()), "std": float(a.std())}


def difference_ci(a, b, *, paired: bool = False, n_resamples: int = DEFAULT_RESAMPLES,
                  confidence: float = DEFAULT_CONFIDENCE, seed: int = DEFAULT_SEED) -> tuple[float, float, float]:
    """``(mean(a) - mean(b), low, high)``: the difference of two groups' means with a percentile
    bootstrap interval. ``paired`` (``a[i]`` and ``b[i]`` ran the same seed, so they share an
    initialisation and a warm-up): the per-seed differences resampled together; else each group
    resampled on its own."""
    x, y = _as_1d(a), _as_1d(b)
    rng = np.random.default_rng(seed)
    if paired:
        if x.size != y.size:
            raise ValueError(f"paired groups need the same size, got {x.size} and {y.size}")
        d = x - y
        diffs = d[rng.integers(0, d.size, size=(n_resamples, d.size))].mean(axis=1)
    else:
        diffs = (x[rng.integers(0, x.size, size=(n_resamples, x.size))].mean(axis=1)
                 - y[rng.integers(0, y.size, size=(n_resamples, y.size))].mean(axis=1))
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(diffs, [alpha, 1.0 - alpha])
    return float(x.mean() - y.mean()), float(low), float(high)
