#!/usr/bin/env python3
"""Benchmark of the TPC policy core against scikit-learn and gmr, measured in the same run.

Data: 5 demonstrations x 200 points of [tau, x, y, z, qw, qx, qy, qz] (N = 1000, D = 8).
All figures are medians (per-call latencies: median over repeats of the mean over inner calls),
with one BLAS/OpenMP thread (set before numpy loads; ``--threads N`` to change). Targets
(issue 3): EM fit at K = 5 <= 10 ms; BIC sweep K = 1..10 no slower than scikit-learn's
unweighted sweep; one GMR step (mean + 7x7 covariance) <= 15 us and >= 30x faster than gmr's;
GMR over 200 steps <= 0.2 ms.

Usage: ``./run bench policy [--quick] [--threads N]``. Needs the bench extra (scikit-learn, gmr).
"""

from __future__ import annotations

import argparse
import os
import sys

_ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
_ap.add_argument("--quick", action="store_true", help="fewer repeats (a rough look, ~10 s)")
_ap.add_argument("--threads", type=int, default=1, help="BLAS/OpenMP threads (default 1)")
ARGS = _ap.parse_args()
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = str(ARGS.threads)

import platform  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from tpc_hw.policy.dataset import Dataset  # noqa: E402
from tpc_hw.policy.gmm import GMM, fit_gmm, gmm_bic, select_by_bic  # noqa: E402
from tpc_hw.policy.gmr import gmr, gmr_batch  # noqa: E402
from tpc_hw.policy.tpc import Execution, delta_lambda, derive, refine  # noqa: E402

try:
    import gmr as gmr_lib
    from sklearn.mixture import GaussianMixture
except ImportError as exc:  # pragma: no cover
    sys.exit(f"bench policy needs the bench extra (scikit-learn, gmr): {exc}")

warnings.filterwarnings("ignore")
REP = 3 if ARGS.quick else 1


class Tm(float):
    """A median wall time (s); ``.cpu`` is the median process CPU time of the same calls.

    On a shared 2-core machine the CPU time shows what the code costs when other jobs steal
    the cores (the wall time then inflates, for us and the baselines alike).
    """

    cpu: float


def _tm(walls: list[float], cpus: list[float]) -> Tm:
    t = Tm(np.median(walls))
    t.cpu = float(np.median(cpus))
    return t


def med_time(fn, repeats: int = 15) -> Tm:
    """Median wall (and CPU) time of fn() in seconds after one warm-up call."""
    fn()
    ts, cs = [], []
    for _ in range(max(3, repeats // REP)):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    return _tm(ts, cs)


def per_call(fn, n_inner: int = 2000, repeats: int = 7) -> Tm:
    """Median over repeats of the mean per-call wall (and CPU) time (s) over n_inner calls."""
    n_inner = max(10, n_inner // REP)
    for _ in range(min(n_inner, 200)):
        fn()
    ts, cs = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        for _ in range(n_inner):
            fn()
        ts.append((time.perf_counter() - t0) / n_inner)
        cs.append((time.process_time() - c0) / n_inner)
    return _tm(ts, cs)


def make_demos(n_demos: int = 5, n_samples: int = 200, seed: int = 0) -> list[np.ndarray]:
    """Reaching-like demonstrations, tau in [0, 1] s (as in reference/gmm_som_anchors.md)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n_samples)
    demos = []
    for _ in range(n_demos):
        a = 1.0 + 0.1 * rng.standard_normal(3)
        ph = 0.2 * rng.standard_normal(3)
        pos = np.stack([0.40 + 0.20 * a[0] * np.sin(2 * np.pi * t + ph[0]),
                        0.10 * a[1] * np.cos(2 * np.pi * t + ph[1]),
                        0.30 + 0.15 * a[2] * t ** 2 + 0.02 * np.sin(4 * np.pi * t + ph[2])], axis=1)
        pos += 0.003 * rng.standard_normal(pos.shape)
        rv = np.stack([0.5 * np.sin(np.pi * t + ph[0]), 0.3 * a[1] * t,
                       0.2 * np.cos(np.pi * t + ph[2])], axis=1)
        rv += 0.01 * rng.standard_normal((n_samples, 3))
        q = Rotation.from_rotvec(rv).as_quat(scalar_first=True)
        demos.append(np.hstack([t[:, None], pos, q]))
    return demos


ROWS: list[tuple[str, str, str, str]] = []
SCALE = {"ms": 1e3, "us": 1e6}


def row(name: str, ours: Tm, base: Tm | None, unit: str, target: str,
        limit: float | None = None, min_ratio: float = 0.0, vs_base: bool = False) -> None:
    """One table row: wall medians (CPU medians in brackets) and the ratio base / ours.

    The verdict compares the wall median with ``limit`` (s), the ratio with ``min_ratio``, or
    (``vs_base``) ours with the baseline; the CPU verdict in brackets does the same on CPU time.
    """
    k = SCALE[unit]

    def fig(t: Tm | None) -> str:
        return f"{t * k:9.4g} ({t.cpu * k:8.4g}) {unit}" if t is not None else " " * 23

    def ok(o: float, b: float | None) -> bool:
        good = True
        if limit is not None:
            good &= o <= limit
        if b is not None and min_ratio:
            good &= b / o >= min_ratio
        if b is not None and vs_base:
            good &= o <= b
        return good

    ratio = f"{base / ours:7.1f}x ({base.cpu / ours.cpu:6.1f}x)" if base else " " * 18
    verdict = ""
    if limit is not None or min_ratio or vs_base:
        verdict = (f"{'MET' if ok(ours, base) else 'MISS'} "
                   f"(cpu {'MET' if ok(ours.cpu, base.cpu if base else None) else 'MISS'})")
    ROWS.append((name, f"{fig(ours)} | {fig(base)} | {ratio}", target, verdict))


def sk_sweep(X: np.ndarray) -> tuple[float, int]:
    best = None
    for K in range(1, 11):
        b = GaussianMixture(K, covariance_type="full", random_state=0).fit(X).bic(X)
        best = (b, K) if best is None or b < best[0] else best
    return best


def main() -> None:
    ds = Dataset.from_demonstrations(make_demos(), n_points=200)
    X, w = ds.points, ds.weights
    print(f"tpc-hw policy bench: N={len(X)} D={X.shape[1]}  python {platform.python_version()} "
          f"numpy {np.__version__}  threads={ARGS.threads}  load {os.getloadavg()[0]:.2f}")

    # ------------------------------------------------------------ EM fit, K = 5
    g5 = fit_gmm(X, w, 5)
    sk5 = GaussianMixture(5, covariance_type="full", random_state=0).fit(X)
    t_ours5 = med_time(lambda: fit_gmm(X, w, 5), 21)
    t_sk5 = med_time(lambda: GaussianMixture(5, covariance_type="full", random_state=0).fit(X), 21)
    t_gmr5 = med_time(lambda: gmr_lib.GMM(5, random_state=0).from_samples(X), 3)
    row("EM fit K=5 (vs sklearn, unweighted)", t_ours5, t_sk5, "ms", "<= 10 ms", limit=10e-3)
    row("EM fit K=5 (vs gmr from_samples)", t_ours5, t_gmr5, "ms", "")
    per_iter = Tm(t_ours5 / (g5.n_iter + 1))
    per_iter.cpu = t_ours5.cpu / (g5.n_iter + 1)
    row("  per EM iteration", per_iter, None, "ms", "")
    ll_ours, ll_sk = g5.score(X), sk5.score(X)

    # ------------------------------------------------------------ BIC sweep K = 1..10
    best = select_by_bic(X, w, range(1, 11))
    sk_best = sk_sweep(X)
    t_sweep = med_time(lambda: select_by_bic(X, w, range(1, 11)), 7)
    t_sk_sweep = med_time(lambda: sk_sweep(X), 7)
    row("BIC sweep K=1..10 (vs sklearn)", t_sweep, t_sk_sweep, "ms", "<= sklearn",
        vs_base=True)

    # ------------------------------------------------------------ GMR
    pol = derive(ds, k_range=[5])
    gg = gmr_lib.GMM(5, priors=pol.gmm.priors, means=pol.gmm.means,
                     covariances=pol.gmm.covariances)
    taus = np.linspace(0.0, 1.0, 200)
    mvn = gg.condition([0], [0.37]).to_mvn()
    m1, c1 = gmr(pol.gmm, 0.37)
    ref_mean = mvn.mean.copy()
    ref_mean[3:] /= np.linalg.norm(ref_mean[3:])
    agree = (float(np.abs(m1 - ref_mean).max()), float(np.abs(c1 - mvn.covariance).max()))
    t_step = per_call(lambda: pol.predict(0.37), 20000)
    t_step_fn = per_call(lambda: gmr(pol.gmm, 0.37), 20000)
    t_gmr_step = per_call(lambda: gg.condition([0], [0.37]).to_mvn(), 500)
    t_gmr_mean = per_call(lambda: gg.predict(np.array([0]), np.array([[0.37]])), 1000)
    row("GMR step mean+cov, Policy.predict (vs gmr condition().to_mvn())", t_step, t_gmr_step,
        "us", "<= 15 us, >= 30x", limit=15e-6, min_ratio=30.0)
    row("GMR step mean+cov, gmr.gmr() (vs gmr predict, mean only)", t_step_fn, t_gmr_mean,
        "us", "")
    t_batch = med_time(lambda: gmr_batch(pol.gmm, taus), 201)
    t_gmr_batch_loop = med_time(lambda: [gg.condition([0], [t]).to_mvn() for t in taus], 3)
    t_gmr_batch_mean = med_time(lambda: gg.predict(np.array([0]), taus[:, None]), 21)
    row("GMR batch 200 mean+cov (vs gmr loop of condition)", t_batch, t_gmr_batch_loop, "ms",
        "<= 0.2 ms", limit=0.2e-3)
    row("GMR batch 200 mean+cov (vs gmr batch, means only)", t_batch, t_gmr_batch_mean, "ms", "")

    # ------------------------------------------------------------ loop and adaptation costs
    mu, S = pol.predict(0.5)
    z = mu + np.r_[0.02, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    t_dl = per_call(lambda: delta_lambda(mu, S, z), 20000)
    row("delta_lambda (7-D, one step)", t_dl, None, "us", "")
    mb, _ = pol.predict_batch(taus)
    deltas = np.zeros((200, 7))
    deltas[120:, 0] = 0.02
    ex = Execution(taus, mb + deltas, deltas, deltas[:, 0] > 0, followed_mean=False)
    t_refine = med_time(lambda: refine(pol, ds, ex), 5)
    row("refine() = weights + BIC sweep K=1..10 on N=1200", t_refine, None, "ms", "")

    w_name = max(len(r[0]) for r in ROWS)
    print(f"\n{'measure':{w_name}s} | {'ours: wall (cpu) median':>23s} | "
          f"{'baseline: wall (cpu)':>23s} | {'ratio wall (cpu)':>18s} | target: verdict")
    for name, figs, target, verdict in ROWS:
        print(f"{name:{w_name}s} | {figs} | {target} {verdict}")
    print(f"\nquality: mean log-likelihood at K=5 ours {ll_ours:.4f} (time init, {g5.n_iter} "
          f"iterations, converged={g5.converged}) vs sklearn {ll_sk:.4f} (k-means init, "
          f"{sk5.n_iter_} iterations)")
    print(f"BIC choice: ours K={best.n_components} (BIC {gmm_bic(best):.1f}), sklearn "
          f"K={sk_best[1]} (BIC {sk_best[0]:.1f})")
    print(f"GMR agreement with gmr: max |d mean| {agree[0]:.2g}, max |d cov| {agree[1]:.2g}")
    print(f"load at end {os.getloadavg()[0]:.2f} (2-core machine: figures above ~1.5 are "
          "inflated by other jobs)")
    assert isinstance(best, GMM)


if __name__ == "__main__":
    main()
