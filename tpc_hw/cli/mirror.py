"""``tpc-hw mirror``: a policy (and dataset) for the other arm, through the sagittal plane."""

from __future__ import annotations

import argparse


def _run(args: argparse.Namespace) -> int:
    from tpc_hw.policy import tpc
    from tpc_hw.policy.dataset import Dataset
    from tpc_hw.policy.tpc import Policy
    from tpc_hw.store import load_checked

    if not (args.policy or args.dataset):
        print("tpc-hw mirror: give --policy and/or --dataset", flush=True)
        return 2
    if args.policy:
        if not args.out:
            print("tpc-hw mirror: --policy needs --out", flush=True)
            return 2
        policy = load_checked(Policy.load, args.policy, "policy")
        mirrored = tpc.mirror_policy(policy, hand_frame=args.hand_frame)
        mirrored.save(args.out)
        print(f"wrote {args.out}: {mirrored.arm}-arm policy")
    if args.dataset:
        if not args.out_dataset:
            print("tpc-hw mirror: --dataset needs --out-dataset", flush=True)
            return 2
        dataset = load_checked(Dataset.load, args.dataset, "dataset")
        ds = tpc.mirror_dataset(dataset, hand_frame=args.hand_frame)
        ds.save(args.out_dataset)
        print(f"wrote {args.out_dataset}: {ds.arm}-arm dataset, {len(ds)} points")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("mirror", help="mirror a policy/dataset to the other arm")
    p.add_argument("--policy", default=None, help="policy file to mirror")
    p.add_argument("--out", default=None, help="mirrored policy file")
    p.add_argument("--dataset", default=None, help="dataset file to mirror")
    p.add_argument("--out-dataset", default=None, help="mirrored dataset file")
    p.add_argument(
        "--hand-frame",
        choices=("hand", "hand_dh", "none"),
        default="hand_dh",
        help="end-effector frame of the poses (default hand_dh: ArmModel records r_hand_dh_frame)",
    )
    p.set_defaults(func=_run)
