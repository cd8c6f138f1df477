"""Derivatives of the native MuJoCo C step by finite differences, as JAX functions
(:func:`pgsd_jax.interop.native.native_step`'s step, the whole control step: substeps and the
map from controls to actuators included), each one ``mujoco.rollout`` call per control step for
every seed at once (:class:`pgsd_jax.interop.native_pool._Pool`):

    native_jacobians   (x', F_x, F_u): every column, 1 + n_x + nu rollouts
    native_tangents    (x', F_x dx_i + F_u du_i for D given directions i): one rollout per
                       direction that is not zero, or the columns where those are fewer
                       (1 + min(live directions, n_x + nu) rollouts)

x = (qpos, qvel[, act]) flattened (n_x = nq + nv + na). The exact gradient needs the closed
loop's d x_j/d u_t for t < j inside a window of H steps, not every column: carried forward as
tangents (:func:`pgsd_jax.core.rollout.rollout` with ``tangents``) it needs at step j of the
window only the (j + 1) m directions of the controls so far: at most H + m H (H + 1) / 2
rollouts per window instead of H (1 + n_x + nu) (the Ant, n_x = 29, nu = m = 8, H = 5: 122
against 190, its last step differencing the 37 columns rather than 40 directions).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from pgsd_jax.interop.native_pool import _checked, _Pool, guarded, host_call, model_name


def _probed_pool(mj_model, threads, name):
    """(n_x, n_x + nu, label, the rollout pool, probed once) of a model checked for the native
    backend: what both differencing callbacks start from."""
    mj_model = _checked(mj_model)
    nx = mj_model.nq + mj_model.nv + mj_model.na
    label = name or model_name(mj_model)
    pool = _Pool(mj_model, threads)
    pool.probe(label)
    return nx, nx + mj_model.nu, label, pool


def _steps(pool, inputs, nx: int, substeps: int) -> np.ndarray:
    """x' (N, n_x) after one control step (``substeps`` physics steps, the control held) from
    each row of ``inputs`` (N, n_x + nu): the state, then the actuator controls."""
    control = np.repeat(inputs[:, None, nx:], substeps, axis=1)
    return pool(inputs[:, :nx], control)[:, -1, 1 : 1 + nx]


def native_jacobians(
    mj_model,
    substeps: int = 1,
    ctrl: Callable | None = None,
    eps: float = 1e-7,
    centered: bool = False,
    threads=None,
    name: str | None = None,
) -> Callable:
    """jac(x, u) -> (x' (n_x,), F_x (n_x, n_x), F_u (n_x, m)): the step of :func:`native_step`
    and its Jacobians on the flattened state x = (qpos, qvel[, act]) (n_x = nq + nv + na), by
    finite differences of native MuJoCo C.

    Each of the n_x state entries and nu actuator controls is moved by ``eps`` (both ways with
    ``centered``) and the control step rerun from the same state: 1 + n_x + nu rollouts of
    ``substeps`` physics steps (1 + 2 (n_x + nu) centred), all in one multi-threaded C call, in
    float64 on the host whatever JAX's dtype; under ``jax.vmap`` every seed's too. d x'/d u is
    d x'/d ctrl times the JAX Jacobian of ``ctrl`` (the map from controls to actuators).
    A quaternion entry is moved off the unit sphere like any other; MuJoCo normalises
    quaternions in its kinematics and integration, as MJX does, so the columns agree with MJX's
    forward mode. Across a contact event inside the step a difference is not a derivative, so
    ``eps`` is small: on 150 control steps of the car (tests/test_car.py) the closed-loop
    d x'/d x agrees with MJX's forward mode to a median 7e-5 and at most 1.1e-3 (relative,
    per step) at eps = 1e-7 or 1e-8, forward or centred; at 1e-6 forward, two steps by 3e-2,
    at 1e-5 centred, one by 1e2 (a contact switching inside the difference).

    MuJoCo ships ``mjd_transitionFD`` for one physics step in tangent space; this differences
    the whole control step (substeps and the actuator map) in the learner's coordinates, batched
    over seeds, which that function does not.
    """
    nx, ni, label, pool = _probed_pool(mj_model, threads, name)
    signs = (1.0, -1.0) if centered else (1.0,)
    moves = np.concatenate([np.zeros((1, ni))] + [s * eps * np.eye(ni) for s in signs])

    def host(packed):  # packed (..., n_x + nu): the state and the actuator controls
        batch, flat = packed.shape[:-1], packed.reshape(-1, ni).astype(np.float64)
        inputs = (flat[:, None, :] + moves[None]).reshape(-1, ni)  # (B (1 + P), ni)
        out = _steps(pool, inputs, nx, substeps).reshape(flat.shape[0], -1, nx)
        x_next = out[:, 0]
        if centered:
            J = (out[:, 1 : 1 + ni] - out[:, 1 + ni :]) / (2 * eps)  # (B, ni, n_x)
        else:
            J = (out[:, 1:] - out[:, :1]) / eps
        result = np.concatenate([x_next, J.reshape(len(flat), -1)], axis=1)
        return result.reshape(*batch, -1).astype(packed.dtype)

    host = guarded(host, label, "finite differences through mujoco.rollout")

    def jac(x, u):
        act = (lambda v: v) if ctrl is None else ctrl
        xf = jnp.concatenate(list(x))
        c = act(u).astype(xf.dtype)
        out = host_call(
            host, jax.ShapeDtypeStruct((nx + ni * nx,), xf.dtype), jnp.concatenate([xf, c])
        )
        J = out[nx:].reshape(ni, nx)
        return out[:nx], J[:nx].T, J[nx:].T @ jax.jacfwd(act)(u).astype(xf.dtype)

    return jac


def native_tangents(
    mj_model,
    substeps: int = 1,
    ctrl: Callable | None = None,
    eps: float = 1e-7,
    threads=None,
    name: str | None = None,
) -> Callable:
    """tan(x, u, dx (D, n_x), du (D, m)) -> (x' (n_x,), dx' (D, n_x)): the step of
    :func:`pgsd_jax.interop.native.native_step` and its directional derivatives
    dx'_i = F_x dx_i + F_u du_i along D directions, by forward differences of native MuJoCo C.

    Direction i (the state's and the actuator controls' part, du mapped through the JAX
    Jacobian of ``ctrl``) is scaled to a largest entry of ``eps`` and the control step rerun from
    x moved along it: dx'_i = (x'(x + eps d_i/|d_i|) - x') |d_i| / eps, |.| the largest entry, so
    each difference moves the inputs as far as one column of :func:`native_jacobians` does. A
    direction that is exactly zero costs nothing (its derivative is zero); where a seed has at
    least n_x + nu directions that are not, its n_x + nu columns are differenced instead and the
    directions multiplied in (float64, on the host), so a call never costs more rollouts than
    :func:`native_jacobians`. A direction with a NaN gives NaN. Everything else (float64 on the
    host, one C call for every seed under ``jax.vmap``, the quaternion moved off the unit sphere
    like any entry, ``eps`` and contacts) as :func:`native_jacobians`.
    """
    nx, ni, label, pool = _probed_pool(mj_model, threads, name)
    columns = eps * np.eye(ni)

    def host(packed):  # packed (..., (1 + D) ni): the state and controls, then D directions
        batch = packed.shape[:-1]
        flat = packed.reshape(-1, packed.shape[-1]).astype(np.float64)
        B = flat.shape[0]
        base, d = flat[:, :ni], flat[:, ni:].reshape(B, -1, ni)
        size = np.abs(d).max(axis=2)  # (B, D); NaN stays NaN, so such a direction is live
        live = ~(size == 0)
        full = live.sum(axis=1) >= ni  # cheaper as columns
        bd, dd = np.nonzero(live & ~full[:, None])
        bf = np.flatnonzero(full)
        inputs = np.concatenate([
            base,
            base[bd] + eps * d[bd, dd] / size[bd, dd, None],
            (base[bf, None, :] + columns[None]).reshape(-1, ni),
        ])  # fmt: skip
        out = _steps(pool, inputs, nx, substeps)
        x_next, moved, cols = out[:B], out[B : B + len(bd)], out[B + len(bd) :]
        tangents = np.zeros((B, d.shape[1], nx))
        tangents[bd, dd] = (moved - x_next[bd]) * (size[bd, dd, None] / eps)
        J = (cols.reshape(len(bf), ni, nx) - x_next[bf, None]) / eps  # J[b, i] = d x'/d in_i
        tangents[bf] = np.einsum("bdi,bix->bdx", d[bf], J)
        result = np.concatenate([x_next, tangents.reshape(B, -1)], axis=1)
        return result.reshape(*batch, -1).astype(packed.dtype)

    host = guarded(host, label, "directional differences through mujoco.rollout")

    def tan(x, u, dx, du):
        act = (lambda v: v) if ctrl is None else ctrl
        xf = jnp.concatenate(list(x))
        c = act(u).astype(xf.dtype)
        dc = du.astype(xf.dtype) @ jax.jacfwd(act)(u).astype(xf.dtype).T  # (D, nu)
        D = dx.shape[0]
        packed = jnp.concatenate([xf, c, jnp.concatenate([dx.astype(xf.dtype), dc], 1).ravel()])
        out = host_call(host, jax.ShapeDtypeStruct((nx + D * nx,), xf.dtype), packed)
        return out[:nx], out[nx:].reshape(D, nx)

    return tan
