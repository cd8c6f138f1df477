"""One-step costs C_t, split into a state part and a control part.

The multi-step cost of a window of H steps starting at s_0 is

    J = sum_{t'=1..H} c_state(t', s_t' - s*_t') + sum_{t=0..H-1} c_control(t, u_t, u_{t-1}).

The paper's quadratic form is the default: c_state = 1/2 e^T Q_t e and c_control = 1/2 u^T R_t u
with diagonal Q_t, R_t. (The factor 1/2 makes grad_s C = Q_t (s - s*), which is exactly what
Algorithm 1 writes; the paper's text drops the 2, which only rescales the step size.) Any other
differentiable one-step cost works too: the estimators use grad c_state where the quadratic form
has Q (s - s*), and the direct gradient of the window's control cost (which may couple u_t with
u_{t-1}, like the car's control-change penalty) where it has R u_t.

A ``Cost`` is a NamedTuple of pure functions of ``(cost_params, t, ...)``; its weights live in the
``cost_params`` pytree so they are traced, not baked into the compiled program. Diagonal weights
may be time-varying: a table of shape (P, n) is read at row ``t mod P``.

The constructors below are cached: the same arguments give the same ``Cost`` (the same function
objects), so two Problems built alike have equal static parts and share compiled programs.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

Array = jax.Array


class Cost(NamedTuple):
    """state(cp, t, e) -> (), e = s - s*_t (n,); control(cp, t, u, u_prev) -> (), u (m,).

    check(cp, n, m) raises ValueError on weights of the wrong shape or sign.
    """

    state: Callable[[Any, Array, Array], Array]
    control: Callable[[Any, Array, Array, Array], Array]
    check: Callable[[Any, int, int], None]


def _at(table: Array, t: Array) -> Array:
    """Row t mod P of a (P, d) table of diagonal weights; a (d,) vector is constant in time."""
    table = jnp.asarray(table)
    return table if table.ndim == 1 else table[t % table.shape[0]]


def _check_diag(name: str, w, d: int, what: str) -> None:
    w = jnp.asarray(w)
    if w.ndim not in (1, 2) or w.shape[-1] != d:
        raise ValueError(
            f"{name}: expected the diagonal as shape ({d},) or a time-varying table (P, {d}) "
            f"({what}), got shape {tuple(w.shape)}"
        )
    if not bool(jnp.all(jnp.isfinite(w))) or bool(jnp.any(w < 0)):
        raise ValueError(f"{name}: expected finite entries >= 0 (a PSD diagonal), got {w.tolist()}")


@functools.cache
def quadratic() -> Cost:
    """The paper's cost: 1/2 e^T diag(Q_t) e + 1/2 u^T diag(R_t) u. cost_params {"Q", "R"}."""

    def state(cp, t, e):
        return 0.5 * jnp.sum(_at(cp["Q"], t) * e**2)

    def control(cp, t, u, u_prev):
        return 0.5 * jnp.sum(_at(cp["R"], t) * u**2)

    def check(cp, n, m):
        _check_diag("Q", cp["Q"], n, f"n={n} states")
        _check_diag("R", cp["R"], m, f"m={m} controls")

    return Cost(state, control, check)


@functools.cache
def quadratic_residual(residual: Callable) -> Cost:
    """The quadratic form on a residual of the error: 1/2 r^T diag(Q_t) r + 1/2 u^T diag(R_t) u
    with r = residual(c, e) (n_r,), for a goal that is a function of s rather than a reference
    state (Playground ReacherEasy's fingertip-to-target vector). cost_params {"Q": (n_r,),
    "R": (m,), "c": whatever ``residual`` reads}. Cached per residual function."""
    base = quadratic()

    def state(cp, t, e):
        return base.state(cp, t, residual(cp["c"], e))

    def check(cp, n, m):
        e = jax.ShapeDtypeStruct((n,), jnp.float32)
        n_r = jax.eval_shape(residual, cp["c"], e).shape[0]
        _check_diag("Q", cp["Q"], n_r, f"the residual's {n_r} terms")
        _check_diag("R", cp["R"], m, f"m={m} controls")

    return Cost(state, base.control, check)


@functools.cache
def l1() -> Cost:
    """sum_i W_i |e_i|: the quadruped's pitch error. cost_params {"W": (n,)}; no control cost.

    Written as e sign(e) so that its gradient is W sign(e), 0 at e = 0 (the subgradient of
    least norm; ``jnp.abs`` would give W there, an update after a success)."""

    def state(cp, t, e):
        return jnp.sum(_at(cp["W"], t) * e * jax.lax.stop_gradient(jnp.sign(e)))

    def check(cp, n, m):
        _check_diag("W", cp["W"], n, f"n={n} states")

    return Cost(state, lambda cp, t, u, u_prev: jnp.zeros(()), check)


@functools.cache
def control_range(weight_key: str = "range_weight") -> Cost:
    """w * sum (relu(u - high)^2 + relu(low - u)^2): control outside its valid range.

    cost_params {"low": (m,), "high": (m,), weight_key: ()}.
    """

    def control(cp, t, u, u_prev):
        over = jax.nn.relu(u - cp["high"]) ** 2 + jax.nn.relu(cp["low"] - u) ** 2
        return cp[weight_key] * jnp.sum(over)

    def check(cp, n, m):
        for key in ("low", "high"):
            if jnp.shape(cp[key]) != (m,):
                raise ValueError(f"{key}: expected shape ({m},), got {jnp.shape(cp[key])}")
        if bool(jnp.any(jnp.asarray(cp["low"]) >= jnp.asarray(cp["high"]))):
            raise ValueError(f"low/high: expected low < high, got {cp['low']} and {cp['high']}")
        if float(cp[weight_key]) < 0:
            raise ValueError(f"{weight_key}: expected >= 0, got {cp[weight_key]}")

    return Cost(lambda cp, t, e: jnp.zeros(()), control, check)


@functools.cache
def control_change(weight_key: str = "change_weight", limit_key: str = "change_limit") -> Cost:
    """w * sum relu(|u_t - u_{t-1}| - limit)^2: control changing more than a set amount.

    cost_params {weight_key: (), limit_key: (m,)}. Couples u_t with u_{t-1}.
    """

    def control(cp, t, u, u_prev):
        return cp[weight_key] * jnp.sum(jax.nn.relu(jnp.abs(u - u_prev) - cp[limit_key]) ** 2)

    def check(cp, n, m):
        if jnp.shape(cp[limit_key]) != (m,) or bool(jnp.any(jnp.asarray(cp[limit_key]) < 0)):
            raise ValueError(f"{limit_key}: expected shape ({m},) with entries >= 0")
        if float(cp[weight_key]) < 0:
            raise ValueError(f"{weight_key}: expected >= 0, got {cp[weight_key]}")

    return Cost(lambda cp, t, e: jnp.zeros(()), control, check)


def sum_costs(*costs: Cost) -> Cost:
    """The sum of several costs; all read the same cost_params dict."""
    try:
        return _sum_costs(costs)
    except TypeError:  # a cost with an unhashable member: an uncached sum
        return _sum_costs.__wrapped__(costs)


@functools.cache
def _sum_costs(costs: tuple[Cost, ...]) -> Cost:
    def state(cp, t, e):
        return sum(c.state(cp, t, e) for c in costs)

    def control(cp, t, u, u_prev):
        return sum(c.control(cp, t, u, u_prev) for c in costs)

    def check(cp, n, m):
        for c in costs:
            c.check(cp, n, m)

    return Cost(state, control, check)


@functools.cache
def until(cost: Cost) -> Cost:
    """``cost`` up to a stop step, a constant after it: a window cut short by a termination or
    an episode's end. cost_params {"inner": cost's own, "stop": () int, "dead": ()}:

        c_state(t, e)      = cost.state(t, e)    if t <= stop  else dead   (state s_t)
        c_control(t, u, .) = cost.control(...)   if t <  stop  else 0      (control u_t)

    so step t (u_t, then s_{t+1}) counts while t < stop, and every gradient after it is zero
    (the constant ``dead`` has none). ``check`` is the inner cost's on cp["inner"]."""

    def state(cp, t, e):
        return jnp.where(t <= cp["stop"], cost.state(cp["inner"], t, e), cp["dead"])

    def control(cp, t, u, u_prev):
        live = cost.control(cp["inner"], t, u, u_prev)
        return jnp.where(t < cp["stop"], live, jnp.zeros_like(live))

    return Cost(state, control, lambda cp, n, m: cost.check(cp["inner"], n, m))


def window_cost(cost: Cost, cp, s, ref, u, u_prev, t) -> Array:
    """J of one window. s, ref: (H+1, n); u: (H, m); u_prev: (m,); t: (H+1,) -> ()."""
    return jnp.sum(step_costs(cost, cp, s, ref, u, u_prev, t))


def step_costs(cost: Cost, cp, s, ref, u, u_prev, t) -> Array:
    """The one-step cost of each step of a window: c_state(s_{t+1}) + c_control(u_t). (H,)."""
    e = s[1:] - ref[1:]
    u_before = jnp.concatenate([u_prev[None], u[:-1]], axis=0)
    c_s = jax.vmap(cost.state, (None, 0, 0))(cp, t[1:], e)
    c_u = jax.vmap(cost.control, (None, 0, 0, 0))(cp, t[:-1], u, u_before)
    return c_s + c_u


def window_grads(cost: Cost, cp, s, ref, u, u_prev, t) -> tuple[Array, Array]:
    """Direct partial derivatives of J. Returns (g_s, g_u):

    g_s[j] = grad of c_state at state s_{j+1}, (H, n) -- Q_t (s_t - s*_t) for the quadratic;
    g_u[j] = d/du_j of the window's control cost with states held fixed, (H, m) -- R_t u_t.
    (Cheap reverse mode over the cost only; no simulator is differentiated here.)
    """
    g_s = jax.vmap(jax.grad(cost.state, argnums=2), (None, 0, 0))(cp, t[1:], s[1:] - ref[1:])

    def control_total(u):
        u_before = jnp.concatenate([u_prev[None], u[:-1]], axis=0)
        return jnp.sum(jax.vmap(cost.control, (None, 0, 0, 0))(cp, t[:-1], u, u_before))

    return g_s, jax.grad(control_total)(u)
