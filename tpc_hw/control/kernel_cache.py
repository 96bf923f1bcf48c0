"""A guard for numba's on-disk cache of kernels that call kernels of other modules.

numba's cache (``cache=True``) keys a compiled function on the source file of that function
only (its modification time and size). A cached kernel that calls a compiled function of
*another* module carries its own copy of that callee's code, so after the callee's file
changes the cached caller keeps running the old callee (seen in session 4: wrong increments
until the cache was cleared). numba offers no option to make the index depend on the callees.

:func:`check_fresh` runs a kernel on a fixed input twice: compiled (possibly from the cache)
and as its Python function (``py_func``), which calls today's callees (each compiled from its
own, up-to-date cache). The arithmetic is the same IEEE double operations in the same order
(no fast-math), so the two agree to rounding; if they do not, the cached copy is stale and
the kernel is recompiled (``Dispatcher.recompile``, which also rewrites the cache) and checked
again. Run it where a kernel is warmed up, never inside a control cycle (the Python run of a
kernel takes milliseconds).

Hand-written: numba has no public hook for this (its cache locator and index are internal).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

RTOL = 1e-12
"""Relative agreement required between the compiled and the Python run (rounding only)."""


def _copy(args: Sequence[Any]) -> list[Any]:
    return [a.copy() if isinstance(a, np.ndarray) else a for a in args]


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray):
        a = np.asarray(a, dtype=float)
        b = np.asarray(b, dtype=float)
        if a.shape != b.shape:
            return False
        same = (a == b) | np.isnan(a) & np.isnan(b)  # equal infinities and NaNs agree too
        finite = np.isfinite(a)
        scale = max(1.0, float(np.max(np.abs(a[finite]), initial=0.0)))
        with np.errstate(invalid="ignore"):
            return bool(np.all(same | (np.abs(a - b) <= RTOL * scale)))
    if isinstance(a, float) or isinstance(b, float):
        return abs(float(a) - float(b)) <= RTOL * max(1.0, abs(float(a)))
    return bool(a == b)


def _agrees(kernel: Any, args: Sequence[Any]) -> bool:
    compiled = _copy(args)
    python = _copy(args)
    r_c = kernel(*compiled)
    r_p = kernel.py_func(*python)
    if not _same(r_c, r_p):
        return False
    return all(_same(c, p) for c, p in zip(compiled, python, strict=True))


def check_fresh(kernel: Any, make_args: Callable[[], Sequence[Any]]) -> bool:
    """Make sure the compiled ``kernel`` (a numba dispatcher) runs today's callees.

    ``make_args()``: a fixed input (arrays are copied for each run; every array argument, the
    outputs included, and the return value are compared). Returns whether a stale copy was
    recompiled; RuntimeError if the compiled kernel still disagrees with its Python function.
    """
    args = make_args()
    if _agrees(kernel, args):
        return False
    kernel.recompile()  # a stale cache: compile afresh (and rewrite the cache)
    if _agrees(kernel, make_args()):
        return True
    name = getattr(kernel, "__name__", repr(kernel))
    raise RuntimeError(f"{name}: the compiled kernel disagrees with its Python function even "
                       "after recompiling")
