"""Statistics over seeds: means with t-based 95% confidence intervals; speed of a learning curve.

For n seeds with sample mean xbar and sample standard deviation sd (ddof = 1), the interval is
xbar +/- t_{n-1, (1+level)/2} * sd / sqrt(n), the Student t quantile (not 1.96), which matters
at the paper's 10 and 20 seeds (t = 2.26 and 2.09). These are the per-task curve and table
intervals; aggregates over tasks (IQM, profiles, probability of improvement with bootstrap
intervals) are in :mod:`pgsd_jax.analysis.aggregate`.

Speed, per seed, from its one-step costs c_0 .. c_{T-1} cut into bins of w steps with means
b_0 .. b_{N-1} (N = T // w):

    time to target   t* = w (k + 1), k the last bin with b_k >= target (t* = 0 when every bin is
                     below): the first step from which every bin stays below the target. Not a
                     first touch: a seed that dips below and comes back above is timed from after
                     its last excursion. NaN ("n/a") when the last bin is not below (the seed
                     never stays there) or any bin is NaN (it diverged).
    area under curve mean_t c_t over the whole run: the mean one-step cost, which rewards
                     learning early as much as ending low. NaN for a diverged seed.

The common target of a task is ``factor`` (2) times the lowest mean final cost among the
methods compared on it (:func:`common_target`), so every method is timed to the same cost.
"""

from __future__ import annotations

import numpy as np
from scipy.special import stdtrit


def t_quantile(n: int, level: float = 0.95) -> float:
    """The two-sided Student t quantile for n samples (n - 1 degrees of freedom)."""
    if n < 2:
        return float("nan")
    # scipy.stats.t.ppf's own function; scipy.special imports in half the time of scipy.stats
    return float(stdtrit(n - 1, 0.5 + level / 2))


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


def bootstrap_ci(x, level: float = 0.95, axis: int = 0, reps: int = 2000, seed: int = 0):
    """(mean, lo, hi) over ``axis`` with the percentile bootstrap interval of the mean: the
    (1 - level)/2 and (1 + level)/2 quantiles of the means of ``reps`` resamples of the finite
    entries (with replacement, a fixed seed). Unlike the t interval it stays inside the data's
    range, so it is the band drawn on a log axis (a t band's lower edge goes negative on
    skewed costs). x: (seeds, ...) -> each (...); NaN bounds with fewer than two finite values.
    Written by hand: scipy.stats.bootstrap handles neither NaN entries nor a batch of columns
    with different counts."""
    x = np.moveaxis(np.asarray(x, np.float64), axis, 0)
    flat = x.reshape(x.shape[0], -1)
    mean, lo, hi = (np.full(flat.shape[1], np.nan) for _ in range(3))
    rng = np.random.default_rng(seed)
    for j in range(flat.shape[1]):
        v = flat[np.isfinite(flat[:, j]), j]
        if v.size == 0:
            continue
        mean[j] = v.mean()
        if v.size > 1:
            means = v[rng.integers(0, v.size, (reps, v.size))].mean(axis=1)
            lo[j], hi[j] = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    shape = x.shape[1:]
    return mean.reshape(shape), lo.reshape(shape), hi.reshape(shape)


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


def time_to_target(cost, target, bin: int = 20):
    """Per seed, the first step after which the ``bin``-step binned cost stays below ``target``
    (see the module docstring): (seeds, T) -> (seeds,) float, a multiple of ``bin``; NaN where the
    seed never stays below (its last bin is not below) or has a NaN bin (diverged).

    ``target``: a number, or a per-step level (T,) (e.g. a periodic controller's cost at the
    same point of its cycle), binned as the cost is, so each bin is compared with its own."""
    if isinstance(bin, bool) or not isinstance(bin, int | np.integer) or bin <= 0:
        raise ValueError(f"bin: expected a positive integer number of steps, got {bin!r}")
    try:
        target = np.asarray(target, np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"target: expected a finite number, got {target!r}") from None
    if not np.all(np.isfinite(target)) or target.size == 0:
        raise ValueError(f"target: expected a finite number (or one per step), got {target!r}")
    cost = np.asarray(cost, np.float64)
    if cost.ndim != 2 or cost.shape[0] == 0 or cost.shape[1] < bin:
        raise ValueError(
            f"cost: expected shape (seeds, T) with seeds >= 1 and T >= bin = {bin}, "
            f"got {cost.shape}"
        )
    if target.ndim == 1 and target.shape[0] != cost.shape[1]:
        raise ValueError(
            f"target: expected a number or one level per step ({cost.shape[1]},), "
            f"got shape {target.shape}"
        )
    if target.ndim > 1:
        raise ValueError(f"target: expected a number or shape (T,), got shape {target.shape}")
    per_bin = binned(cost, bin)
    level = binned(target, bin) if target.ndim == 1 else target
    with np.errstate(invalid="ignore"):
        above = ~(per_bin < level)  # a NaN bin (diverged) counts as not below
    n = per_bin.shape[1]
    last_above = np.where(above.any(axis=1), n - 1 - np.argmax(above[:, ::-1], axis=1), -1)
    out = ((last_above + 1) * bin).astype(np.float64)
    return np.where(above[:, -1], np.nan, out)


def area_under_curve(cost):
    """Per seed, the mean one-step cost over the whole run (the area under its learning curve
    divided by its length): (seeds, T) -> (seeds,); NaN for a seed with a NaN step."""
    cost = np.asarray(cost, np.float64)
    if cost.ndim != 2 or cost.shape[0] == 0 or cost.shape[1] == 0:
        raise ValueError(f"cost: expected shape (seeds, T) with seeds, T >= 1, got {cost.shape}")
    return cost.mean(axis=1)


def common_target(final_means: dict, factor: float = 2.0) -> float:
    """``factor`` times the lowest of the methods' mean final costs (NaN means, of methods whose
    every seed diverged, are skipped): the time-to-target threshold shared by every method of a
    task. final_means: {method: mean final cost}."""
    if isinstance(factor, bool) or not isinstance(factor, int | float) or not factor > 0:
        raise ValueError(f"factor: expected a positive number, got {factor!r}")
    values = {k: float(v) for k, v in final_means.items()}
    finite = [v for v in values.values() if np.isfinite(v)]
    if not finite:
        raise ValueError(
            f"final_means: expected at least one method with a finite mean final cost, got "
            f"{values} (every seed of every method diverged?)"
        )
    return factor * min(finite)


TARGET_FACTOR = 2.0
"""The common target of a task: this many times the lowest mean final cost
(:func:`common_target`)."""


def without_diverged(cost, diverged) -> tuple[np.ndarray, np.ndarray]:
    """(a float64 copy of cost (seeds, T) with every step of a diverged seed NaN, diverged
    (seeds,) bool): the costs every mean, CI and curve here is taken over."""
    cost = np.array(cost, np.float64)
    diverged = np.asarray(diverged, bool)
    cost[diverged] = np.nan
    return cost, diverged


def masked_cost(results: dict, method: str) -> tuple[np.ndarray, np.ndarray]:
    """:func:`without_diverged` of ``method`` in a results dict (``M_cost`` and ``M_diverged``,
    as results.npz holds them)."""
    return without_diverged(results[f"{method}_cost"], results[f"{method}_diverged"])


def mean_ci_floats(x, level: float = 0.95) -> tuple[float, float, float]:
    """:func:`mean_ci` of a 1-D sample as three floats (mean, lo, hi); NaNs left out."""
    mean, lo, hi = mean_ci(np.asarray(x, np.float64).reshape(-1), level)
    return float(mean), float(lo), float(hi)
