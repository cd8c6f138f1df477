"""Policies: u = apply(theta, phi(s, t)), theta any pytree (optax/flax style).

A :class:`Policy` is a value of two pure functions, ``init(key) -> theta`` and
``apply(theta, phi) -> u`` with phi (k,) and u (m,). The paper's policy is linear in the
features, u = theta^T phi with theta (k, m) (:func:`linear`, the default everywhere). Any
differentiable policy works with every estimator: the policy gradient of a window is

    g = (1/H) sum_t (d u_t / d theta)^T grad_u_t,

which the estimators take with one ``jax.vjp`` of ``apply`` over the window's stacked features
(for the linear policy it is phi^T grad_u / H, and that exact code path is kept).

Shipped: :func:`linear`, :func:`mlp`, :func:`residual_mlp` (u = theta["linear"]^T phi +
MLP(phi), the MLP's last layer zero at init so learning starts at the linear controller),
:func:`from_flax` (any ``flax.linen.Module``) and :func:`from_function`.

A *mask* is a pytree of 0/1 of theta's structure (1 = free, 0 = forced to zero); the learner
multiplies every gradient by it. :func:`expand_mask` also takes a (k, m) mask for the linear
part alone (the rest free) and ``None`` subtrees (free). A dict theta's entry ``"linear"``, a
(k, m) array, is by convention its linear part (:func:`with_linear`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pgsd_jax._checks import float_dtype

Array = jax.Array
PyTree = Any
ACTIVATIONS = ("tanh", "relu", "elu", "gelu", "softplus", "sigmoid")


class Policy(NamedTuple):
    """name: for messages; init(key) -> theta (pytree); apply(theta, phi (k,)) -> u (m,)."""

    name: str
    init: Callable[[Array], PyTree]
    apply: Callable[[PyTree, Array], Array]


def linear_policy(theta: Array, phi: Array) -> Array:
    """u = theta^T phi. theta: (k, m), phi: (k,) -> u: (m,)."""
    return phi @ theta


@functools.cache
def linear(k: int, m: int) -> Policy:
    """The paper's policy u = theta^T phi, theta (k, m) (zeros at init). Cached: the same
    (k, m) gives the same value, so problems built alike share compiled programs."""
    return Policy("linear", lambda key: jnp.zeros((k, m)), linear_policy)


def is_linear(policy: Policy | None) -> bool:
    """True for the linear policy (None counts as linear): the estimators' phi^T grad_u path."""
    return policy is None or policy.apply is linear_policy


def _activation(name: str) -> Callable:
    if name not in ACTIVATIONS:
        raise ValueError(f"policy.activation: expected one of {ACTIVATIONS}, got {name!r}")
    return getattr(jax.nn, name) if name != "tanh" else jnp.tanh


def mlp_init(key: Array, sizes: Sequence[int], zero_last: bool = False) -> list[dict]:
    """Layers [{"w": (d_in, d_out), "b": (d_out,)}] for widths sizes = (k, h_1, ..., m):
    LeCun-normal weights, zero biases; the last layer all zero if ``zero_last``."""
    layers = []
    keys = jax.random.split(key, len(sizes) - 1)
    for i, (d_in, d_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        w = jax.random.normal(keys[i], (d_in, d_out)) / np.sqrt(d_in)
        if zero_last and i == len(sizes) - 2:
            w = jnp.zeros((d_in, d_out))
        layers.append({"w": w, "b": jnp.zeros((d_out,))})
    return layers


def mlp_apply(layers: list[dict], x: Array, activation: Callable) -> Array:
    """The MLP: activation after every layer but the last. x: (d_0,) -> (d_L,)."""
    for layer in layers[:-1]:
        x = activation(x @ layer["w"] + layer["b"])
    last = layers[-1]
    return x @ last["w"] + last["b"]


def _check_sizes(k, m, hidden) -> tuple[int, ...]:
    for name, v in (("k", k), ("m", m)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"policy.{name}: expected an integer >= 1, got {v!r}")
    hidden = tuple(hidden)
    if any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in hidden):
        raise ValueError(f"policy.hidden: expected layer widths (integers >= 1), got {hidden!r}")
    return hidden


@functools.cache
def mlp(k: int, m: int, hidden: tuple[int, ...] = (32, 32), activation: str = "tanh") -> Policy:
    """u = MLP(phi), widths (k, *hidden, m); theta a list of {"w", "b"} layers. Cached."""
    hidden, act = _check_sizes(k, m, hidden), _activation(activation)
    sizes = (k, *hidden, m)
    return Policy(
        "mlp", lambda key: mlp_init(key, sizes), lambda theta, phi: mlp_apply(theta, phi, act)
    )


@functools.cache
def residual_mlp(
    k: int, m: int, hidden: tuple[int, ...] = (32, 32), activation: str = "tanh"
) -> Policy:
    """u = theta["linear"]^T phi + MLP_theta["mlp"](phi). At init the linear part is zero and
    the MLP's last layer is zero, so u = 0; :func:`with_linear` puts a PD controller in the
    linear part, and learning starts exactly at it. Cached."""
    hidden, act = _check_sizes(k, m, hidden), _activation(activation)
    sizes = (k, *hidden, m)

    def init(key):
        return {"linear": jnp.zeros((k, m)), "mlp": mlp_init(key, sizes, zero_last=True)}

    def apply(theta, phi):
        return linear_policy(theta["linear"], phi) + mlp_apply(theta["mlp"], phi, act)

    return Policy("residual_mlp", init, apply)


def from_function(apply: Callable, init: Callable, name: str = "custom") -> Policy:
    """A policy from plain functions: apply(theta, phi (k,)) -> u (m,), init(key) -> theta."""
    if not callable(apply) or not callable(init):
        raise ValueError(f"policy: expected callables apply and init, got {apply!r}, {init!r}")
    return Policy(name, init, apply)


def from_flax(module, k: int, name: str | None = None) -> Policy:
    """A policy from a ``flax.linen.Module`` mapping phi (k,) to u (m,): init(key) is
    ``module.init(key, zeros(k))``, apply is ``module.apply``. Modules are hashable values,
    and the result is cached on (module, k), so equal modules share compiled programs."""
    return _from_flax(module, k, name or type(module).__name__)


@functools.cache
def _from_flax(module, k: int, name: str) -> Policy:
    return Policy(name, lambda key: module.init(key, jnp.zeros((k,))), module.apply)


def with_linear(policy: Policy, theta: PyTree, theta_lin) -> PyTree:
    """theta with its linear part set to theta_lin (k, m): theta_lin itself for the linear
    policy, theta with entry "linear" replaced for a dict that has one, else theta unchanged."""
    if is_linear(policy):
        return theta_lin
    if isinstance(theta, dict) and "linear" in theta:
        return {**theta, "linear": jnp.asarray(theta_lin, jnp.asarray(theta["linear"]).dtype)}
    return theta


def has_linear_part(policy: Policy, theta: PyTree) -> bool:
    """Whether theta has a linear part (:func:`with_linear` would use theta_lin)."""
    return is_linear(policy) or (isinstance(theta, dict) and "linear" in theta)


def _where(field: str, path) -> str:
    return field + jax.tree_util.keystr(path)


def check_theta(field: str, theta: PyTree, template: PyTree) -> PyTree:
    """theta as float arrays of template's structure and shapes, all finite; ValueError naming
    ``field`` and the leaf (e.g. ``theta0['mlp'][1]['w']``) otherwise."""
    want, got = jax.tree.structure(template), jax.tree.structure(theta)
    if want != got:
        raise ValueError(f"{field}: expected a pytree of structure {want}, got {got}")
    leaves = []
    for (path, t), a in zip(
        jax.tree_util.tree_flatten_with_path(template)[0], jax.tree.leaves(theta), strict=True
    ):
        try:
            a = jnp.asarray(a, float_dtype() if jnp.issubdtype(t.dtype, jnp.floating) else None)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{_where(field, path)}: expected a numeric array: {err}") from None
        if a.shape != tuple(t.shape):
            raise ValueError(
                f"{_where(field, path)}: expected shape {tuple(t.shape)}, got {tuple(a.shape)}"
            )
        if not bool(jnp.all(jnp.isfinite(a))):
            raise ValueError(
                f"{_where(field, path)}: expected finite entries, got a non-finite one"
            )
        leaves.append(a)
    return jax.tree.unflatten(got, leaves)


def check_output(policy: Policy, theta: PyTree, k: int, m: int) -> None:
    """ValueError naming ``policy`` unless apply(theta, phi (k,)) gives a float (m,) (shapes
    only, by ``jax.eval_shape``; nothing runs)."""
    try:
        out = jax.eval_shape(policy.apply, theta, jax.ShapeDtypeStruct((k,), jnp.float32))
    except Exception as err:  # noqa: BLE001 -- any failure of user code, reported with the field
        raise ValueError(
            f"policy: apply(theta, phi) failed for phi of shape ({k},): {err}"
        ) from None
    shape = getattr(out, "shape", None)
    if shape != (m,):
        raise ValueError(
            f"policy: expected apply(theta, phi) of shape ({m},) (m={m} controls) for phi of "
            f"shape ({k},), got {shape if shape is not None else type(out).__name__}"
        )


def expand_mask(field: str, mask, theta: PyTree) -> PyTree:
    """A 0/1 mask of theta's structure. mask: None (all free); a pytree of theta's structure,
    where a None subtree is free; or, for a theta with a linear part (a dict with "linear"), a
    (k, m) array for that part alone (the rest free). ValueError naming ``field`` otherwise."""

    def ones(t):
        return jnp.ones(jnp.shape(t), jnp.asarray(t).dtype)

    if mask is None:
        return jax.tree.map(ones, theta)
    if isinstance(theta, dict) and "linear" in theta and not isinstance(mask, dict):
        mask = {"linear": mask}
    if isinstance(theta, dict) and isinstance(mask, dict):
        extra = sorted(set(mask) - set(theta))
        if extra:
            raise ValueError(f"{field}: entries {extra} are not in theta (keys {sorted(theta)})")
        return {key: expand_mask(f"{field}[{key!r}]", mask.get(key), t) for key, t in theta.items()}
    if isinstance(theta, list | tuple) and isinstance(mask, list | tuple):
        if len(mask) != len(theta):
            raise ValueError(f"{field}: expected {len(theta)} entries like theta, got {len(mask)}")
        out = [
            expand_mask(f"{field}[{i}]", mk, t)
            for i, (mk, t) in enumerate(zip(mask, theta, strict=True))
        ]
        return type(theta)(out)
    if jax.tree.structure(theta).num_leaves != 1 or not _is_leaf(theta):
        raise ValueError(
            f"{field}: expected a mask of theta's structure {jax.tree.structure(theta)}, got "
            f"{type(mask).__name__}"
        )
    a = jnp.asarray(mask, jnp.asarray(theta).dtype)
    if a.shape != jnp.shape(theta):
        raise ValueError(f"{field}: expected shape {jnp.shape(theta)}, got {a.shape}")
    if not bool(jnp.all((a == 0) | (a == 1))):
        raise ValueError(f"{field}: expected entries 0 (forced to zero) or 1 (free)")
    return a


def _is_leaf(x) -> bool:
    return not isinstance(x, dict | list | tuple) and x is not None


def tree_size(tree: PyTree) -> int:
    """The number of parameters: the sum of the leaves' sizes."""
    return int(sum(np.size(a) for a in jax.tree.leaves(tree)))


# --- thetas of many seeds: every leaf (seeds, ...), as the learner returns them (NumPy) ---


def seed_count(thetas: PyTree) -> int:
    """The seeds of per-seed thetas (every leaf (seeds, ...))."""
    return len(jax.tree.leaves(thetas)[0])


def finite_seeds(thetas: PyTree) -> np.ndarray:
    """(seeds,) bool: the seeds whose every parameter is finite."""
    n = seed_count(thetas)
    rows = [np.isfinite(np.asarray(a).reshape(n, -1)).all(1) for a in jax.tree.leaves(thetas)]
    return np.logical_and.reduce(rows)


def take_seeds(thetas: PyTree, idx) -> PyTree:
    """The seeds ``idx`` (an index array, or one index: that seed, its axis kept)."""
    return jax.tree.map(lambda a: np.asarray(a)[np.atleast_1d(idx)], thetas)


def repeat_seeds(thetas: PyTree, n: int) -> PyTree:
    """Each seed ``n`` times in a row: leaves (seeds, ...) -> (seeds * n, ...)."""
    return jax.tree.map(lambda a: np.repeat(np.asarray(a), n, axis=0), thetas)


def update_count(hists: PyTree) -> int:
    """The updates of per-seed, per-update thetas (every leaf (seeds, U, ...))."""
    return np.shape(jax.tree.leaves(hists)[0])[1]


def at_update(hists: PyTree, u: int) -> PyTree:
    """Each seed's theta after update ``u``: leaves (seeds, U, ...) -> (seeds, ...)."""
    return jax.tree.map(lambda a: np.asarray(a)[:, u], hists)


def as_seeds(theta: PyTree, seeds: int) -> PyTree:
    """One theta as ``seeds`` identical seeds: leaves (...) -> (seeds, ...)."""
    return jax.tree.map(lambda a: np.broadcast_to(np.asarray(a), (seeds, *np.shape(a))), theta)


def pd_theta(rows_p, rows_d, gains_p, gains_d, k: int, m: int) -> np.ndarray:
    """theta (k, m) of a decoupled PD controller u_j = -Kp_j e_j - Kd_j de_j.

    rows_p[j] / rows_d[j]: the feature rows holding control j's position / velocity deviation;
    gains_p[j] / gains_d[j]: the gains in units of those features. Every other entry is zero.
    """
    theta = np.zeros((k, m), np.float32)
    for j in range(m):
        theta[rows_p[j], j] = -gains_p[j]
        theta[rows_d[j], j] = -gains_d[j]
    return theta
