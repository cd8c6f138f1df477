"""Field checks shared by every layer: each raises ``ValueError`` naming the field, what was
expected and what was given (python-control's ``_check_shape`` messages are the model).

:func:`check_fields` checks config values against their dataclass annotations before the
dataclass is built. Also the float dtype of the current JAX mode and the host's core count:
facts every layer may need and none owns.
"""

from __future__ import annotations

import math
import os
import types
import typing
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


def check_positive(name: str, value, *, integer: bool = False) -> None:
    """ValueError unless value is a finite number > 0 (an integer if ``integer``)."""
    ok_type = isinstance(value, int) if integer else isinstance(value, int | float)
    if isinstance(value, bool) or not ok_type or not np.isfinite(value) or value <= 0:
        kind = "a positive integer" if integer else "a positive number"
        raise ValueError(f"{name}: expected {kind}, got {value!r}")


def float_dtype():
    """float32, or float64 inside ``jax.enable_x64(True)`` (for gradient checks)."""
    return jax.dtypes.canonicalize_dtype(np.float64)


def check_array(name: str, value, shape: tuple[int, ...], what: str = ""):
    """``value`` as a float jax array of exactly ``shape``; ValueError naming the field."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: expected a numeric array of shape {shape}: {err}") from None
    if arr.shape != tuple(shape):
        raise ValueError(f"{name}: expected shape {tuple(shape)} {what}, got {arr.shape}".strip())
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite entries, got {arr.tolist()}")
    return jnp.asarray(arr, float_dtype())


def cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _is_number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _describe(annotation) -> str:
    """'a number', 'a tuple of 2 numbers', ... for an annotation."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if annotation is float:
        return "a number"
    if annotation is int:
        return "an integer"
    if annotation is str:
        return "a string"
    if annotation is bool:
        return "true or false"
    if annotation is tuple:
        return "a list of numbers"
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_describe(args[0]).split(' ', 1)[-1]}s"
        inner = {_describe(a) for a in args}
        what = inner.pop().split(" ", 1)[-1] if len(inner) == 1 else "values"
        return f"a list of {len(args)} {what}s"
    if origin in (types.UnionType, typing.Union):
        return " or ".join(_describe(a) for a in args if a is not type(None)) + (
            " (or absent)" if type(None) in args else ""
        )
    if origin is dict or annotation is dict:
        return "a table"
    return f"a {getattr(annotation, '__name__', annotation)}"


def _matches(value, annotation) -> bool:
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if annotation is Any or annotation is object:
        return True
    if annotation is type(None):
        return value is None
    if annotation is float:
        return _is_number(value)
    if annotation is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if annotation in (str, bool):
        return isinstance(value, annotation)
    if origin in (types.UnionType, typing.Union):
        return any(_matches(value, a) for a in args)
    if annotation is tuple:  # numbers, nested to any depth (matrices, point lists)
        if not isinstance(value, tuple | list):
            return False
        return all(_is_number(v) or _matches(v, tuple) for v in value)
    if origin is tuple:
        if not isinstance(value, tuple | list):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_matches(v, args[0]) for v in value)
        return len(value) == len(args) and all(
            _matches(v, a) for v, a in zip(value, args, strict=True)
        )
    if origin is dict or annotation is dict:
        return isinstance(value, dict)
    if isinstance(annotation, type):
        return isinstance(value, annotation)
    return True  # an annotation this check does not know: left to the field's own checks


def _finite(value) -> bool:
    """False if a float in ``value`` (nested lists and tuples included) is nan or infinite."""
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, tuple | list):
        return all(_finite(v) for v in value)
    return True


def check_type(name: str, value, annotation) -> None:
    """ValueError unless ``value`` fits ``annotation`` (float accepts integers; a fixed-length
    tuple annotation fixes the length; ``tuple`` alone: numbers, nested to any depth). Numbers
    must be finite: TOML's nan and inf are refused wherever a number is expected."""
    if not _matches(value, annotation):
        raise ValueError(f"{name}: expected {_describe(annotation)}, got {value!r}")
    if annotation not in (Any, object, dict):
        check_finite(name, value)


def check_finite(name: str, value) -> None:
    """ValueError if a float in ``value`` (nested lists and tuples included) is nan or
    infinite; other values pass."""
    if not _finite(value):
        what = "a finite number" if isinstance(value, float) else "finite numbers"
        raise ValueError(f"{name}: expected {what}, got {value!r}")


def check_fields(cls, data: dict, prefix: str) -> None:
    """Check every entry of ``data`` against the annotation of the dataclass field of ``cls`` it
    sets, before ``cls(**data)`` runs (so a field's own checks never see a wrong type).
    ``prefix``: how the fields are named in errors, e.g. ``env``."""
    hints = typing.get_type_hints(cls)
    for key, value in data.items():
        if key in hints:
            check_type(f"{prefix}.{key}" if prefix else key, value, hints[key])
