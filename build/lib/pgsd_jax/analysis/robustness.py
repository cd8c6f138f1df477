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
"""

from __future__ import annotations

import warnings
from pathlib import Path

import jax
import matplotlib.pyplot as plt
import numpy as np

from pgsd_jax import files, stats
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


def plot(out: str | Path, name: str = "s_robustness.png") -> Path:
    """Final cost against the number of wrong entries, from s_robustness.npz in ``out``."""
    out = Path(out)
    r = files.load_npz(out / "s_robustness.npz")
    final, kind, n_wrong = r["final"], r["kind"], r["n_wrong"]
    with warnings.catch_warnings():  # variants whose seeds all diverged have no cost (NaN)
        warnings.simplefilter("ignore", RuntimeWarning)
        per_variant = np.nanmean(final, axis=1)
        med = [np.nanmedian(per_variant[n_wrong == k]) for k in np.unique(n_wrong)]
    frac_div = r["diverged"].mean(axis=1)
    fig, (ax, ax2) = plt.subplots(
        2, 1, figsize=(7, 6.5), sharex=True, gridspec_kw={"height_ratios": [3, 1]}
    )
    markers = {"original": "*", "flip": "v", "zero": "o", "add": "^", "random": "."}
    jitter = np.random.default_rng(0).uniform(-0.15, 0.15, len(kind))
    for k, mk in markers.items():
        sel = kind == k
        if sel.any():
            ax.scatter(
                n_wrong[sel] + jitter[sel],
                per_variant[sel],
                marker=mk,
                s=40 if k != "random" else 25,
                label=k,
                alpha=0.8,
            )
    ax.plot(np.unique(n_wrong), med, "k-", lw=1, label="median over variants")
    base = final[kind == "original"][0]
    mean, lo, hi = stats.mean_ci(base)
    ax.axhspan(lo, hi, color="gray", alpha=0.2, label="task's S, 95% CI over seeds")
    if "pd_cost" in r:
        ax.axhline(float(r["pd_cost"]), color="gray", ls="--", lw=1, label="initial PD")
    ax.set_yscale("log")
    ax.set_ylabel(f"final cost (mean of the last {int(r['last'])} steps; seeds' mean)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    for k, mk in markers.items():
        sel = kind == k
        if sel.any():
            ax2.scatter(n_wrong[sel] + jitter[sel], frac_div[sel], marker=mk, s=20)
    ax2.set_ylabel("seeds diverged")
    ax2.set_xlabel(f"wrong entries of S (of {int(r['n_cells'])} in the cost rows)")
    ax2.set_ylim(-0.05, 1.05)
    ax2.grid(True, alpha=0.3)
    ax.set_title(
        f"{r['task']}: PGSD with wrong signs, {final.shape[1]} seeds, {int(r['steps'])} steps",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(out / name, dpi=120)
    plt.close(fig)
    return out / name
