"""``tpc-hw label``: record labelled skin touches for the classifier (seed 003 §3.1).

Interactive (default): keys from the terminal (cbreak mode; works over SSH), the teacher touches
the robot's forearm skin when prompted. ``--sim-teacher`` lets the simulated teacher touch a
``sim.skin`` instead (keys still from the terminal). ``--scripted`` runs without a terminal:
sim teacher, keys from ``--keys`` (each answers one question; then every example is kept), on
the rig's clock (the default rig is simulated: as fast as the computation allows).
"""

from __future__ import annotations

import argparse
import sys


def _classes(text: str | None) -> tuple[int, ...]:
    from tpc_hw.tactile.classifier import class_index

    if not text:
        return tuple(range(8))
    out = tuple(class_index(x) for x in text.split(",") if x.strip())
    if any(c == 8 for c in out):
        raise ValueError("'null' is not a class to record (it is the absence of touch)")
    return out


def _run(args: argparse.Namespace) -> int:
    try:
        classes = _classes(args.classes)
    except ValueError as exc:
        print(f"tpc-hw label: error: {exc}", file=sys.stderr)
        return 2
    return _label(args, classes)


def _label(args: argparse.Namespace, classes: tuple[int, ...]) -> int:
    from tpc_hw.calibration.label_tool import (
        LabelConfig,
        Labeller,
        Screen,
        ScriptedKeys,
        TerminalKeys,
    )
    from tpc_hw.control.rig_session import RigSession
    from tpc_hw.errors import ConfigError
    from tpc_hw.tactile.classifier import CLASS_NAMES
    from tpc_hw.tactile.dataset import RecordingWriter

    config = LabelConfig(classes=classes, examples=args.examples,
                         contact_threshold=args.threshold, review=not args.no_review)
    only = ["skin"] if args.no_move else ["skin", "arm"]
    with RigSession.open(args.rig, only=only) as session:
        skins = session.by_protocol("skin")
        if args.skin:
            if args.skin not in skins:
                raise ConfigError(f"no skin device {args.skin!r} in the rig "
                                  f"(skins: {', '.join(skins) or 'none'})", key="devices")
            skin = skins[args.skin]
        elif skins:
            skin = next(iter(skins.values()))
        else:
            raise ConfigError("the rig has no skin device", key="devices")
        teacher = None
        if args.scripted or args.sim_teacher:
            if not hasattr(skin, "press"):
                raise ConfigError("the sim teacher needs a simulated skin (backend sim.skin)")
            from tpc_hw.sim_backends.skin_teacher import SkinTeacher

            teacher = SkinTeacher(skin, seed=args.seed, side=args.side)
        mover = None
        arm = None
        if not args.no_move:
            arms = session.by_protocol("arm")
            arm = next((a for n, a in arms.items() if args.side in n), None) or next(
                iter(arms.values()), None)
            if arm is not None:
                from tpc_hw.calibration.arm_demo import ArmMover
                from tpc_hw.robot.models import arm_model_for

                arm.activate()
                mover = ArmMover(arm, arm_model_for(arm))
        ansi = sys.stdout.isatty() and not args.plain
        screen = Screen(sys.stdout, ansi)
        info = {"rig": str(args.rig), "teacher": "sim" if teacher else "human",
                "seed": args.seed, "rate_hz": args.rate}
        try:
            with RecordingWriter(args.out, len(skin.taxel_ids), CLASS_NAMES, info,
                                 layout=getattr(skin, "layout", None)) as writer:
                if args.scripted:
                    keys = ScriptedKeys(list(args.keys or ""))
                    summary = Labeller(skin, writer, keys, screen, config, teacher=teacher,
                                       mover=mover, rate_hz=args.rate).run()
                else:
                    with TerminalKeys() as keys:
                        summary = Labeller(skin, writer, keys, screen, config, teacher=teacher,
                                           mover=mover, rate_hz=args.rate).run()
        finally:
            if arm is not None:
                arm.stop()
                arm.deactivate()
    if ansi:
        sys.stdout.write("\x1b[J")
    print(f"label: {summary.describe()}; saved to {args.out}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("label", help="record labelled skin touches (interactive teacher tool)")
    p.add_argument("--out", required=True, help="recording file (appended to if it exists)")
    p.add_argument("--rig", default="default", help="rig TOML file (default: embedded sim rig)")
    p.add_argument("--skin", default="", help="skin device name (default: the rig's first)")
    p.add_argument("--side", default="right", choices=("right", "left"))
    p.add_argument("--classes", default="", help="comma list, e.g. forward,back (default: all 8)")
    p.add_argument("--examples", type=int, default=5, help="examples per class (default 5)")
    p.add_argument("--rate", type=float, default=10.0, help="skin frames per second (003: 10)")
    p.add_argument("--threshold", type=float, default=12.0,
                   help="contact: activation above baseline, raw counts (default 12)")
    p.add_argument("--no-move", action="store_true", help="do not move the robot before prompts")
    p.add_argument("--no-review", action="store_true", help="keep every example without asking")
    p.add_argument("--sim-teacher", action="store_true", help="the sim teacher touches (sim.skin)")
    p.add_argument("--scripted", action="store_true",
                   help="no terminal: sim teacher, keys from --keys")
    p.add_argument("--keys", default="", help="scripted answers, e.g. 'r\\n\\nq'")
    p.add_argument("--seed", type=int, default=0, help="sim teacher seed")
    p.add_argument("--plain", action="store_true", help="plain log output, no ANSI")
    p.set_defaults(func=_run)
