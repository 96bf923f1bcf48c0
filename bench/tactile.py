"""Benchmark: the ROBOSKIN classifier (our batch SOM) beside MiniSom, same data, same run.

    ./run bench tactile [--examples N] [--quick]

Data: a scripted labelling session (sim skin + sim teacher, ``tpc-hw label --scripted``), and
the synthetic 6000 x 280 tactile set of ``reference/gmm_som_anchors.md`` (so the figures can be
compared with its Table D). Measured, 1 BLAS thread (threadpoolctl), medians of repeats:

* SOM training: ours (Kohonen batch, GEMM BMUs, 10 epochs) vs MiniSom ``train_random``
  (online, 10 000 iterations) and MiniSom ``train_batch_offline`` (batch epochs, per-sample
  winners), same map size, with held-out accuracy (majority label per node);
* the 10-fold search over a small (h, a_w, a_v) grid, ours vs MiniSom, total seconds and the
  best accuracy each finds;
* accuracy of the classifier by folds of whole touches (headline) and over frames (003's
  protocol), with 003's features alone and with the touch's motion features;
* single-frame run-time classification (mask + features + SOM winner + prediction bias), against
  the 100 ms of a 10 Hz skin cycle and the 1 ms of a 1 kHz control loop, plus MiniSom's
  ``winner()`` for one sample.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time

import numpy as np
from threadpoolctl import threadpool_limits


def med_time(fn, repeats: int = 5, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def per_call(fn, n: int) -> float:
    fn()
    reps = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        reps.append((time.perf_counter() - t0) / n)
    return statistics.median(reps)


def make_tactile(n=6000, d=280, n_classes=9, seed=0):
    """The anchors' synthetic tactile set (band-shaped class prototypes, gain jitter, noise)."""
    rng = np.random.default_rng(seed)
    protos = np.zeros((n_classes, d))
    for c in range(n_classes - 1):
        centre = rng.integers(0, d)
        width = rng.integers(10, 40)
        idx = (centre + np.arange(-width, width)) % d
        protos[c, idx] = rng.uniform(0.3, 1.0, size=idx.size)
    y = rng.integers(0, n_classes, size=n)
    X = protos[y] * rng.uniform(0.6, 1.2, size=(n, 1)) + 0.05 * rng.standard_normal((n, d))
    return np.clip(X, 0.0, None), y


def minisom_labels(som, X, y, n_classes=9):
    bmu = som._distance_from_weights(X).argmin(1)  # one GEMM (MiniSom's private helper)
    counts = np.zeros((som._weights.shape[0] * som._weights.shape[1], n_classes))
    np.add.at(counts, (bmu, y), 1)
    lab = np.where(counts.sum(1) > 0, counts.argmax(1), np.bincount(y).argmax())
    return lab


def minisom_acc(som, Xtr, ytr, Xte, yte):
    lab = minisom_labels(som, Xtr, ytr)
    return float((lab[som._distance_from_weights(Xte).argmin(1)] == yte).mean())


def touch_level(clf, seed: int, reps: int = 4) -> None:
    """Fresh touches (new teacher draws) on the calibrated skin: majority executed label."""
    from tpc_hw.clock import SimClock
    from tpc_hw.sim_backends.skin import SimSkin, SimSkinConfig
    from tpc_hw.sim_backends.skin_teacher import SkinTeacher

    clock = SimClock()
    skin = SimSkin(SimSkinConfig(rate_hz=10.0), clock=clock, seed=seed).open()
    teacher = SkinTeacher(skin, seed=1234)
    online = clf.online()
    conf = np.zeros((8, 9), dtype=int)
    for _ in range(reps):
        for c in range(8):
            for _ in range(10):
                clock.advance_s(0.1)
                f = skin.read()
                online.step(f.raw, f.valid)
            teacher.perform(c)
            got = []
            for _ in range(30):
                clock.advance_s(0.1)
                f = skin.read()
                _, ex = online.step(f.raw, f.valid)
                if ex is not None and ex != 8:
                    got.append(ex)
            conf[c, np.bincount(got, minlength=9).argmax() if got else 8] += 1
    acc = np.trace(conf[:, :8]) / conf.sum()
    per = " ".join(f"{conf[c, c]}/{conf[c].sum()}" for c in range(8))
    print(f"\nfresh touches on the calibrated skin ({conf.sum()}; majority of executed labels): "
          f"{100 * acc:.0f} % right; per class (fwd back up down in out roll_out roll_in): {per}")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--examples", type=int, default=12, help="examples per class in the session")
    ap.add_argument("--quick", action="store_true", help="fewer repeats, 2 grid points")
    args = ap.parse_args()

    from minisom import MiniSom
    from sklearn.model_selection import StratifiedKFold

    from tpc_hw.calibration.label_tool import run_scripted
    from tpc_hw.calibration.skin_model import SearchGrid, search, training_data
    from tpc_hw.tactile.classifier import channel_mask, episode_features, train
    from tpc_hw.tactile.dataset import load_recording
    from tpc_hw.tactile.evaluation import evaluate_by_touch
    from tpc_hw.tactile.features import FeatureParams
    from tpc_hw.tactile.som import BatchSOM, SomParams

    rep = 3 if args.quick else 5
    side = 12
    print(f"# python {sys.version.split()[0]}, numpy {np.__version__}, cpus {os.cpu_count()}, "
          f"load {os.getloadavg()[0]:.2f}; 1 BLAS thread; medians")
    with tempfile.TemporaryDirectory() as tmp, threadpool_limits(1):
        path = os.path.join(tmp, "session.jsonl")
        t0 = time.perf_counter()
        summary = run_scripted(path, examples=args.examples, seed=7)
        t_label = time.perf_counter() - t0
        rec = load_recording(path)
        raws, labels, _ = training_data(rec)
        mask = channel_mask(np.concatenate(raws))
        fp = FeatureParams(5, 0.0, 1.0)
        F = np.concatenate(episode_features(raws, mask, fp))
        y = np.concatenate(labels)
        print(f"scripted labelling session: {summary.describe()}; {len(y)} frames, "
              f"{int(mask.sum())} channels kept; {t_label:.1f} s wall (sim clock)")

        datasets = {"sim session": (F, y), "anchor synthetic 6000x280": make_tactile()}
        for name, (X, yy) in datasets.items():
            tr, te = next(StratifiedKFold(10, shuffle=True, random_state=0).split(X, yy))
            ours = med_time(lambda X=X, tr=tr: BatchSOM(SomParams(side, side)).fit(X[tr]), rep)
            m = BatchSOM(SomParams(side, side)).fit(X[tr])
            m.label_nodes(X[tr], yy[tr], 9)
            acc_ours = float((m.predict(X[te]) == yy[te]).mean())

            def mini_online(X=X, tr=tr):
                s = MiniSom(side, side, X.shape[1], sigma=1.5, learning_rate=0.5, random_seed=0)
                s.random_weights_init(X[tr])
                s.train_random(X[tr], 10000)
                return s

            def mini_offline(X=X, tr=tr):
                s = MiniSom(side, side, X.shape[1], sigma=1.5, learning_rate=0.5, random_seed=0)
                s.random_weights_init(X[tr])
                s.train_batch_offline(X[tr], 5)
                return s

            t_on = med_time(mini_online, rep)
            t_off = med_time(mini_offline, 1, warmup=0)
            acc_on = minisom_acc(mini_online(), X[tr], yy[tr], X[te], yy[te])
            acc_off = minisom_acc(mini_offline(), X[tr], yy[tr], X[te], yy[te])
            print(f"\nSOM {side}x{side} training on {name} ({len(tr)} x {X.shape[1]}):")
            row = "  {:<30}{:8.1f} ms   fold-0 acc {:.3f}"
            print(row.format("ours batch, 10 epochs", ours * 1e3, acc_ours))
            print(row.format("MiniSom train_random 10k", t_on * 1e3, acc_on)
                  + f"   ({t_on / ours:.1f}x ours)")
            print(row.format("MiniSom train_batch_offline 5", t_off * 1e3, acc_off)
                  + f"   ({t_off / ours:.1f}x ours)")

        grid = (SearchGrid(h=(5,), a_w=(0.0,), a_v=(0.0001, 1.0)) if args.quick
                else SearchGrid(h=(5, 10), a_w=(0.0, 0.3), a_v=(0.3, 1.0)))
        t0 = time.perf_counter()
        res, _ = search(rec, grid, SomParams(side, side), 10, groups="frame", use_layout=False)
        t_ours = time.perf_counter() - t0
        t0 = time.perf_counter()
        best_mini = 0.0
        for p in grid.points():
            Fp = np.concatenate(episode_features(raws, mask, p))
            accs = []
            for tr, te in StratifiedKFold(10, shuffle=True, random_state=0).split(Fp, y):
                s = MiniSom(side, side, Fp.shape[1], sigma=1.5, learning_rate=0.5,
                            random_seed=0)
                s.random_weights_init(Fp[tr])
                s.train_random(Fp[tr], 10000)
                accs.append(minisom_acc(s, Fp[tr], y[tr], Fp[te], y[te]))
            best_mini = max(best_mini, float(np.mean(accs)))
        t_mini = time.perf_counter() - t0
        n = len(grid.points())
        print(f"\n10-fold search, {n} grid points, sim session ({len(y)} frames):")
        print(f"  ours    {t_ours:7.1f} s  ({t_ours / n:.2f} s per point)  best "
              f"{100 * res.best.mean:.1f} +- {100 * res.best.std:.1f} % at "
              f"h={res.best.params.h} a_w={res.best.params.a_w} a_v={res.best.params.a_v}")
        print(f"  MiniSom {t_mini:7.1f} s  ({t_mini / n:.2f} s per point)  best "
              f"{100 * best_mini:.1f} %   ({t_mini / t_ours:.1f}x ours)")
        print(f"\nclassifier accuracy at h=5 a_w=0 a_v=1, {side}x{side} SOM, 10-fold:")
        for name, lay in (("003 features", None), ("003 + motion features", rec.layout)):
            ev = evaluate_by_touch(raws, labels, fp, som=SomParams(side, side), layout=lay,
                                   mask=mask)
            print(f"  {name}:")
            for line in ev.lines():
                print(f"    {line}")
        clf = train(raws, labels, fp, SomParams(side, side), layout=rec.layout)
        touch_level(clf, seed=7)
        e = rec.usable()[0]
        online = clf.online()
        frames = [(r, v) for r, v in zip(e.raw, e.valid, strict=True)]
        k = [0]

        def step():
            r, v = frames[k[0] % len(frames)]
            k[0] += 1
            online.step(r, v)

        t_step = per_call(step, 2000)
        s = MiniSom(side, side, F.shape[1], sigma=1.5, learning_rate=0.5, random_seed=0)
        s.random_weights_init(F)
        s.train_random(F, 2000)
        x0 = F[0]
        t_win = per_call(lambda: s.winner(x0), 2000)
        x1 = clf.recording_features(e.clean_raw())[0]  # with the motion features
        t_ours_win = per_call(lambda: clf.som.winner(x1), 5000)
        print(f"\nsingle-frame classification ({clf.n_channels} channels + "
              f"{clf.n_features - clf.n_channels} motion features, {side}x{side} SOM):")
        print(f"  full step (mask+features+SOM+bias) {t_step * 1e6:7.1f} us = "
              f"{t_step / 0.1 * 100:.3f} % of a 10 Hz skin cycle ({0.1 / t_step:.0f}x margin), "
              f"{t_step / 1e-3 * 100:.1f} % of a 1 kHz loop period")
        print(f"  SOM winner only: ours {t_ours_win * 1e6:6.1f} us, MiniSom winner() "
              f"{t_win * 1e6:6.1f} us ({t_win / t_ours_win:.1f}x ours)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
