"""Candidate sign matrices S, and their validation by learning (``pgsd suggest-s``).

PGSD's S stands for the Jacobians of the states after a control with respect to it. What counts
for the update of u_t is the horizon sum over the window (Algorithm 1, step 2):

    Jbar = mean over windows and t of  sum_{t'=t+1..H} d s_t'/d u_t        (n, m)

and only the rows the cost weighs (Q_i > 0): another row of S multiplies a zero cost gradient.
Per-row weights (Q_i, or a row's units) cannot change a choice made within a row, so every rule
below normalises each row by its largest entry. From Jbar (exact forward-mode Jacobians:
source "jacobian"; central differences of replayed control perturbations, no model: "probe"):

    rows        per row, the sign of its largest entry (:func:`theorem1.suggest_s`)
    assignment  every control is given a weighed row by a one-to-one assignment that maximises
                the summed relative strength |Jbar_ij| / max_j |Jbar_ij| (Hungarian); the
                remaining weighed rows take their largest entry
    signs       on the weighed rows, the sign of every entry at least ``keep`` of its row's
                largest

Why more than ``rows``: on the two-link arm the elbow torque's reaction moves the shoulder more
than the shoulder torque does (the coupling entry of M^-1 exceeds the diagonal one), so ``rows``
gives both angles the elbow torque. The shoulder torque is then in no weighed row (its gains
never adapt) and sym(S_C Jbar_C^T) is indefinite: PGSD goes uphill along one direction and
diverges. ``assignment`` keeps each torque on its own joint. Rather than trust any rule, every
candidate is *validated*: PGSD learns with it on a few tuning seeds, all candidates and step
sizes in one compiled call (``Problem.S`` is a traced leaf), and the candidates are ranked by
their final cost (mean of the last quarter of the run) with 95% CIs, diverged seeds flagged.
The "descent" fraction is the share of windows whose horizon-summed Jacobian Jw has
lambda_min(sym(S_C Jw_C^T)) >= 0 (PGSD's direction never uphill there: for every cost
gradient y on C, <S_C^T y, Jw_C^T y> >= 0; with more weighed rows than controls the matrix has
rank <= m and lambda_min = 0 at best, so >= 0 up to rounding, and it is rarely met unless
Jw_C is close to S_C times a positive diagonal); it breaks ties between
learned candidates whose CIs overlap the cheapest one's. (On the arm, ``signs`` learned a
little faster than ``assignment`` over one pass on 5 seeds, overlapping CIs, with descent in
20% of windows against 100%; over 2000 steps on 20 seeds it diverged on 1.)
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from scipy.optimize import linear_sum_assignment

from pgsd_jax import estimators, stats
from pgsd_jax.analysis import theorem1
from pgsd_jax.learning.learn import make_learner, with_learning_rate

SOURCES = ("structure", "jacobian", "probe")
RULES = ("rows", "assignment", "signs")
FINAL_FRACTION = 0.25
"""The final cost of a run: its mean one-step cost over this last fraction of the steps."""


def horizon_jacobians(ds_du) -> np.ndarray:
    """Per window, the mean over t of sum_{t'>t} d s_t'/d u_t: (..., H, n, H, m) -> (..., n, m).

    ds_du[..., t'-1, :, t, :] = d s_t'/d u_t; entries with t' <= t are zero (causality)."""
    J = np.asarray(ds_du, np.float64)
    if J.ndim < 4 or J.shape[-4] != J.shape[-2]:
        raise ValueError(f"ds_du: expected shape (..., H, n, H, m), got {J.shape}")
    H = J.shape[-4]
    later = np.tril(np.ones((H, H)), 0)  # [t'-1, t] with t' - 1 >= t, i.e. t' > t
    return np.einsum("...anbm,ab->...nm", J, later) / H


def _relative(Jbar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(|Jbar| / row max, driven rows (n,) bool)."""
    a = np.abs(Jbar)
    top = a.max(axis=1)
    scale = a.max() if a.size and a.max() > 0 else 1.0
    driven = top > 1e-9 * scale
    return np.where(driven[:, None], a / np.where(driven, top, 1.0)[:, None], 0.0), driven


def jacobian_candidates(
    ds_du, rows, keep: float = 0.5, threshold: float = 0.7
) -> tuple[dict, list[str]]:
    """Candidates {rule: S (n, m)} from Jacobians ds_du (..., H, n, H, m) (module docstring)
    and the warnings of the ``rows`` rule (``threshold``: see :func:`theorem1.suggest_s`).
    rows: (n,) bool, the weighed states; ``keep`` in (0, 1]: the ``signs`` rule's fraction of
    a row's largest entry."""
    rows = np.asarray(rows, bool)
    if not rows.any():
        raise ValueError("Q: no state is weighed by the cost (every weight is 0); S has no effect")
    if not 0 < keep <= 1:
        raise ValueError(f"keep: expected a fraction in (0, 1], got {keep}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        by_rows = theorem1.suggest_s(ds_du, rows, threshold=threshold).S
    Jbar = horizon_jacobians(ds_du).reshape(-1, *by_rows.shape).mean(axis=0)
    rel, driven = _relative(Jbar)
    sign = np.sign(Jbar)
    weighed = np.flatnonzero(rows & driven)
    assign = by_rows.copy()
    if weighed.size:
        r, c = linear_sum_assignment(rel[weighed], maximize=True)
        for i, j in zip(weighed[r], c, strict=True):
            assign[i] = 0.0
            assign[i, j] = sign[i, j]
    signs = by_rows.copy()
    signs[weighed] = np.where(rel[weighed] >= keep, sign[weighed], 0.0)
    out = {"rows": by_rows, "assignment": assign, "signs": signs}
    return {k: v.astype(np.float64) for k, v in out.items()}, [str(w.message) for w in caught]


def descent_fraction(ds_du, S, rows) -> float:
    """Fraction of windows whose horizon-summed Jacobian Jw (n, m) gives
    lambda_min(sym(S_C Jw_C^T)) >= 0 (to rounding) on the weighed rows C: PGSD never uphill."""
    rows = np.asarray(rows, bool)
    Jw = horizon_jacobians(ds_du)[..., rows, :]
    Jw = Jw.reshape(-1, *Jw.shape[-2:])
    Sc = np.asarray(S, np.float64)[rows]
    M = np.einsum("im,wjm->wij", Sc, Jw)
    lam = np.linalg.eigvalsh(0.5 * (M + np.swapaxes(M, -1, -2)))[:, 0]
    scale = np.abs(M).max(axis=(1, 2))
    return float(np.mean((lam >= -1e-9 * scale) & (scale > 0)))


class Candidate(NamedTuple):
    """A candidate S and where it came from. S (n, m); sources: e.g. ("jacobian", "probe");
    rules: the rule of each source ("rows", "assignment", "signs", or "model" for structure)."""

    S: np.ndarray
    sources: tuple
    rules: tuple


def merge(found: list[tuple[str, str, np.ndarray]]) -> list[Candidate]:
    """Unique candidates from (source, rule, S) triples, in order of first appearance (the same
    S from several sources or rules is one candidate listing them all); all-zero S dropped."""
    out: list[Candidate] = []
    for source, rule, S in found:
        S = np.asarray(S, np.float64)
        if not np.any(S):
            continue
        for i, c in enumerate(out):
            if c.S.shape == S.shape and np.array_equal(c.S, S):
                out[i] = Candidate(c.S, c.sources + (source,), c.rules + (rule,))
                break
        else:
            out.append(Candidate(S, (source,), (rule,)))
    return out


def learn_candidates(problem, S_stack, alphas, keys, n_updates: int, optimizer: str = "sgd"):
    """PGSD with every S of S_stack (C, n, m) at every step size alphas (A,) on keys (N, 2), in
    one compiled call. Returns (cost (C, A, N, T) one-step costs, NaN once diverged; diverged
    (C, A, N) bool), T = n_updates * H."""
    base = optax.sgd if optimizer == "sgd" else optax.adam
    learner = make_learner(
        estimators.make("pgsd"), optax.inject_hyperparams(base)(learning_rate=1.0), n_updates
    )

    def one(S, alpha, key, problem):
        p = problem.replace(S=S)
        state = learner.init(key, p)
        state = with_learning_rate(state, alpha)
        state, log = learner.advance(state, p, n_updates)
        return log.cost.reshape(-1), state.diverged

    over_seeds = jax.vmap(one, (None, None, 0, None))
    over_alphas = jax.vmap(over_seeds, (None, 0, None, None))
    fn = jax.jit(jax.vmap(over_alphas, (0, None, None, None)))
    dtype = problem.S.dtype
    cost, diverged = jax.device_get(
        fn(jnp.asarray(S_stack, dtype), jnp.asarray(alphas, dtype), keys, problem)
    )
    return np.asarray(cost, np.float64), np.asarray(diverged, bool)


class Ranked(NamedTuple):
    """One candidate's validation: the step size chosen for it (the lowest final cost with no
    diverged seed, else the fewest diverged), its final cost over seeds (mean, lo, hi; NaN
    seeds left out; inf where all diverged), diverged seeds of N, and whether it learned
    (no seed diverged and the CI's upper end is below the initial policy's mean final cost)."""

    alpha: float
    cost: float
    ci: tuple
    diverged: int
    learned: bool


def final_costs(cost) -> np.ndarray:
    """Per run, the mean one-step cost over the last FINAL_FRACTION of its steps: (..., T) ->
    (...), NaN for a diverged run."""
    cost = np.asarray(cost, np.float64)
    last = max(1, int(round(FINAL_FRACTION * cost.shape[-1])))
    return cost[..., -last:].mean(axis=-1)


def rank(cost, diverged, alphas, baseline, descent=None) -> tuple[list[Ranked], np.ndarray]:
    """Rank candidates from :func:`learn_candidates`' (cost (C, A, N, T), diverged (C, A, N)) at
    ``alphas`` (A,); baseline: the initial policy's final cost per seed (N,); descent: (C,) each
    candidate's :func:`descent_fraction` (NaN or None: unknown). Returns (a Ranked per
    candidate, the order best first): the learned ones whose CI overlaps the cheapest one's are
    statistically tied and go first by descent fraction (the safer direction), then by cost;
    then the other learned ones by cost; then the rest by diverged seeds and cost."""
    final = final_costs(cost)  # (C, A, N)
    n_bad = np.asarray(diverged).sum(axis=-1)  # (C, A)
    base = float(np.nanmean(baseline))
    out = []
    for c in range(final.shape[0]):
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all seeds diverged: no mean
            mean = np.where(n_bad[c] == 0, np.nanmean(final[c], axis=-1), np.inf)
        a = int(np.argmin(mean)) if np.isfinite(mean).any() else int(np.argmin(n_bad[c]))
        seeds = final[c, a][~np.asarray(diverged)[c, a]]
        if seeds.size:
            m, lo, hi = (float(x) for x in stats.mean_ci(seeds))
        else:
            m, lo, hi = np.inf, np.nan, np.nan
        learned = bool(
            n_bad[c, a] == 0 and np.isfinite(m) and (hi if np.isfinite(hi) else m) < base
        )
        out.append(Ranked(float(alphas[a]), m, (lo, hi), int(n_bad[c, a]), learned))
    order = sorted(
        range(len(out)), key=lambda i: (not out[i].learned, out[i].diverged, out[i].cost)
    )
    if out and out[order[0]].learned:
        d = np.zeros(len(out)) if descent is None else np.nan_to_num(np.asarray(descent, float))
        top = out[order[0]].ci[1] if np.isfinite(out[order[0]].ci[1]) else out[order[0]].cost
        lo = lambda i: out[i].ci[0] if np.isfinite(out[i].ci[0]) else out[i].cost  # noqa: E731
        tied = [i for i in order if out[i].learned and lo(i) <= top]
        tied.sort(key=lambda i: (-d[i], out[i].cost))
        order = tied + [i for i in order if i not in tied]
    return out, np.asarray(order, int)


def why_none_learned(ranked: list[Ranked], baseline, n_seeds: int) -> str:
    """A sentence on why no candidate learned (every candidate's failure, briefly)."""
    base = float(np.nanmean(baseline))
    parts = []
    for i, r in enumerate(ranked):
        if r.diverged:
            parts.append(f"#{i + 1} diverged on {r.diverged}/{n_seeds} seeds at its best step")
        else:
            parts.append(
                f"#{i + 1} ended at {r.cost:.3g} (CI up to {r.ci[1]:.3g}), not below the initial "
                f"policy's {base:.3g}"
            )
    return "no candidate learned: " + "; ".join(parts)
