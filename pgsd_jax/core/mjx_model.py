"""MJX models inside a task's params: loading an MJCF quietly, scaling fields, swapping models.

Every MJX task keeps its MJX model in ``params.model`` and a blank ``mjx.Data`` in
``params.data0`` (a NamedTuple, so ``params._replace`` makes a changed copy). An approximate model
of the task is the same params with that model changed:

    scaled(params, {"body_mass": 1.3, "dof_damping": 0.5})   # fields times factors (jit-safe)
    with_model(params, *load("lighter_arm.xml")[1:])        # another MJCF, same joints/actuators

Field names are MuJoCo's (``body_mass``, ``body_inertia``, ``dof_damping``, ``dof_armature``,
``actuator_gear``, ``geom_friction``, ...); a task without an MJX model (the linear system, the
JAX arm) has its own params' fields scaled the same way (``scaled(params, {"A": 1.1})``). A
factor is a number or an array broadcast against the field (one factor per body, say).
Scaling works on traced params (under jit and vmap), so a model error or a per-seed system
costs no host work. It multiplies the stored fields only: the constants MuJoCo derives from
them when a model is compiled (``mj_setConst``: ``body_subtreemass``, ``dof_invweight0``,
``body_invweight0``, ...) keep their nominal values. MJX reads those only in the constraint
solver's regularisation (``constraint.py``), so a model without contacts or limits moves
exactly as the scaled MJCF would.
"""

from __future__ import annotations

import contextlib
import functools
import io
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np


@functools.cache
def mjx():
    """The ``mujoco.mjx`` module. Its import prints "Failed to import warp" with a plain print
    (harmless on CPU); swallow it so command output stays clean."""
    with contextlib.redirect_stdout(io.StringIO()):
        # deferred import: mujoco.mjx prints at import (the warp message); swallowed here
        from mujoco import mjx as module
    return module


def load(xml_path: str | Path):
    """(mj_model, mjx_model, mjx_data0) for an MJCF file: native model, MJX model, blank data."""
    mj_model = mujoco.MjModel.from_xml_path(str(xml_path))
    m = mjx()
    model = m.put_model(mj_model)
    return mj_model, model, m.make_data(model)


def model_of(params, what: str):
    """``params.model`` if it is an MJX model; ValueError naming ``what`` otherwise."""
    model = getattr(params, "model", None)
    if not _is_mjx(model):
        raise ValueError(
            f"{what}: needs a task simulated by MJX (its MJX model in params.model); this "
            f"task's params have {'no model' if model is None else type(model).__name__}"
            " (backend 'jax' or 'native'? use backend 'mjx')"
        )
    return model


def _is_mjx(model) -> bool:
    return model is not None and hasattr(model, "body_mass") and hasattr(model, "opt")


def _field(params, name: str):
    """(owner, value): a field of the MJX model params.model, else of the params themselves."""
    model = getattr(params, "model", None)
    if _is_mjx(model) and not name.startswith("_") and hasattr(model, name):
        return "model", getattr(model, name)
    if name in getattr(params, "_fields", ()):
        return "params", getattr(params, name)
    return None, None


def check_scale(params, factors: dict, what: str = "method.model.scale") -> dict:
    """The factors as {field: float array}, checked: every name a floating-point field of the
    task's MJX model (``params.model``) or, failing that, of its params (a non-MJX task's
    constants, e.g. the linear task's A and B); every factor finite, >= 0 and broadcastable to
    the field. Reads shapes and dtypes only, so it works on traced params. ValueError naming
    ``what.FIELD``."""
    if not isinstance(factors, dict):
        raise ValueError(f"{what}: expected a table {{field = factor}}, got {factors!r}")
    out = {}
    for name, factor in factors.items():
        owner, value = _field(params, name)
        if owner is None:
            known = "MuJoCo's names, e.g. body_mass, body_inertia, dof_damping, actuator_gear, "
            known += "geom_friction" if _is_mjx(getattr(params, "model", None)) else ""
            fields = [f for f in getattr(params, "_fields", ()) if f != "model"]
            raise ValueError(
                f"{what}.{name}: not a field of the task's MJX model or params ({known}"
                f"{'; params: ' + ', '.join(fields) if fields else ''})"
            )
        if not hasattr(value, "dtype") or not jnp.issubdtype(value.dtype, jnp.floating):
            raise ValueError(f"{what}.{name}: not a floating-point array field")
        try:
            f = np.asarray(factor, np.float64)
        except jax.errors.TracerArrayConversionError:
            f = None  # traced (a seed's drawn system): its values are checked where drawn
        except (TypeError, ValueError):
            raise ValueError(
                f"{what}.{name}: expected a number or a list, got {factor!r}"
            ) from None
        if f is None:
            f = factor
        elif not np.all(np.isfinite(f)) or np.any(f < 0):
            raise ValueError(f"{what}.{name}: expected finite factors >= 0, got {factor!r}")
        try:
            np.broadcast_shapes(jnp.shape(f), value.shape)
        except ValueError:
            raise ValueError(
                f"{what}.{name}: factor of shape {jnp.shape(f)} does not broadcast to the field's "
                f"shape {tuple(value.shape)}"
            ) from None
        out[name] = f
    return out


def scaled(params, factors: dict, what: str = "method.model.scale"):
    """params with the named fields (of ``params.model``, else of params) multiplied by
    ``factors`` (see :func:`check_scale`)."""
    factors = check_scale(params, factors, what)
    changes = {"model": {}, "params": {}}
    for name, f in factors.items():
        owner, value = _field(params, name)
        changes[owner][name] = value * jnp.asarray(f, value.dtype)
    if changes["model"]:
        params = params._replace(model=params.model.replace(**changes["model"]))
    return params._replace(**changes["params"])


def structure(model) -> dict:
    """What two models must share to stand in for each other: sizes, joint types, joint and
    actuator names (from an MJX or a native model)."""
    names = model.names if isinstance(model.names, bytes) else bytes(model.names)

    def name(adr):
        return names[int(adr) :].split(b"\0", 1)[0].decode()

    return {
        "nq": int(model.nq),
        "nv": int(model.nv),
        "nu": int(model.nu),
        "joint types": [int(j) for j in np.asarray(model.jnt_type)],
        "joints": [name(a) for a in np.asarray(model.name_jntadr)],
        "actuators": [name(a) for a in np.asarray(model.name_actuatoradr)],
    }


def check_same_structure(model, other, what: str) -> None:
    """ValueError naming ``what`` and the first difference unless ``other`` has ``model``'s
    sizes, joints and actuators."""
    mine, theirs = structure(model), structure(other)
    for key, value in mine.items():
        if theirs[key] != value:
            raise ValueError(
                f"{what}: the model's {key} differ from the task's: expected {value}, got "
                f"{theirs[key]}"
            )


def with_model(params, model, data0, what: str = "method.model.xml"):
    """params with another MJX model and its blank data (checked to match the task's)."""
    check_same_structure(model_of(params, what), model, what)
    return params._replace(model=model, data0=data0)


def step(model, data):
    """``mjx.step(model, data)`` with every leaf of the new data in the dtype of ``data``'s.

    Under ``jax.enable_x64``, MJX 3.17's step returns some integer fields (``ten_wrapadr``,
    ``ten_wrapnum``, ``wrap_obj`` on the car) as int64 where ``make_data`` made them int32, so a
    ``lax.scan`` or ``fori_loop`` over steps fails on the carry's types; casting back keeps
    float64 checks of contact models possible. In float32 every dtype already matches and the
    cast is the identity (bit-identical results)."""
    new = mjx().step(model, data)
    return jax.tree.map(lambda a, b: a.astype(b.dtype) if a.dtype != b.dtype else a, new, data)
