"""The one timing rule of the decoders' linearity tests (issue 11: every stream decoder is
linear in its input).

The bound is relative and measured in the same test: decoding 4x the input must take less than
:data:`RATIO_BOUND` times what 1x takes (linear: about 4x; quadratic: about 16x). Time is the
CPU time of this process, best of three, with the garbage collector off, so load from other
processes on a noisy 2-core machine does not decide the verdict.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable

RATIO_BOUND = 8.0
"""For 4x the input; linear gives about 4, quadratic about 16."""


def best_cpu_s(fn: Callable[[], object], repeat: int = 3) -> float:
    """The least process CPU time of ``repeat`` calls of ``fn``, GC off."""
    best = float("inf")
    gc.collect()
    gc.disable()
    try:
        for _ in range(repeat):
            t = time.process_time()
            fn()
            best = min(best, time.process_time() - t)
    finally:
        gc.enable()
    return best


def assert_linear(small: Callable[[], object], big: Callable[[], object]) -> None:
    """``big`` decodes 4x the input of ``small``: it must cost less than RATIO_BOUND times."""
    t_small = best_cpu_s(small)
    t_big = best_cpu_s(big)
    assert t_small > 0
    assert t_big < RATIO_BOUND * t_small, (
        f"4x the input took {t_big / t_small:.1f}x the time ({t_big:.3f} s vs {t_small:.3f} s)"
    )
