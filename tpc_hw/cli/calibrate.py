"""``tpc-hw calibrate``: skin-model, skin-baseline, touchpads, xsens.

* ``skin-model REC.jsonl --out MODEL.npz``: channel mask, (h, a_w, a_v) grid search with k-fold
  cross validation (seed 003 §3.2), final SOM classifier trained and saved.
* ``skin-baseline --out FILE.npz``: untouched level, noise, stuck taxels of the rig's skin.
* ``touchpads``: k_v, k_w of M from guided full-length swipes (sim teacher on a sim rig).
* ``xsens --out FILE.npz``: N-pose sensor-to-segment alignment of the arm IMUs.
"""

from __future__ import annotations

import argparse
import sys


def _skin_model(args: argparse.Namespace) -> int:
    try:
        return _skin_model_run(args)
    except ValueError as exc:  # unusable data (too few examples, nothing activated, ...)
        print(f"tpc-hw calibrate skin-model: error: {exc}", file=sys.stderr)
        return 1


def _skin_model_run(args: argparse.Namespace) -> int:
    from threadpoolctl import threadpool_limits

    from tpc_hw.calibration import skin_model as sm
    from tpc_hw.store import load_checked
    from tpc_hw.tactile.bias import BiasParams
    from tpc_hw.tactile.dataset import load_recording
    from tpc_hw.tactile.som import SomParams

    rec = load_checked(load_recording, args.recording, "skin recording")
    grid = sm.grid_from_args(args.h, args.a_w, args.a_v,
                             sm.COARSE_GRID if args.coarse else sm.SearchGrid())
    som = SomParams(args.map, args.map, n_epochs=args.epochs, seed=args.seed)
    print(f"calibrate skin-model: {len(rec.usable())} usable examples "
          f"({', '.join(f'{k}:{v}' for k, v in sorted(rec.counts().items()))}), "
          f"{len(grid.points())} grid points, {args.folds}-fold CV", flush=True)

    def progress(r: sm.CvResult, k: int, n: int) -> None:
        p = r.params
        print(f"  [{k:>3}/{n}] h={p.h:<3} a_w={p.a_w:<7g} a_v={p.a_v:<7g} "
              f"{100 * r.mean:6.2f} +- {100 * r.std:.2f} %", flush=True)

    with threadpool_limits(args.threads):
        res, mask = sm.search(rec, grid, som, args.folds, args.groups, args.mask_threshold,
                              args.seed, progress if args.verbose else None, args.select)
        print(sm.format_table(res))
        for line in sm.summary_lines(res):
            print(line)
        best = res.best
        bias = BiasParams(alpha=args.alpha, lam=args.lam, ell=args.ell)
        clf = sm.fit_final(rec, best.params, mask, som, bias, info={
            "cv_mean": best.mean, "cv_std": best.std, "cv_folds": args.folds,
            "cv_groups": args.groups, "cv_select": args.select,
            **({} if best.evaluation is None else {
                "cv_touch_acc": best.evaluation.touch_acc,
                "cv_touch_balanced": best.evaluation.touch_balanced,
                "cv_frame_acc": best.evaluation.frame_acc,
                "cv_frame_balanced": best.evaluation.frame_balanced}),
            "recording": str(args.recording),
            "n_frames": res.n_frames})
    clf.save(args.out)
    print(f"saved {args.out}: {clf.n_channels} of {clf.n_taxels} channels, "
          f"{som.rows}x{som.cols} SOM, bias alpha={bias.alpha} lambda={bias.lam} l={bias.ell}")
    if args.min_accuracy and best.mean < args.min_accuracy:
        print(f"calibrate skin-model: best accuracy {100 * best.mean:.1f} % is below "
              f"--min-accuracy {100 * args.min_accuracy:.1f} %", file=sys.stderr)
        return 3
    return 0


def _open_one(rig: str, protocol: str):  # noqa: ANN202
    from tpc_hw.control.rig_session import RigSession

    return RigSession.open(rig, only=[protocol])


def _skin_baseline(args: argparse.Namespace) -> int:
    from tpc_hw.calibration.skin_baseline import measure

    with _open_one(args.rig, "skin") as s:
        base = measure(s.require("skin"), args.duration)
    base.save(args.out)
    print(f"skin-baseline: {base.describe()}; saved to {args.out}")
    return 0


def _touchpads(args: argparse.Namespace) -> int:
    from tpc_hw.calibration import touchpads as tp

    with _open_one(args.rig, "touchpads") as s:
        pads = s.require("touchpads")
        if hasattr(pads, "swipe") and not args.human:
            prompt = tp.sim_prompt(pads, args.seed)
        else:
            def prompt(pad: int, k: int) -> None:
                print(f"swipe pad T{pad} along its full length ({k + 1}/{args.swipes})",
                      flush=True)
        gains = tp.calibrate(pads, prompt, args.swipes, args.full_m, args.full_rad)
    print(f"touchpads: {gains.describe()}")
    print(gains.toml(), end="")
    return 0


def _xsens(args: argparse.Namespace) -> int:
    from tpc_hw.calibration import xsens

    with _open_one(args.rig, "imu") as s:
        imu = s.require("imu")
        if hasattr(imu, "set_angles"):
            import numpy as np

            imu.set_angles(np.zeros(7))  # the sim teacher stands in the N-pose
        else:
            print("stand in the N-pose (arm hanging, palm to the thigh) and hold still...",
                  flush=True)
        cal = xsens.calibrate(imu, args.duration, args.side)
    cal.save(args.out)
    print(f"xsens: {cal.describe()}; saved to {args.out}")
    return 0


def _ft(args: argparse.Namespace) -> int:
    from tpc_hw.calibration import ft_offset
    from tpc_hw.control.rig_session import RigSession

    with RigSession.open(args.rig, only=["ft", "arm"]) as s:
        ft = s.require("ft", args.device)
        arms = s.by_protocol("arm")
        side = getattr(ft.config, "side", "right")
        arm = next((a for a in arms.values() if getattr(a.config, "side", "") == side), None)
        if hasattr(ft, "attach") and hasattr(arm, "true_q"):
            ft.attach(arm=arm)  # the sim sensor feels the sim arm's posture
        try:
            res = ft_offset.measure(ft, args.duration, arm=arm)
        except ft_offset.CalibrationError as exc:
            print(f"tpc-hw calibrate ft: error: {exc}", file=sys.stderr)
            return 1
    if args.out:
        res.save(args.out)
    print(f"ft: {res.describe()}" + (f"; saved to {args.out}" if args.out else ""))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="skin classifier, skin baseline, touchpad gains, xsens")
    cs = p.add_subparsers(dest="calibrate_command", metavar="WHAT", required=True)

    m = cs.add_parser("skin-model", help="mask, CV search of h/a_w/a_v, train + save the SOM")
    m.add_argument("recording", help="labelled recording from `tpc-hw label`")
    m.add_argument("--out", required=True, help="classifier file (.npz)")
    m.add_argument("--folds", type=int, default=10)
    m.add_argument("--groups", choices=("frame", "episode"), default="episode",
                   help="headline fold unit: whole examples (default: no touch in both "
                        "training and test) or frames (003); both are printed")
    m.add_argument("--select", choices=("accuracy", "balanced", "touch"), default="accuracy",
                   help="best point by accuracy (of the --groups folds), by balanced accuracy "
                        "over whole-touch folds, or, with --groups episode, by the share of "
                        "held-out examples recognised (majority of their frames)")
    m.add_argument("--coarse", action="store_true", help="a 2x2x2 grid (quick check)")
    m.add_argument("--h", default=None, help="comma list of drift windows (frames)")
    m.add_argument("--a-w", dest="a_w", default=None, help="comma list of a_w values")
    m.add_argument("--a-v", dest="a_v", default=None, help="comma list of a_v values")
    m.add_argument("--map", type=int, default=12, help="SOM side (nodes), default 12")
    m.add_argument("--epochs", type=int, default=10, help="batch SOM epochs")
    m.add_argument("--mask-threshold", type=float, default=10.0)
    m.add_argument("--alpha", type=float, default=0.3, help="bias: weight blending")
    m.add_argument("--lam", type=float, default=0.3, help="bias: trend strength lambda")
    m.add_argument("--ell", type=int, default=3, help="bias: delay l (frames)")
    m.add_argument("--threads", type=int, default=1, help="BLAS threads (default 1)")
    m.add_argument("--min-accuracy", type=float, default=0.0,
                   help="exit 3 if the best CV accuracy is below this (0..1)")
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("-v", "--verbose", action="store_true", help="print every grid point")
    m.set_defaults(func=_skin_model)

    b = cs.add_parser("skin-baseline", help="untouched level, noise, stuck taxels")
    b.add_argument("--rig", default="default")
    b.add_argument("--out", required=True)
    b.add_argument("--duration", type=float, default=2.0, help="seconds (nobody touches)")
    b.set_defaults(func=_skin_baseline)

    t = cs.add_parser("touchpads", help="k_v, k_w from guided swipes")
    t.add_argument("--rig", default="default")
    t.add_argument("--swipes", type=int, default=3, help="swipes per pad")
    t.add_argument("--full-m", type=float, default=0.02, help="translation of a full swipe (m)")
    t.add_argument("--full-rad", type=float, default=0.2, help="rotation of a full swipe (rad)")
    t.add_argument("--human", action="store_true", help="prompt a person even on a sim rig")
    t.add_argument("--seed", type=int, default=0)
    t.set_defaults(func=_touchpads)

    x = cs.add_parser("xsens", help="N-pose sensor-to-segment alignment")
    x.add_argument("--rig", default="default")
    x.add_argument("--out", required=True)
    x.add_argument("--duration", type=float, default=2.0)
    x.add_argument("--side", choices=("right", "left"), default="right")
    x.set_defaults(func=_xsens)

    f = cs.add_parser("ft", help="FT sensor offset, arm still and untouched")
    f.add_argument("--rig", default="default")
    f.add_argument("--device", default=None, help="FT device name (default: the first)")
    f.add_argument("--out", default=None, help="record of the offset (.npz)")
    f.add_argument("--duration", type=float, default=2.0, help="seconds")
    f.set_defaults(func=_ft)
