"""How much does PGSD depend on getting S right? Learn with many wrong S at once.

From the task's S (n, m), variants with some entries wrong:

    one at a time   every entry changed alone: a nonzero entry flipped ("flip") or zeroed
                    ("zero"); a zero entry set to +1 or -1 ("add")
    random          k entries at once (k = 1..the number of entries), each set to a random
                    other value of {-1, 0, +1}, ``draws`` draws per k ("random")

Only entries of the cost rows are changed by default: for a state the cost does not weigh, the
row of S multiplies a zero gradient, so changing it changes nothing (tests check this exactly).
``Problem.S`` is a traced pytree leaf, so all variants learn in one ``jit(vmap(vmap(run)))``
(variants x seeds) without recompiling. The final cost of a seed is its mean one-step cost over
the last ``last`` steps of the online run; a diverged seed counts as diverged, not as a cost.
``summarise`` gives per variant the mean over its seeds and per number of wrong entries the
median over variants, which the figure (:mod:`pgsd_jax.plotting.wrong_s`) draws.
"""

from __future__ import annotations

import warnings

import jax
import numpy as np

from pgsd_jax import stats
from pgsd_jax.learning.learn import make_learner


def s_variants(S, rows, key, draws: int = 5):
    """S variants. S (n, m); rows (n,) bool: the rows whose entries may change.

    Returns (S_stack (V, n, m), kind (V,) str, n_wrong (V,) int, entry (V,) str), the original
    first (kind "original").
    """
    S = np.asarray(S, np.float64)
    rng = np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel().tolist())
    cells = [(i, j) for i in np.flatnonzero(rows) for j in range(S.shape[1])]
    out = [(S.copy(), "original", "")]
    for i, j in cells:
        if S[i, j] != 0:
            for kind, value in (("flip", -S[i, j]), ("zero", 0.0)):
                V = S.copy()
                V[i, j] = value
                out.append((V, kind, f"S[{i},{j}] {S[i, j]:+.0f} -> {value:+.0f}"))
        else:
            for value in (1.0, -1.0):
                V = S.copy()
                V[i, j] = value
                out.append((V, "add", f"S[{i},{j}] 0 -> {value:+.0f}"))
    for k in range(1, len(cells) + 1):
        for _ in range(draws):
            V = S.copy()
            for c in rng.choice(len(cells), size=k, replace=False):
                i, j = cells[c]
                V[i, j] = rng.choice([v for v in (-1.0, 0.0, 1.0) if v != S[i, j]])
            out.append((V, "random", ""))
    stack = np.stack([v for v, _, _ in out])
    n_wrong = np.sum(stack != S, axis=(1, 2))
    return stack, np.array([k for _, k, _ in out]), n_wrong, np.array([e for _, _, e in out])


def learn_with_each_s(problem, estimator, optimizer, keys, S_stack, steps: int, last: int):
    """Learn with every S at once. S_stack (V, n, m); keys (seeds, 2).

    Returns (final cost (V, seeds) NaN where diverged, diverged (V, seeds) bool).
    """
    learner = make_learner(estimator, optimizer, steps // problem.H)
    axes = jax.tree.map(lambda _: None, problem).replace(S=0)
    run = jax.jit(jax.vmap(jax.vmap(learner.run, in_axes=(0, None)), in_axes=(None, axes)))
    dtype = problem.S.dtype
    result = jax.device_get(run(keys, problem.replace(S=jax.numpy.asarray(S_stack, dtype))))
    diverged = np.asarray(result.diverged)
    final = np.asarray(result.cost, np.float64)[..., -last:].mean(axis=-1)
    return np.where(diverged, np.nan, final), diverged


def summarise(final, diverged, kind, n_wrong) -> dict:
    """What the figure and the record show, from :func:`learn_with_each_s`'s output and
    :func:`s_variants`' labels. final, diverged: (V, seeds); kind, n_wrong: (V,).

    Returns {"per_variant": (V,) mean final cost over the seeds that did not diverge (NaN where
    all did), "diverged_fraction": (V,), "n_wrong": (K,) the distinct numbers of wrong entries,
    "median": (K,) the median over variants with that many wrong entries of per_variant
    (variants whose seeds all diverged left out; NaN if that is all of them),
    "random_median", "random_diverged": (K,) the same over the "random" variants only (NaN
    where none), "original": (mean, lo, hi) of the task's S over seeds}."""
    final = np.asarray(final, np.float64)
    diverged = np.asarray(diverged, bool)
    kind, n_wrong = np.asarray(kind), np.asarray(n_wrong)
    ks = np.unique(n_wrong)
    with warnings.catch_warnings():  # variants whose seeds all diverged have no cost (NaN)
        warnings.simplefilter("ignore", RuntimeWarning)
        per_variant = np.nanmean(final, axis=1)
        median = np.array([np.nanmedian(per_variant[n_wrong == k]) for k in ks])
        random = kind == "random"
        r_med = np.array(
            [np.nanmedian(per_variant[random & (n_wrong == k)]) for k in ks], np.float64
        )
        r_div = np.array([diverged[random & (n_wrong == k)].mean() for k in ks], np.float64)
    original = final[np.flatnonzero(kind == "original")[0]]
    return {
        "per_variant": per_variant,
        "diverged_fraction": diverged.mean(axis=1),
        "n_wrong": ks,
        "median": median,
        "random_median": r_med,
        "random_diverged": r_div,
        "original": stats.mean_ci_floats(original),
    }
