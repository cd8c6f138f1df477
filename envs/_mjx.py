"""Loading MJCF models into MJX quietly (shared by the MJX tasks)."""

from __future__ import annotations

import contextlib
import functools
import io
from pathlib import Path

import mujoco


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
