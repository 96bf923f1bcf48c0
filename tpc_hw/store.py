"""Files a lab keeps for years: atomic writes, versioned containers, no pickle.

Format: ``.npz`` (numpy arrays, ``allow_pickle=False``) with a JSON header array ``__meta__``
holding ``{"format": NAME, "version": N, ...}``. Writes go to a temporary file in the same
folder, are fsynced and renamed over the target, then the folder is fsynced: a crash leaves
either the old file or the new one, never a torn one.

The temporary file is removed on every path this process controls (an exception, Ctrl-C,
SIGTERM turned into an exception by the CLI); its name carries the writer's pid
(``.NAME.PID.XXXX.tmp``), so the next write of the same target removes the leftovers of writers
that died by ``kill -9``. The new file keeps the mode of the file it replaces, or gets
``0666 & ~umask`` when created (as ``open()`` would), not ``mkstemp``'s 0600.

Loading never lets a library exception out: a missing, truncated, empty or bit-flipped file, a
missing array or bad metadata is a :class:`StoreError` naming the file (and the key) and what
was expected; :func:`load_checked` does the same for a whole ``Class.load``.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import stat
import tempfile
import zipfile
import zlib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from tpc_hw.errors import TpcHwError


class StoreError(TpcHwError):
    """A stored file is missing, of the wrong format or version, or corrupt."""


def _umask() -> int:
    """The process umask, read without changing it where Linux allows (/proc)."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _remove_orphans(path: Path) -> None:
    """Remove ``.NAME.PID.*.tmp`` left by writers of ``path`` that no longer run (kill -9)."""
    for tmp in path.parent.glob(f".{path.name}.*.tmp"):
        parts = tmp.name[len(path.name) + 2:].split(".")
        if len(parts) < 3 or not parts[0].isdigit():
            continue
        pid = int(parts[0])
        if pid == os.getpid():
            continue
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            with contextlib.suppress(OSError):
                tmp.unlink()
        except OSError:
            pass  # alive under another user: not ours to touch


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (see the module docstring). StoreError if the
    target cannot be written (a directory, no permission, disk full)."""
    path = Path(path)
    if path.is_dir():
        raise StoreError(f"{path}: is a directory; expected a file name to write")
    tmp: str | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        _remove_orphans(path)
        try:
            mode = stat.S_IMODE(path.stat().st_mode)
        except FileNotFoundError:
            mode = 0o666 & ~_umask()
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp",
                                   dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), mode)
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        tmp = None
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError as exc:
        raise StoreError(f"{path}: cannot write: {exc.strerror or exc}") from exc
    finally:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)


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
    """Load a file written by :func:`save_arrays`; checks format name and version.

    The returned mappings raise :class:`StoreError` (naming the file and key) for a missing key.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError as exc:
        raise StoreError(f"{path}: no such file") from exc
    except IsADirectoryError as exc:
        raise StoreError(f"{path}: is a directory; expected a tpc-hw {fmt} file") from exc
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as exc:
        raise StoreError(f"{path}: not a readable tpc-hw {fmt} file "
                         f"({type(exc).__name__}: {exc}); truncated or corrupt?") from exc
    if "__meta__" not in arrays:
        raise StoreError(f"{path}: not a tpc-hw file (no __meta__ header)")
    try:
        meta = json.loads(str(arrays.pop("__meta__")))
    except ValueError as exc:
        raise StoreError(f"{path}: key '__meta__': expected a JSON header ({exc})") from exc
    if not isinstance(meta, dict):
        raise StoreError(f"{path}: key '__meta__': expected a JSON object, got "
                         f"{type(meta).__name__}")
    if meta.get("format") != fmt:
        raise StoreError(f"{path}: expected a {fmt!r} file, found {meta.get('format')!r}")
    version = meta.get("version")
    if not isinstance(version, int) or isinstance(version, bool) or not 1 <= version <= max_version:
        raise StoreError(
            f"{path}: {fmt} format version {version!r} not supported (1..{max_version})"
        )
    return _Checked(meta, path, "__meta__ key"), _Checked(arrays, path, "array")


class _Checked(dict):  # type: ignore[type-arg]
    """A dict whose missing keys raise StoreError naming the file (still a KeyError)."""

    def __init__(self, data: Mapping[str, Any], path: Path, what: str) -> None:
        super().__init__(data)
        self._path, self._what = path, what

    def __missing__(self, key: str) -> Any:
        raise MissingKeyError(f"{self._path}: missing {self._what} {key!r}")


class MissingKeyError(StoreError, KeyError):
    """A stored file lacks an array or metadata key its loader needs."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


T = TypeVar("T")


def load_checked(load: Callable[[Path], T], path: str | Path, what: str) -> T:
    """``load(path)`` with any loading failure as one StoreError naming the file.

    For loaders (``Policy.load``, ``Dataset.load``, ...) that build objects from the arrays:
    wrong shapes, types or values surface as ValueError/TypeError/... from numpy or the
    constructor; the CLI must show them as a bad input file, not a traceback.
    """
    p = Path(path)
    try:
        return load(p)
    except StoreError:
        raise
    except (KeyError, ValueError, TypeError, AttributeError, IndexError, EOFError, OSError,
            zipfile.BadZipFile, zlib.error, np.linalg.LinAlgError) as exc:
        msg = " ".join(str(exc).split()) or type(exc).__name__
        raise StoreError(f"{p}: not a valid {what} file ({type(exc).__name__}: {msg})") from exc
