"""How informative is the exact gradient through the contact simulation? Measured on saved trials.

For a sample of the trials a run executed (start state and u from results.npz), with the
trial's cost J(u) = |e(u)| (the l1 pitch error, :mod:`envs.quadruped`):

    exact   dJ/du = sign(e) de/du by forward mode (one tangent) through the whole jump in MJX
    secant  (J(u + h) - J(u - h)) / (2 h), the same jump replayed (common random numbers)
    pgsd    sign(e) (S = +1)

On a failed trial the gradient is *informative* when it is finite, nonzero and has the sign
that fixes the outcome, the sign of e (gradient descent on u then shifts more after a jump
that did not clear and less after a flip), as PGSD's does by construction. On a success J = 0
around u, and every estimate should be 0.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pgsd_jax import files
from pgsd_jax.envs.quadruped import task as quadruped


def jump_cost(params, start, u):
    """J = |e| of one jump (MJX). start (2,), u () -> ()."""

    result = quadruped.simulate(params, start, u)
    return jnp.abs(quadruped.signed_error(params, result.outcome, result.peak))


def gradients(params, starts, us, h: float):
    """Per trial (N,): (e, exact dJ/du, secant slope over [u-h, u+h]). starts (N, 2), us (N,)."""

    def one(start, u):
        def e_of(u):
            r = quadruped.simulate(params, start, u)
            return quadruped.signed_error(params, r.outcome, r.peak)

        e, de = jax.jvp(e_of, (u,), (jnp.ones_like(u),))
        exact = jnp.sign(e) * de
        secant = (jump_cost(params, start, u + h) - jump_cost(params, start, u - h)) / (2 * h)
        return e, exact, secant

    return jax.jit(jax.vmap(one))(starts, us)


def run(out, problem, results: dict, method: str = "pgsd", trials: int = 10, h: float = 0.005):
    """Survey the first ``trials`` trials of every seed of ``method``; write gradients.npz."""

    starts = np.asarray(results[f"{method}_start"])[:, :trials].reshape(-1, 2)
    us = np.asarray(results[f"{method}_u"])[:, :trials].reshape(-1)
    e, exact, secant = (np.asarray(a) for a in gradients(problem.params, starts, us, h))
    files.save_npz(out / "gradients.npz", {"e": e, "exact": exact, "secant": secant, "h": h,
                                           "u": us, "start": starts})  # fmt: skip
    return e, exact, secant


def counts(g: dict) -> dict:
    """The counts of gradients.npz (:func:`describe` says them in words): trials, failures,
    finite, informative / zero / wrong-sign exact derivatives on failures, the median and
    largest |dJ/du| on failures, the secant's right signs, and exact zeros on successes."""
    e, exact, secant = (np.asarray(g[k], float) for k in ("e", "exact", "secant"))
    fail = e != 0
    finite = np.isfinite(exact)
    right = finite & (exact != 0) & (np.sign(exact) == np.sign(e))
    sec_right = np.isfinite(secant) & (secant != 0) & (np.sign(secant) == np.sign(e))
    mag = np.abs(exact[fail & finite])
    return {
        "trials": int(e.size),
        "failures": int(fail.sum()),
        "finite": int(finite.sum()),
        "informative": int(right[fail].sum()),
        "zero": int((exact[fail] == 0).sum()),
        "wrong_sign": int((finite & fail & (exact != 0) & ~right).sum()),
        "median_abs": float(np.median(mag)) if mag.size else float("nan"),
        "max_abs": float(mag.max()) if mag.size else float("nan"),
        "secant_right": int(sec_right[fail].sum()),
        "zero_on_success": int((exact[~fail] == 0).sum()),
        "h": float(g["h"]),
    }


def describe(g: dict) -> str:
    """A paragraph of counts from gradients.npz."""
    c = counts(g)
    n, nf = c["trials"], c["failures"]
    lines = [
        f"{n} trials replayed (the first trials of every seed, as executed), {nf} of them "
        f"failures. Forward-mode dJ/du through the whole jump:",
        f"- finite on {c['finite']} of {n} trials;",
        f"- on failures, informative (finite, nonzero, the sign that fixes the outcome) on "
        f"{c['informative']} of {nf}; zero on {c['zero']}, the wrong sign on {c['wrong_sign']};",
        f"- |dJ/du| on failures: median {c['median_abs']:.3g}, max {c['max_abs']:.3g} rad/m;",
        f"- the secant over u +- {c['h']} m has the right sign on {c['secant_right']} of {nf} "
        f"failures; PGSD's sign(e) is right on all {nf} by construction;",
        f"- on successes (J = 0) the exact derivative is 0 on {c['zero_on_success']} of {n - nf}.",
    ]
    return "\n".join(lines) + "\n"


def outcome_grid(params, starts, us) -> dict:
    """Every start with every shift u, in MJX: {"outcome": (N, M) int (0 success, 1 did not
    clear, 2 flipped), "peak": (N, M) peak pitch}. starts: (N, 2) = (b0, v0); us: (M,)."""
    sim = jax.vmap(jax.vmap(lambda s, u: quadruped.simulate(params, s, u), (None, 0)), (0, None))
    dtype = params.times.dtype
    out = jax.jit(sim)(jnp.asarray(starts, dtype), jnp.asarray(us, dtype))
    return {"outcome": np.asarray(out.outcome), "peak": np.asarray(out.peak)}


def success_band(outcome, us) -> dict:
    """Per start (row of ``outcome`` (N, M) over the shifts ``us`` (M,), evenly spaced): the
    smallest and largest successful u (NaN when none), the successful width (successes x the
    grid step) and whether the row is ordered as the sign rule assumes (every jump below the
    first success did not clear, every jump above the last one flipped). And over the grid:
    the fraction of starts with a success and the fraction of all jumps that succeed."""
    outcome, us = np.asarray(outcome), np.asarray(us, float)
    du = float(us[1] - us[0]) if us.size > 1 else 0.0
    ok = outcome == 0
    lo = np.array([us[r].min() if r.any() else np.nan for r in ok])
    hi = np.array([us[r].max() if r.any() else np.nan for r in ok])
    ordered = []
    for row, r in zip(outcome, ok, strict=True):
        if not r.any():
            ordered.append(False)
            continue
        first, last = np.flatnonzero(r)[[0, -1]]
        ordered.append(bool(np.all(row[:first] == 1) and np.all(row[last + 1 :] == 2)))
    return {
        "lo": lo,
        "hi": hi,
        "width": ok.sum(axis=1) * du,
        "ordered": np.asarray(ordered),
        "starts_with_success": float(ok.any(axis=1).mean()),
        "success_fraction": float(ok.mean()),
        "du": du,
    }
