"""Writing result files so that an interrupted run never leaves a partial file behind.

Each write goes to a temporary file in the same directory, is flushed and fsynced, then moved
over the final name with ``os.replace`` (atomic on POSIX). Note ``np.savez("x.tmp")`` would
write ``x.tmp.npz``, so arrays are written through an open file handle instead.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path

import numpy as np


def write_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file, fsync, os.replace)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_npz(path: str | Path, arrays: dict) -> None:
    """np.savez_compressed of ``arrays`` to ``path``, atomically."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    write_atomic(path, buf.getvalue())


def save_json(path: str | Path, obj) -> None:
    """JSON of ``obj`` (indented) to ``path``, atomically."""
    write_atomic(path, (json.dumps(obj, indent=2, default=_plain) + "\n").encode())


def _plain(o):
    if isinstance(o, np.ndarray | np.generic):
        return o.tolist()
    if isinstance(o, tuple | set):
        return list(o)
    return str(o)


def load_npz(path: str | Path) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}
