"""Aggregates over tasks and seeds (rliable): interquartile mean with stratified bootstrap
intervals, performance profiles, probability of improvement.

Scores. On task j with the PD start's cost c_PD (the initial controller's evaluation cost) and
the best method's final cost c_best (the lowest mean final cost among the methods compared), a
seed of a method with final cost c scores

    x = (c_PD - c) / (c_PD - c_best):    0 = no better than the PD start, 1 = the best method,
                                         > 1 better than the best method's mean, < 0 worse
                                         than the start.

A diverged seed (non-finite cost) scores ``floor`` (-1: as far above the start as the best
method is below it), and scores below the floor are clipped to it, so a diverged seed ranks
last and is counted, never dropped. Each method's scores form a (seeds, tasks) matrix X.

    IQM              the interquartile mean: the mean of the middle 50% of all entries of X
                     (scipy.stats.trim_mean(X, 0.25, axis=None): drop the lowest and highest
                     25% by count, average the rest), robust to a few outlying seeds and less
                     noisy than the median.
    interval         stratified bootstrap (Agarwal et al., NeurIPS 2021, "Deep RL at the edge
                     of the statistical precipice"): each replicate resamples the seeds of
                     every task with replacement, separately per task; the interval is the
                     (2.5%, 97.5%) percentile of the statistic over ``reps`` replicates ("over
                     seeds"). With ``task_bootstrap`` the tasks are resampled too ("over seeds
                     and tasks": how the aggregate would move on another set of tasks).
    profile          P(tau) = fraction of all entries of X with score > tau, for a grid of tau,
                     with bootstrap bands: the whole score distribution, not one number.
    improvement      P(X > Y) = mean over tasks j of P(x_j > y_j), with x_j and y_j independent
                     seeds of the two methods on task j; P(x > y) = (#{x_a > y_b} + 0.5
                     #{x_a = y_b}) / (n_x n_y) over every pair of seeds (the Mann-Whitney U
                     statistic divided by n_x n_y). 0.5 means neither is ahead; intervals
                     from the independent stratified bootstrap (each method's seeds resampled
                     separately).

The per-task curves and tables keep the Student-t intervals of :mod:`pgsd_jax.stats`.

rliable draws its bootstrap indices from numpy's global generator (``np.random.choice`` in
``StratifiedBootstrap.update_indices``, rliable 1.2.0) whatever generator it is handed, so every
call here seeds that generator with ``seed`` for its duration and restores its state after:
the same call gives the same intervals.
"""

from __future__ import annotations

import contextlib
import types
from dataclasses import dataclass, field

import numpy as np

FLOOR = -1.0
"""Score of a diverged seed, and the lowest score kept (lower ones are clipped to it)."""
REPS = 2000
"""Bootstrap replicates per interval."""
LEVEL = 0.95


def _rliable() -> tuple[types.ModuleType, types.ModuleType]:
    """rliable's ``library`` and ``metrics`` modules, imported on first use: they import arch,
    pandas and numba (1.5 s measured here), which every ``pgsd`` command would otherwise pay at
    start-up for the one subcommand (``pgsd table``) and the sweep report that aggregate."""
    # deferred import: the cost above, for the few commands that aggregate
    from rliable import library, metrics

    return library, metrics


@contextlib.contextmanager
def _global_seed(seed: int):
    """numpy's global generator seeded with ``seed`` inside, restored after (rliable's
    bootstrap draws from it; see the module docstring)."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def _check_reps_seed(reps, seed) -> None:
    if isinstance(reps, bool) or not isinstance(reps, int | np.integer) or reps < 1:
        raise ValueError(f"reps: expected a positive number of bootstrap replicates, got {reps!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed: expected a non-negative integer, got {seed!r}")


def check_scores(scores: dict, min_methods: int = 1, min_seeds: int = 2) -> dict:
    """``scores`` ({method: (seeds, tasks)}) as float arrays, checked: at least ``min_methods``
    methods, each a 2-D matrix of at least ``min_seeds`` seeds and one task, every method over
    the same tasks, no NaN or infinite entry (a diverged seed must be scored first, e.g. by
    :func:`normalised_scores`). ValueError naming the method otherwise."""
    if not isinstance(scores, dict) or len(scores) < min_methods:
        got = sorted(scores) if isinstance(scores, dict) else type(scores).__name__
        raise ValueError(
            f"scores: expected a dict of at least {min_methods} method(s) -> (seeds, tasks) "
            f"scores, got {got}"
        )
    out, tasks = {}, None
    for name, x in scores.items():
        try:
            x = np.asarray(x, np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(
                f"scores[{name!r}]: expected a numeric (seeds, tasks) array: {err}"
            ) from None
        if x.ndim != 2 or x.shape[0] < min_seeds or x.shape[1] < 1:
            raise ValueError(
                f"scores[{name!r}]: expected shape (seeds, tasks) with at least {min_seeds} "
                f"seeds and 1 task, got {x.shape}"
            )
        bad = ~np.isfinite(x)
        if bad.any():
            where = [tuple(map(int, ij)) for ij in np.argwhere(bad)[:5]]
            raise ValueError(
                f"scores[{name!r}]: {int(bad.sum())} NaN or infinite entries at (seed, task) "
                f"{where}{' ...' if bad.sum() > 5 else ''}: diverged seeds? score them first "
                f"(normalised_scores gives them the floor {FLOOR:g}), do not drop them"
            )
        if tasks is not None and x.shape[1] != tasks:
            raise ValueError(
                f"scores[{name!r}]: expected {tasks} tasks like the other methods, got {x.shape[1]}"
            )
        tasks = x.shape[1]
        out[name] = x
    return out


def normalised_scores(final, pd: float, best: float, floor: float = FLOOR):
    """Scores (c_PD - c) / (c_PD - c_best) of final costs ``final`` (any shape) on one task,
    with non-finite costs (diverged seeds) and scores below ``floor`` set to ``floor``.
    Returns (scores, diverged (bool, like final))."""
    pd, best = float(pd), float(best)
    if not (np.isfinite(pd) and np.isfinite(best)):
        raise ValueError(f"pd, best: expected finite costs, got pd = {pd!r}, best = {best!r}")
    if not pd > best:
        raise ValueError(
            f"best: expected the best method's final cost below the PD start's {pd:.6g}, got "
            f"{best:.6g}: no method improved on the start, so scores between them are undefined"
        )
    final = np.asarray(final, np.float64)
    diverged = ~np.isfinite(final)
    with np.errstate(invalid="ignore"):
        x = (pd - final) / (pd - best)
    return np.where(diverged, floor, np.maximum(x, floor)), diverged


def iqm(x) -> float:
    """The interquartile mean of every entry of ``x``: the 25% trimmed mean (rliable's
    ``aggregate_iqm``)."""
    _, rly_metrics = _rliable()
    return float(rly_metrics.aggregate_iqm(np.asarray(x, np.float64)))


def iqm_ci(
    scores: dict,
    reps: int = REPS,
    seed: int = 0,
    task_bootstrap: bool = False,
    level: float = LEVEL,
) -> dict:
    """{method: (IQM, lo, hi)} over each method's (seeds, tasks) scores, with the stratified
    bootstrap's percentile interval (over seeds; also over tasks with ``task_bootstrap``)."""
    scores = check_scores(scores)
    _check_reps_seed(reps, seed)
    rly, rly_metrics = _rliable()
    with _global_seed(seed):
        point, interval = rly.get_interval_estimates(
            scores,
            lambda x: np.array([rly_metrics.aggregate_iqm(x)]),
            task_bootstrap=task_bootstrap,
            reps=int(reps),
            confidence_interval_size=level,
        )
    return {k: (float(point[k][0]), *map(float, interval[k][:, 0])) for k in scores}


def probability_of_improvement(x, y) -> float:
    """P(X > Y) of (seeds, tasks) scores x and y: mean over tasks of the Mann-Whitney U of
    x's seeds against y's divided by n_x n_y (ties count half; rliable's metric)."""
    s = check_scores({"x": x, "y": y}, min_methods=2, min_seeds=1)
    _, rly_metrics = _rliable()
    return float(rly_metrics.probability_of_improvement(s["x"], s["y"]))


def _improvement(x, y) -> np.ndarray:
    """P(X > Y) as rliable's metric computes it (mean over tasks of U / (n_x n_y)), by counting
    every pair of seeds with numpy: (seeds_x, tasks), (seeds_y, tasks) -> (1,). The bootstrap's
    statistic: scipy's mannwhitneyu per task and replicate (p-values included) made 2000
    replicates of three pairs take 25 s here; the count is the same number (tested)."""
    d = x[:, None, :] - y[None, :, :]
    return np.array([np.mean((d > 0).mean(axis=(0, 1)) + 0.5 * (d == 0).mean(axis=(0, 1)))])


def improvement_table(scores: dict, reps: int = REPS, seed: int = 0, level: float = LEVEL) -> dict:
    """{(X, Y): (P(X > Y), lo, hi)} for every ordered pair of distinct methods, intervals from
    rliable's independent stratified bootstrap (each method's seeds resampled on their own,
    within each task). Each unordered pair is bootstrapped once: per replicate P(Y > X) =
    1 - P(X > Y) (every pair of seeds is counted once on one side or shared as a tie), so
    (Y, X) gets (1 - P, 1 - hi, 1 - lo)."""
    scores = check_scores(scores, min_methods=2)
    _check_reps_seed(reps, seed)
    names = list(scores)
    pairs = {(a, b): [scores[a], scores[b]] for i, a in enumerate(names) for b in names[i + 1 :]}
    rly, _ = _rliable()
    with _global_seed(seed):
        _, interval = rly.get_interval_estimates(
            pairs, _improvement, reps=int(reps), confidence_interval_size=level
        )
    out = {}
    for a, b in pairs:
        p = probability_of_improvement(scores[a], scores[b])
        lo, hi = map(float, interval[(a, b)][:, 0])
        out[(a, b)] = (p, lo, hi)
        out[(b, a)] = (1.0 - p, 1.0 - hi, 1.0 - lo)
    return {(a, b): out[(a, b)] for a in names for b in names if a != b}


def taus_for(scores: dict, n: int = 101) -> np.ndarray:
    """A grid of thresholds for :func:`performance_profile`: from min(0, lowest score) to
    max(1, highest score), ``n`` points."""
    scores = check_scores(scores, min_seeds=1)
    every = np.concatenate([x.ravel() for x in scores.values()])
    return np.linspace(min(0.0, every.min()), max(1.0, every.max()), n)


def _score_distribution(x, taus) -> np.ndarray:
    """Fraction of the entries of x above each tau: rliable's default profile
    (``score_distributions``, an np.vectorize over taus) as one broadcast comparison."""
    return (np.asarray(x).reshape(-1, 1) > np.asarray(taus).reshape(1, -1)).mean(axis=0)


def performance_profile(
    scores: dict, taus=None, reps: int = REPS, seed: int = 0, level: float = LEVEL
) -> tuple[np.ndarray, dict, dict]:
    """(taus (K,), {method: P(score > tau) (K,)}, {method: (2, K) lower and upper band}): the
    fraction of all (seed, task) entries above each threshold, with stratified bootstrap
    bands."""
    scores = check_scores(scores)
    _check_reps_seed(reps, seed)
    taus = taus_for(scores) if taus is None else np.asarray(taus, np.float64)
    if taus.ndim != 1 or taus.size < 2 or not np.all(np.isfinite(taus)):
        raise ValueError(f"taus: expected at least 2 finite thresholds, got shape {taus.shape}")
    rly, _ = _rliable()
    with _global_seed(seed):
        profiles, bands = rly.create_performance_profile(
            scores,
            taus,
            custom_profile_func=_score_distribution,
            reps=int(reps),
            confidence_interval_size=level,
        )
    return (
        taus,
        {k: np.asarray(v) for k, v in profiles.items()},
        {k: np.asarray(v) for k, v in bands.items()},
    )


@dataclass
class Summary:
    """What :func:`summarise` computes from one score matrix per method.

    tasks: task labels (the columns of every matrix); scores: {method: (seeds, tasks)};
    diverged: {method: (tasks,) diverged seeds per task}; iqm and iqm_tasks: {method: (IQM,
    lo, hi)} with the bootstrap over seeds, and over seeds and tasks; improvement: {(X, Y):
    (P(X > Y), lo, hi)}; taus, profiles, bands: :func:`performance_profile`; reps, seed."""

    tasks: list
    scores: dict
    diverged: dict
    iqm: dict
    iqm_tasks: dict
    improvement: dict
    taus: np.ndarray
    profiles: dict
    bands: dict
    reps: int
    seed: int
    notes: list = field(default_factory=list)


def summarise(
    scores: dict,
    tasks: list,
    diverged: dict | None = None,
    reps: int = REPS,
    seed: int = 0,
) -> Summary:
    """IQM (over seeds; over seeds and tasks), probability of improvement for every ordered
    pair, and the performance profile of ``scores`` ({method: (seeds, tasks)}, at least two
    methods); ``tasks``: the column labels; ``diverged``: {method: (tasks,)} counts to carry."""
    scores = check_scores(scores, min_methods=2)
    width = next(iter(scores.values())).shape[1]
    if len(tasks) != width:
        raise ValueError(f"tasks: expected {width} labels (one per column), got {len(tasks)}")
    taus, profiles, bands = performance_profile(scores, reps=reps, seed=seed)
    return Summary(
        tasks=list(tasks),
        scores=scores,
        diverged=diverged or {k: np.zeros(width, int) for k in scores},
        iqm=iqm_ci(scores, reps, seed),
        iqm_tasks=iqm_ci(scores, reps, seed, task_bootstrap=True),
        improvement=improvement_table(scores, reps, seed),
        taus=taus,
        profiles=profiles,
        bands=bands,
        reps=reps,
        seed=seed,
    )
