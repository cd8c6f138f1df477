"""Statistics over seeds: means with t-based 95% confidence intervals.

For n seeds with sample mean xbar and sample standard deviation sd (ddof = 1), the interval is
xbar +/- t_{n-1, (1+level)/2} * sd / sqrt(n), the Student t quantile (not 1.96), which matters
at the paper's 10 and 20 seeds (t = 2.26 and 2.09).
"""

from __future__ import annotations

import numpy as np
from scipy import stats as _st


def t_quantile(n: int, level: float = 0.95) -> float:
    """The two-sided Student t quantile for n samples (n - 1 degrees of freedom)."""
    if n < 2:
        return float("nan")
    return float(_st.t.ppf(0.5 + level / 2, n - 1))


def mean_ci(x, level: float = 0.95, axis: int = 0):
    """(mean, lo, hi) over ``axis``; NaN entries (diverged seeds) are left out per column.

    x: (seeds, ...) -> each (...). With fewer than two finite values the bounds are NaN.
    """
    x = np.asarray(x, np.float64)
    finite = np.isfinite(x)
    n = finite.sum(axis=axis)
    safe = np.where(finite, x, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = safe.sum(axis=axis) / n
        dev = np.where(finite, x - np.expand_dims(mean, axis), 0.0)
        sd = np.sqrt((dev**2).sum(axis=axis) / (n - 1))
        tq = np.vectorize(lambda k: t_quantile(int(k), level), otypes=[float])(n)
        half = tq * sd / np.sqrt(n)
    return mean, mean - half, mean + half


def inside_ci(x, y, width: int, level: float = 0.95):
    """Per bin of ``width`` steps: is the seed mean of x inside the CI of y? x, y: (seeds, T)
    -> (T // width,) bool. The check of two learning curves agreeing bin by bin."""
    mean, _, _ = mean_ci(binned(x, width), level)
    _, lo, hi = mean_ci(binned(y, width), level)
    return (lo <= mean) & (mean <= hi)


def binned(x, width: int):
    """Means over consecutive bins of ``width`` steps along the last axis: (..., T) ->
    (..., T // width). A trailing partial bin is dropped."""
    x = np.asarray(x)
    nb = x.shape[-1] // width
    return x[..., : nb * width].reshape(*x.shape[:-1], nb, width).mean(axis=-1)
