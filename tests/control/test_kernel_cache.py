"""A cached kernel that calls another module's kernel is recompiled when that module changed.

numba's cache keys a kernel on its own source file only; :func:`check_fresh` (run by the loop's
warm-ups) compares the compiled kernel with its Python function and recompiles a stale copy.
The stale case is built for real: two modules in a temporary directory, the caller cached by
one process, the callee edited, the caller loaded from the cache by the next process.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np

from tpc_hw.control import predict_kernel
from tpc_hw.control.kernel_cache import check_fresh

INNER = """
from numba import njit


@njit(cache=True)
def inner(x):
    return x * {factor}
"""

OUTER = """
from numba import njit

from inner import inner


@njit(cache=True)
def outer(x, out):
    out[0] = inner(x)
    return 1
"""

RUN = """
import sys
import numpy as np
sys.path.insert(0, sys.argv[1])
from outer import outer
from tpc_hw.control.kernel_cache import check_fresh
out = np.zeros(1)
outer(1.5, out)
before = out[0]
recompiled = check_fresh(outer, lambda: (1.5, np.zeros(1)))
outer(1.5, out)
print(before, recompiled, out[0])
"""


def _run(tmp: Path) -> tuple[float, bool, float]:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp / "cache"))
    res = subprocess.run([sys.executable, "-c", RUN, str(tmp)], capture_output=True, text=True,
                         timeout=300, env=env, check=True)
    before, recompiled, after = res.stdout.split()
    return float(before), recompiled == "True", float(after)


def test_a_stale_cached_caller_is_recompiled(tmp_path: Path) -> None:
    (tmp_path / "outer.py").write_text(textwrap.dedent(OUTER))
    inner = tmp_path / "inner.py"
    inner.write_text(INNER.format(factor="2.0"))
    assert _run(tmp_path) == (3.0, False, 3.0)  # compiled and cached, fresh
    inner.write_text(INNER.format(factor="4.0"))
    st = inner.stat()
    os.utime(inner, (st.st_atime + 10, st.st_mtime + 10))  # newer than any cache
    before, recompiled, after = _run(tmp_path)
    # numba's own cache keeps the old callee in the cached caller (the reason for the guard)
    assert before == 3.0
    assert recompiled
    assert after == 6.0
    assert _run(tmp_path) == (6.0, False, 6.0)  # the rewritten cache is today's


def test_check_fresh_compares_outputs_and_return_value() -> None:
    # a fresh kernel agrees with its Python function: nothing recompiled
    args = predict_kernel._check_case()
    assert check_fresh(predict_kernel.predict_kernel, predict_kernel._check_case) is False
    # the fixed case runs the branch that calls mapping_kernel.gemm_nt (relative policy, with
    # delta_lambda) and writes a target
    assert args[3] is True and args[6] is True
    target = args[-1]
    assert predict_kernel.predict_kernel(*args) == predict_kernel.OK
    assert np.all(np.isfinite(target))
    assert predict_kernel.check_predict_kernel() is False
