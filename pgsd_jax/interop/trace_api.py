"""PGSD without a model: a recorded window of plain arrays in, the gradient and new theta out.

A robot, or any simulator, logs one window of H steps (any H >= 1):

    states      s_0 .. s_H            (H+1, n)
    controls    u_0 .. u_{H-1}        (H, m)     the policy's controls (before any noise)
    features    phi_0 .. phi_{H-1}    (H, k)     phi(s_t, t)
    references  s*_0 .. s*_H          (H+1, n)   optional: without them the cost sees s itself

and Algorithm 1 needs nothing else (no model, no simulator):

    grad_u_t = S^T sum_{t'=t+1..H} grad_s C_t'  +  grad_u C_t,    g = 1/H sum_t phi_t grad_u_t^T
    theta'   = optax update of theta with g * mask        (optax.sgd(alpha): theta - alpha g)

With another policy (``policy=``, :mod:`pgsd_jax.core.policy`) theta, g and the mask are pytrees
of ``policy.init``'s structure and g = 1/H sum_t (d u_t/d theta)^T grad_u_t (one vjp).

The estimate is :func:`pgsd_jax.estimators.pgsd.pgsd_gradient` on a
:class:`~pgsd_jax.core.rollout.Trace` built from the arrays, and the update is the one
:func:`pgsd_jax.learning.learn.update` applies, so a window logged from any system gives the same
theta
the jitted learner would.

:class:`TraceUpdater` checks every array once, outside jit (lengths that disagree, widths that do
not match S or theta, a non-finite entry, named by its step), then calls one jitted function. A
NaN never reaches theta: non-finite input is rejected, and an update whose gradient or result is
not finite (a cost that overflowed) raises and leaves the caller's theta and optimiser state as
they were. JAX code can call the pure :func:`pgsd_update` directly inside its own jit.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from pgsd_jax._checks import check_array, float_dtype
from pgsd_jax.core import costs as costs_lib
from pgsd_jax.core import policy as policy_lib
from pgsd_jax.core.rollout import Trace
from pgsd_jax.estimators.pgsd import pgsd_gradient
from pgsd_jax.learning.learn import all_finite

Array = jax.Array


class Update(NamedTuple):
    """What one window gives (pytrees of theta's structure in place of (k, m) for a non-linear
    policy). g: (k, m) the PGSD gradient (masked); theta: (k, m) updated;
    opt_state: the optimiser's new state; costs: (H,) the window's one-step costs
    c_state(s_{t+1}) + c_control(u_t); finite: () bool, False if the update was refused."""

    g: Array
    theta: Array
    opt_state: Any
    costs: Array
    finite: Array


def pgsd_update(
    S, cost, cost_params, optimizer, mask, theta, opt_state, trace: Trace, policy=None
) -> Update:
    """One PGSD update from a trace (pure, jittable; cost, optimizer and policy are static).

    S: (n, m); mask: (k, m); theta: (k, m); trace: a Trace of H steps (x0, w, eps unused);
    policy: None (linear) or a :class:`~pgsd_jax.core.policy.Policy`, whose theta and mask are
    pytrees. If the gradient or the new theta is not finite, theta and opt_state come back
    unchanged and ``finite`` is False.
    """
    g = pgsd_gradient(S, cost, cost_params, trace, policy, theta)
    g = jax.tree.map(jnp.multiply, g, mask)  # g * mask
    updates, new_opt = optimizer.update(g, opt_state, theta)
    new_theta = optax.apply_updates(theta, updates)
    finite = all_finite(g) & all_finite(new_theta)
    keep = lambda new, old: jnp.where(finite, new, old)  # noqa: E731
    step_costs = costs_lib.step_costs(
        cost, cost_params, trace.s, trace.ref, trace.u, trace.u_prev, trace.t
    )
    return Update(
        g,
        jax.tree.map(keep, new_theta, theta),
        jax.tree.map(keep, new_opt, opt_state),
        step_costs,
        finite,
    )


_pgsd_update_jit = jax.jit(pgsd_update, static_argnames=("cost", "optimizer", "policy"))


def _width(features) -> int:
    """The width k of a (steps, k) features array (0 when it is not two-dimensional: the row
    check then names the field)."""
    shape = np.shape(features)
    return int(shape[1]) if len(shape) == 2 else 0


def _first_bad_row(a: np.ndarray) -> int | None:
    bad = ~np.all(np.isfinite(a), axis=tuple(range(1, a.ndim)))
    return int(np.argmax(bad)) if bad.any() else None


def _as_rows(name: str, value, width: int, what: str, t0: int) -> np.ndarray:
    """value as a float64 (rows, width) array; ValueError naming the field and the bad step."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(
            f"{name}: expected a numeric array of shape (steps, {width}): {err}"
        ) from None
    if a.ndim != 2 or a.shape[1] != width:
        raise ValueError(f"{name}: expected shape (steps, {width}) ({what}), got {tuple(a.shape)}")
    row = _first_bad_row(a)
    if row is not None:
        raise ValueError(
            f"{name}: non-finite value at step {t0 + row} (row {row}): {a[row].tolist()}"
        )
    return a


class TraceUpdater:
    """PGSD updates from recorded windows, for systems the framework does not simulate.

    S: (n, m) signed derivative; optimizer: an optax GradientTransformation (optax.sgd(alpha)
    is the paper's update); cost: a :class:`~pgsd_jax.core.costs.Cost` (default: the quadratic
    1/2 e^T Q e + 1/2 u^T R u, give Q (n,) and R (m,)); cost_params: the cost's weights
    (instead of Q, R); mask: (k, m) 1 = free, 0 = forced to zero (default: all free; k is then
    taken from theta); policy: a :class:`~pgsd_jax.core.policy.Policy` (default linear); theta
    is then a pytree of ``policy.init``'s structure, mask a 0/1 pytree of it (or a (k, m) mask
    of its linear part), and k the width of the features given. Everything is checked here,
    once; ValueError names the field.
    """

    def __init__(
        self, S, optimizer, *, Q=None, R=None, cost=None, cost_params=None, mask=None, policy=None
    ):
        S = np.asarray(S, np.float64)
        if S.ndim != 2:
            raise ValueError(f"S: expected a (n, m) matrix, got shape {S.shape}")
        self.n, self.m = S.shape
        self.S = check_array("S", S, S.shape)
        if cost is None:
            cost = costs_lib.quadratic()
            if cost_params is None:
                Q = np.ones(self.n) if Q is None else Q
                R = np.zeros(self.m) if R is None else R
                cost_params = {"Q": np.asarray(Q, np.float64), "R": np.asarray(R, np.float64)}
        elif Q is not None or R is not None:
            raise ValueError(
                "Q/R: give them only with the default quadratic cost; "
                "for another cost pass its weights as cost_params"
            )
        if cost_params is None:
            raise ValueError("cost_params: expected the weights of the given cost, got None")
        cost.check(cost_params, self.n, self.m)
        self.cost = cost
        self.cost_params = jax.tree.map(lambda a: jnp.asarray(a, float_dtype()), cost_params)
        if not isinstance(optimizer, optax.GradientTransformation):
            raise ValueError(
                f"optimizer: expected an optax GradientTransformation, got {type(optimizer)}"
            )
        self.optimizer = optimizer
        if policy is not None and not isinstance(policy, policy_lib.Policy):
            raise ValueError(f"policy: expected a pgsd_jax Policy (init, apply), got {policy!r}")
        self.policy = None if policy_lib.is_linear(policy) else policy
        self.mask = None
        if self.policy is not None:
            self._template = jax.eval_shape(self.policy.init, jax.random.PRNGKey(0))
            zeros = jax.tree.map(lambda t: jnp.zeros(t.shape, float_dtype()), self._template)
            self.mask = policy_lib.expand_mask("mask", mask, zeros)
            self._checked_k: set[int] = set()
            self._step = functools.partial(
                _pgsd_update_jit, cost=cost, optimizer=optimizer, policy=self.policy
            )
            return
        if mask is not None:
            mask = np.asarray(mask, np.float64)
            if mask.ndim != 2 or mask.shape[1] != self.m:
                raise ValueError(f"mask: expected shape (k, {self.m}), got {mask.shape}")
            if not np.all((mask == 0) | (mask == 1)):
                raise ValueError("mask: expected entries 0 (forced to zero) or 1 (free)")
            self.mask = jnp.asarray(mask, float_dtype())
        # One compiled program per (cost, optimizer, shapes), shared by every updater using them.
        self._step = functools.partial(_pgsd_update_jit, cost=cost, optimizer=optimizer)

    @property
    def k(self) -> int | None:
        """Number of features, when fixed by the mask (None for a non-linear policy)."""
        if self.policy is not None:
            return None
        return None if self.mask is None else self.mask.shape[0]

    def check_theta(self, theta) -> Array:
        """theta as a (k, m) float array (a pytree of ``policy.init``'s structure for another
        policy); ValueError on a wrong structure or shape or a non-finite entry."""
        if self.policy is not None:
            return policy_lib.check_theta("theta", theta, self._template)
        if isinstance(theta, jax.Array) and theta.dtype == float_dtype() and theta.ndim == 2:
            k = self.k if self.k is not None else theta.shape[0]
            if theta.shape == (k, self.m) and np.all(np.isfinite(np.asarray(theta))):
                return theta  # the fast path of a running loop: no copy, no eager JAX op
        a = np.asarray(theta, np.float64)
        if a.ndim != 2:
            raise ValueError(
                f"theta: expected shape (k, {self.m}) (k features, m={self.m} "
                f"controls), got {a.shape}"
            )
        k = self.k if self.k is not None else a.shape[0]
        return check_array("theta", a, (k, self.m), f"(k={k} features, m={self.m} controls)")

    def init(self, theta0) -> Any:
        """The optimiser state for starting parameters theta0 (k, m)."""
        return self.optimizer.init(self.check_theta(theta0))

    def window(self, theta, states, controls, features, references=None, *, t0=0, u_prev=None):
        """A validated :class:`~pgsd_jax.core.rollout.Trace` of the window (shapes: module
        docstring).

        t0: the step index of s_0 (time-varying cost weights are read at t0 + j); u_prev: (m,)
        the control before u_0 (only control-change costs use it; default zeros).
        """
        theta = self.check_theta(theta)
        k = theta.shape[0] if self.policy is None else _width(features)
        if isinstance(t0, bool) or not isinstance(t0, int | np.integer) or t0 < 0:
            raise ValueError(f"t0: expected an integer >= 0, got {t0!r}")
        t0 = int(t0)
        s = _as_rows("states", states, self.n, f"H+1 states of n={self.n}", t0)
        u = _as_rows("controls", controls, self.m, f"H controls of m={self.m}", t0)
        phi = _as_rows("features", features, k, f"H feature vectors of k={k}", t0)
        H = u.shape[0]
        if H < 1:
            raise ValueError("controls: expected at least one step (H >= 1), got 0 rows")
        if s.shape[0] != H + 1:
            raise ValueError(
                f"states: expected H+1 = {H + 1} rows for {H} controls (s_0..s_H), got {s.shape[0]}"
            )
        if phi.shape[0] != H:
            raise ValueError(
                f"features: expected H = {H} rows (one per control), got {phi.shape[0]}"
            )
        if references is None:
            ref = np.zeros_like(s)
        else:
            ref = _as_rows("references", references, self.n, f"H+1 references of n={self.n}", t0)
            if ref.shape[0] != H + 1:
                raise ValueError(
                    f"references: expected H+1 = {H + 1} rows (s*_0..s*_H), got {ref.shape[0]}"
                )
        u_prev = np.zeros(self.m) if u_prev is None else u_prev
        u_prev = np.asarray(u_prev, np.float64)
        if u_prev.shape != (self.m,) or not np.all(np.isfinite(u_prev)):
            raise ValueError(
                f"u_prev: expected shape ({self.m},) with finite entries "
                f"(the control before u_0), got {u_prev.tolist()}"
            )
        # NumPy arrays of the working dtype: jit converts them (no eager JAX op per window).
        f = np.dtype(float_dtype())
        if self.policy is not None:
            if k not in self._checked_k:
                policy_lib.check_output(self.policy, theta, k, self.m)
                self._checked_k.add(k)
            eps = jax.tree.map(lambda a: np.zeros((H, *a.shape), f), self._template)
        else:
            eps = np.zeros((H, k, self.m), f)
        return Trace(
            s=s.astype(f),
            ref=ref.astype(f),
            phi=phi.astype(f),
            u=u.astype(f),
            w=np.zeros((H, self.m), f),
            eps=eps,
            t=np.arange(t0, t0 + H + 1, dtype=np.int32),
            u_prev=u_prev.astype(f),
            x0=None,
        )

    def update_trace(self, theta, opt_state, trace: Trace) -> Update:
        """The update from an already validated trace (see :meth:`window`)."""
        theta = self.check_theta(theta)
        mask = self.mask
        if self.policy is not None:
            pass  # the mask pytree was fixed at creation
        elif mask is None or mask.shape != theta.shape:
            mask = self.mask = jnp.ones(theta.shape, float_dtype())  # k fixed from now on
        out = self._step(
            self.S,
            cost_params=self.cost_params,
            mask=mask,
            theta=theta,
            opt_state=opt_state,
            trace=trace,
        )
        if not bool(out.finite):
            raise FloatingPointError(
                f"PGSD update at steps {int(trace.t[0])}..{int(trace.t[-1])}: the gradient or "
                "the new theta is not finite although the window is (did the cost overflow?); "
                "theta and the optimiser state were not changed"
            )
        return out

    def update(
        self, theta, opt_state, states, controls, features, references=None, *, t0=0, u_prev=None
    ) -> Update:
        """Check the window, then one PGSD update. Returns :class:`Update` (g, theta, opt_state,
        costs, finite). Arrays as in the module docstring; t0, u_prev as in :meth:`window`."""
        trace = self.window(theta, states, controls, features, references, t0=t0, u_prev=u_prev)
        return self.update_trace(theta, opt_state, trace)
