"""How good is the signed derivative? Theorem 1's decomposition measured on real Jacobians.

Every closed-loop Jacobian J_{t,t'} = d s_t'/d u_t (t < t', n x m) of a window comes from
:mod:`pgsd_jax.estimators.exact` (forward mode through the simulator); here they are compared
with the sign matrix S (n, m). The paper's equation (1) writes

    J_{t,t'} = D (S + E_{t,t'}),   D = diag(d) positive,   epsilon = max_{t<t'} ||E_{t,t'}||_2.

D is fitted by least squares over all pairs t < t' (and all windows given): row i minimises
sum ||J_i - d_i S_i||^2, so d_i = mean <J_i, S_i> / ||S_i||^2. Rows where this fails are kept
and flagged rather than hidden: a row of S that is all zero (the state is "not driven" in S) or
whose fit is not positive (S has the wrong sign on average) gets d_i = the RMS norm of the
Jacobian row (its own scale, 1 if that is zero too), so its E row is measured on a natural scale
(||E_i|| >= about 1 says "this row is not modelled"). epsilon is reported over all rows and over
the *cost rows* (states the cost weighs); only cost rows enter the gradient.

What D does to the gradient (checked in tests/test_analysis.py): with J = D S exactly, the PGSD
estimate for a cost with state weights Q is the exact gradient of the cost with D^-1 Q (and the
exact gradient for Q is the PGSD estimate for D Q). The paper writes Q~ = D Q; with D on the left
of S, as in its equation (1), the identity that holds is Q~ = D^-1 Q, so the D-scaled gradient
computed here scales each state's cost gradient by 1/d_i (``scaled_gradient``), and
``scaled_cost_exact(D)`` is the exact gradient of J_{D^-1 Q} as an estimator a learner can use
(``pgsd theorem1`` learns with it beside PGSD and the exact gradient).

Also here: the sign agreement between S and the dominant entry of each Jacobian row, a
"descent margin" (the smallest eigenvalue of sym(S_C J_C^T) on the cost rows C, normalised: if
it is positive, PGSD's direction for every pair has a positive inner product with the true one,
whatever the row dominance says), and ``suggest_s``: a sign matrix proposed from Jacobians, exact
or from finite differences of replayed control perturbations (``perturbation_jacobians``).
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pgsd_jax.core.rollout import replay
from pgsd_jax.estimators.base import Estimator
from pgsd_jax.estimators.exact import exact, exact_control_gradients
from pgsd_jax.estimators.pgsd import policy_gradient

Array = jax.Array


def check_jacobians(ds_du, S) -> tuple[np.ndarray, np.ndarray]:
    """ds_du (..., H, n, H, m) and S (n, m) as float64 numpy arrays; ValueError otherwise.

    ds_du[..., t'-1, :, t, :] = d s_t'/d u_t, as returned by ``closed_loop_jacobians``.
    """
    S = np.asarray(S, np.float64)
    if S.ndim != 2:
        raise ValueError(f"S: expected a matrix (n states, m controls), got shape {S.shape}")
    n, m = S.shape
    J = np.asarray(ds_du, np.float64)
    if J.ndim < 4 or J.shape[-3] != n or J.shape[-1] != m or J.shape[-4] != J.shape[-2]:
        raise ValueError(
            f"ds_du: expected shape (..., H, n={n}, H, m={m}) with ds_du[..., t'-1, :, t, :] = "
            f"d s_t'/d u_t (n, m from S of shape {S.shape}), got {J.shape}"
        )
    if not np.all(np.isfinite(J)):
        raise ValueError("ds_du: expected finite Jacobians, got NaN or inf entries")
    return J, S


def pairs(ds_du) -> tuple[np.ndarray, np.ndarray]:
    """The Jacobians of all pairs t < t': (..., H, n, H, m) -> (J (..., P, n, m), lag (P,)),
    P = H (H + 1) / 2, lag = t' - t in 1..H, pairs ordered by (t', t)."""
    J = np.asarray(ds_du)
    H = J.shape[-4]
    tp, t = np.nonzero(np.tril(np.ones((H, H), bool)))  # tp = t' - 1 >= t
    out = np.moveaxis(J, -3, -2)[..., tp, t, :, :]  # (..., P, n, m)
    return out, tp + 1 - t


def cost_rows(problem) -> np.ndarray:
    """(n,) bool: states the cost weighs. For costs with diagonal weights "Q" (or "W" for l1)
    on the states, the states with a positive weight at some time; every state otherwise (also
    where the weights are of another size: a cost on a function of s, such as Playground
    ReacherEasy's fingertip residual)."""
    n = problem.task.n
    for key in ("Q", "W"):
        w = problem.cost_params.get(key) if isinstance(problem.cost_params, dict) else None
        if w is not None and np.shape(w)[-1:] == (n,):
            w = np.asarray(w)
            return (w.reshape(-1, w.shape[-1]) > 0).any(axis=0)
    return np.ones(n, bool)


class Decomposition(NamedTuple):
    """J = D (S + E) over windows. W windows (any leading shape), P pairs, n states, m controls.

    D: (n,) fitted diagonal (fallback scale where status != "ok")
    status: (n,) str: "ok", "zero_row" (S row all zero), "wrong_sign" (fit <= 0)
    E: (..., P, n, m) the residual D^-1 J - S of every pair
    lag: (P,) t' - t of each pair
    eps_pair: (..., P) ||E||_2 over all rows;  eps_pair_cost: the same over the cost rows only
    eps_scale / eps_cross: (..., P) ||E||_2 of the entries where S != 0 (errors of scale) /
        where S == 0 (cross terms: other controls' effects), over the cost rows
    eps, eps_cost: () the maxima;  kappa, kappa_cost: () condition number of D (all / cost rows)
    """

    D: np.ndarray
    status: np.ndarray
    E: np.ndarray
    lag: np.ndarray
    eps_pair: np.ndarray
    eps_pair_cost: np.ndarray
    eps_scale: np.ndarray
    eps_cross: np.ndarray
    eps: float
    eps_cost: float
    kappa: float
    kappa_cost: float


def _spectral(M):
    return np.linalg.norm(M, ord=2, axis=(-2, -1)) if M.shape[-2] else np.zeros(M.shape[:-2])


def fit_D(ds_du, S) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares D over all pairs and windows: ds_du (..., H, n, H, m), S (n, m) ->
    (D (n,), status (n,) str). See the module docstring for rows that cannot be fitted."""
    J, S = check_jacobians(ds_du, S)
    Jp = pairs(J)[0].reshape(-1, *S.shape)  # (N, n, m)
    num = np.einsum("Nij,ij->i", Jp, S) / Jp.shape[0]
    den = np.sum(S**2, axis=1)
    rms = np.sqrt(np.mean(np.sum(Jp**2, axis=2), axis=0))
    fallback = np.where(rms > 0, rms, 1.0)
    status = np.where(den == 0, "zero_row", np.where(num <= 0, "wrong_sign", "ok"))
    D = np.where(status == "ok", num / np.where(den > 0, den, 1.0), fallback)
    return D, status


def decompose(ds_du, S, rows=None, D=None) -> Decomposition:
    """Theorem 1's decomposition. ds_du (..., H, n, H, m); S (n, m); rows: (n,) bool cost rows
    (default all); D: (n,) to use instead of fitting one (e.g. a run-wide D on one stage)."""
    J, S = check_jacobians(ds_du, S)
    n = S.shape[0]
    rows = np.ones(n, bool) if rows is None else np.asarray(rows, bool)
    if rows.shape != (n,):
        raise ValueError(f"rows: expected shape ({n},) (one flag per state), got {rows.shape}")
    status = None
    if D is None:
        D, status = fit_D(J, S)
    D = np.asarray(D, np.float64)
    if status is None:
        status = np.where(np.sum(S**2, 1) == 0, "zero_row", "ok")
    Jp, lag = pairs(J)
    E = Jp / D[:, None] - S
    on = S != 0
    Ec = E[..., rows, :]
    eps_pair = _spectral(E)
    eps_pair_cost = _spectral(Ec)
    dc = D[rows]
    return Decomposition(
        D=D,
        status=status,
        E=E,
        lag=lag,
        eps_pair=eps_pair,
        eps_pair_cost=eps_pair_cost,
        eps_scale=_spectral(np.where(on[rows], Ec, 0.0)),
        eps_cross=_spectral(np.where(on[rows], 0.0, Ec)),
        eps=float(eps_pair.max()),
        eps_cost=float(eps_pair_cost.max()) if rows.any() else 0.0,
        kappa=float(D.max() / D.min()),
        kappa_cost=float(dc.max() / dc.min()) if rows.any() else 1.0,
    )


class Agreement(NamedTuple):
    """Sign agreement between S and each Jacobian row. Shapes (..., P, n) over pairs.

    dominant: index of the row's largest |entry|; agree: 1.0 if S has the same sign there
    (and is nonzero), 0.0 if not, NaN where S's row or the Jacobian's row is all zero;
    sign_match: 1.0 if every nonzero entry of S's row has the Jacobian's sign there;
    ratio: |second largest| / |largest| entry of the row (1 = two controls equally dominant)
    """

    dominant: np.ndarray
    agree: np.ndarray
    sign_match: np.ndarray
    ratio: np.ndarray


def sign_agreement(ds_du, S) -> Agreement:
    """Agreement of S with the dominant entry of every row of every pair's Jacobian."""
    J, S = check_jacobians(ds_du, S)
    Jp = pairs(J)[0]
    a = np.abs(Jp)
    dominant = np.argmax(a, axis=-1)
    Jdom = np.take_along_axis(Jp, dominant[..., None], -1)[..., 0]
    Sdom = S[np.arange(S.shape[0]), dominant]  # broadcasts over leading axes
    undefined = (np.abs(S).sum(1) == 0) | (a.max(-1) == 0)
    agree = np.where(undefined, np.nan, (np.sign(Sdom) == np.sign(Jdom)) & (Sdom != 0))
    on = S != 0
    match = np.all(~on | (np.sign(Jp) == np.sign(S)), axis=-1)
    sorted_a = np.sort(a, axis=-1)
    top = sorted_a[..., -1]
    second = sorted_a[..., -2] if S.shape[1] > 1 else np.zeros_like(top)
    ratio = np.where(top > 0, second / np.where(top > 0, top, 1.0), np.nan)
    return Agreement(dominant, agree.astype(float), np.where(undefined, np.nan, match), ratio)


def descent_margin(ds_du, S, rows=None) -> np.ndarray:
    """lambda_min(sym(S_C J_C^T)) / (||S_C|| ||J_C||) for every pair, on the cost rows C.

    For any cost gradient y on the cost rows, <S^T y, J^T y> = y^T S_C J_C^T y, so a positive
    margin means PGSD's per-pair direction never points uphill. (..., H, n, H, m) -> (..., P).
    """
    J, S = check_jacobians(ds_du, S)
    rows = np.ones(S.shape[0], bool) if rows is None else np.asarray(rows, bool)
    Jc = pairs(J)[0][..., rows, :]
    Sc = S[rows]
    M = np.einsum("im,...jm->...ij", Sc, Jc)
    sym = 0.5 * (M + np.swapaxes(M, -1, -2))
    scale = np.linalg.norm(Sc, 2) * _spectral(Jc)
    return np.linalg.eigvalsh(sym)[..., 0] / np.where(scale > 0, scale, 1.0)


def scaled_gradient(ds_du, du_du, g_s, g_u, phi, weights) -> np.ndarray:
    """(1/H) dJ~/dtheta of the cost whose state part is reweighted per state by ``weights``
    (n,): for a quadratic cost, Q~ = diag(weights) Q with the same R. Theorem 1's J_Q~ is
    weights = 1/D. Shapes: ds_du (..., H, n, H, m), du_du (..., H, m, H, m), g_s (..., H, n),
    g_u (..., H, m), phi (..., H, k) -> (..., k, m)."""
    grad_u = np.einsum("...injm,...in->...jm", ds_du, np.asarray(g_s) * weights)
    grad_u = grad_u + np.einsum("...iljm,...il->...jm", du_du, g_u)
    return np.einsum("...hk,...hm->...km", phi, grad_u) / np.shape(phi)[-2]


def scaled_gradient_jax(ds_du, du_du, g_s, g_u, phi, weights) -> Array:
    """:func:`scaled_gradient` for one window inside jit (the same formula, with jnp)."""
    return policy_gradient(phi, exact_control_gradients(ds_du, du_du, g_s * weights, g_u))


def check_D(D, n: int, field: str = "D") -> np.ndarray:
    """Theorem 1's diagonal D as a float64 (n,) array of finite positive scales (what
    :func:`fit_D` returns); ValueError naming ``field`` otherwise."""
    arr = np.asarray(D, np.float64)
    if arr.shape != (n,):
        raise ValueError(f"{field}: expected shape ({n},) (one scale per state), got {arr.shape}")
    if not np.all(np.isfinite(arr) & (arr > 0)):
        raise ValueError(f"{field}: expected finite positive scales, got {arr.tolist()}")
    return arr


def scaled_cost_exact(D, mode: str = "auto") -> Estimator:
    """The exact gradient of the D-scaled cost J_{Q/D} as an :class:`Estimator` named
    ``exact_QoverD``: the exact estimator (``mode`` as its option) run on the problem with its
    quadratic state weights Q ((n,) or (P, n)) divided by D ((n,), checked with
    :func:`check_D`). With J = D S it is PGSD's direction, so a learner using it at PGSD's step
    size retraces PGSD (tests/test_theorem1_cmd.py); what a learner logs is still the one-step
    cost of the problem's own Q. Not registered: a value, like any estimator."""
    D = np.asarray(D, np.float64)
    base = exact(mode)

    def scaled(problem):
        cp = problem.cost_params
        if not isinstance(cp, dict) or "Q" not in cp:
            raise ValueError(
                "problem.Q: the D-scaled cost divides quadratic state weights Q by D; this "
                "task's cost has no Q"
            )
        Q = jnp.asarray(cp["Q"])
        return problem.replace(cost_params={**cp, "Q": Q / jnp.asarray(D, Q.dtype)})

    def gradient(problem, theta, trace, key):
        return base.gradient(scaled(problem), theta, trace, key)

    def window(problem, *args):  # the same executed window; only the gradient's cost differs
        return base.window(scaled(problem), *args)

    return Estimator("exact_QoverD", gradient, replays=base.replays, window=window)


def perturbation_jacobians(problem, theta, trace, h) -> Array:
    """ds_du (H, n, H, m) by central differences of replays with controls perturbed by +-h.

    No derivative of the simulator: 2 H m re-executions of the window from trace.x0 with its
    recorded noise (what a system with no model but repeatable trials allows). h: () or (m,).
    """
    H, m = trace.w.shape
    h = jnp.broadcast_to(jnp.asarray(h, trace.w.dtype), (m,))
    basis = jnp.eye(H * m, dtype=trace.w.dtype).reshape(H * m, H, m) * h

    def diff(delta):
        plus = replay(problem, theta, trace, delta)[0][1:]
        minus = replay(problem, theta, trace, -delta)[0][1:]
        return plus - minus

    d = jax.vmap(diff)(basis)  # (H*m, H, n)
    return jnp.moveaxis(d.reshape(H, m, H, -1), (0, 1), (2, 3)) / (2 * h)


class Suggestion(NamedTuple):
    """A proposed sign matrix and how well it holds. Shapes over n states, m controls.

    S: (n, m) one +-1 per row at the control with the largest |sum of J| over pairs and windows
       (all zero where the row is not driven at all)
    strength: (n, m) mean J over pairs and windows;  ratio: (n,) second / largest |strength|
    agreement: (n,) fraction of individual Jacobians whose dominant entry S matches
    warnings: messages (also issued with ``warnings.warn``)
    """

    S: np.ndarray
    strength: np.ndarray
    ratio: np.ndarray
    agreement: np.ndarray
    warnings: list


def suggest_s(
    ds_du,
    rows=None,
    threshold: float = 0.7,
    min_agreement: float = 0.8,
    state_names=None,
    control_names=None,
) -> Suggestion:
    """Propose S from Jacobians ds_du (..., H, n, H, m) (exact or from perturbations).

    Warns where the "one dominant control per state" assumption is doubtful: the second control
    is at least ``threshold`` times as strong as the first, or fewer than ``min_agreement`` of
    the individual Jacobians have the proposed dominant entry; where a cost row (``rows``,
    (n,) bool) is not driven by any control; and where a control is the sign of no cost row.
    """
    J = np.asarray(ds_du, np.float64)
    if J.ndim < 4 or J.shape[-4] != J.shape[-2]:
        raise ValueError(f"ds_du: expected shape (..., H, n, H, m), got {J.shape}")
    n, m = J.shape[-3], J.shape[-1]
    check_jacobians(J, np.zeros((n, m)))
    sn = state_names or [f"s[{i}]" for i in range(n)]
    cn = control_names or [f"u[{j}]" for j in range(m)]
    rows = np.ones(n, bool) if rows is None else np.asarray(rows, bool)
    Jp = pairs(J)[0].reshape(-1, n, m)
    strength = Jp.mean(axis=0)
    a = np.abs(strength)
    scale = np.abs(Jp).max()
    driven = a.max(axis=1) > 1e-9 * (scale if scale > 0 else 1.0)
    j = np.argmax(a, axis=1)
    S = np.zeros((n, m))
    S[np.arange(n), j] = np.where(driven, np.sign(strength[np.arange(n), j]), 0.0)
    if m == 1:  # no second control to compete with the first
        ratio = np.where(driven, 0.0, np.nan)
    else:
        srt = np.sort(a, axis=1)
        ratio = np.where(driven, srt[:, -2] / np.where(driven, srt[:, -1], 1.0), np.nan)
    agree = sign_agreement(J, S).agree.reshape(-1, n)
    defined = np.isfinite(agree).sum(axis=0)
    agreement = np.where(defined > 0, np.nansum(agree, axis=0) / np.maximum(defined, 1), np.nan)
    msgs = []
    for i in range(n):
        if not driven[i]:
            if rows[i]:
                msgs.append(
                    f"{sn[i]}: the cost weighs this state but no control drives it "
                    "(its Jacobian row is zero); S leaves it out"
                )
            continue
        if m > 1 and ratio[i] >= threshold:
            k = int(np.argsort(a[i])[-2])
            msgs.append(
                f"{sn[i]}: two controls about equally dominant: {cn[j[i]]} "
                f"({strength[i, j[i]]:+.3g}) and {cn[k]} ({strength[i, k]:+.3g}), ratio "
                f"{ratio[i]:.2f} >= {threshold}; one sign per row is a poor approximation here"
            )
        if agreement[i] < min_agreement:
            msgs.append(
                f"{sn[i]}: the dominant entry is {cn[j[i]]} in only "
                f"{100 * agreement[i]:.0f}% of the Jacobians (lags and windows differ)"
            )
    for k in range(m):
        if rows.any() and not np.any(S[rows, k]):
            msgs.append(
                f"{cn[k]}: no state the cost weighs has its sign on this control, so PGSD never "
                "adapts its parameters; give it the row where it is second strongest"
            )
    for msg in msgs:
        warnings.warn(msg, stacklevel=2)
    return Suggestion(S, strength, ratio, agreement, msgs)


def check_s_rows(S, rows, state_names=None) -> list[str]:
    """Warn (and return the messages) for every all-zero row of S that the cost weighs: PGSD
    then ignores that state's cost entirely. S (n, m); rows (n,) bool."""
    S = np.asarray(S)
    sn = state_names or [f"s[{i}]" for i in range(S.shape[0])]
    msgs = [
        f"S: row {i} ({sn[i]}) is all zero but the cost weighs that state; PGSD ignores its cost"
        for i in range(S.shape[0])
        if rows[i] and not np.any(S[i])
    ]
    for msg in msgs:
        warnings.warn(msg, stacklevel=2)
    return msgs
