"""Files a lab keeps for years: atomic writes, versioned containers, no pickle.

Format: ``.npz`` (numpy arrays, ``allow_pickle=False``) with a JSON header array ``__meta__``
holding ``{"format": NAME, "version": N, ...}``. Writes go to a temporary file in the same
folder, are fsynced and renamed over the target, then the folder is fsynced: a crash leaves
either the old file or the new one, never a torn one.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from tpc_hw.errors import TpcHwError


class StoreError(TpcHwError):
    """A stored file is missing, of the wrong format or version, or corrupt."""


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def save_arrays(
    path: str | Path,
    fmt: str,
    version: int,
    arrays: Mapping[str, np.ndarray],
    meta: Mapping[str, Any] | None = None,
) -> None:
    """Save named arrays plus JSON metadata as a versioned ``.npz``, atomically."""
    header = {"format": fmt, "version": int(version), **(meta or {})}
    buf = io.BytesIO()
    payload = {k: np.asarray(v) for k, v in arrays.items()}
    for k, v in payload.items():
        if v.dtype == object:
            raise StoreError(
                f"array {k!r} has dtype object; only plain numeric/str arrays are stored"
            )
    np.savez(buf, __meta__=np.array(json.dumps(header)), **payload)
    atomic_write_bytes(path, buf.getvalue())


def load_arrays(
    path: str | Path, fmt: str, max_version: int
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Load a file written by :func:`save_arrays`; checks format name and version."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError as exc:
        raise StoreError(f"{path}: no such file") from exc
    except (OSError, ValueError) as exc:
        raise StoreError(f"{path}: not a tpc-hw {fmt} file ({exc})") from exc
    if "__meta__" not in arrays:
        raise StoreError(f"{path}: not a tpc-hw file (no __meta__ header)")
    meta = json.loads(str(arrays.pop("__meta__")))
    if meta.get("format") != fmt:
        raise StoreError(f"{path}: expected a {fmt!r} file, found {meta.get('format')!r}")
    if int(meta.get("version", -1)) > max_version or int(meta.get("version", -1)) < 1:
        raise StoreError(
            f"{path}: {fmt} format version {meta.get('version')} not supported (max {max_version})"
        )
    return meta, arrays
