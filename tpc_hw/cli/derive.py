"""``tpc-hw derive``: policyDerivation(D), a policy file from a dataset file."""

from __future__ import annotations

import argparse


def _run(args: argparse.Namespace) -> int:
    from tpc_hw.policy import tpc
    from tpc_hw.policy.dataset import Dataset
    from tpc_hw.store import load_checked

    ds = load_checked(Dataset.load, args.dataset, "dataset")
    policy = tpc.derive(ds, k_range=range(1, args.k_max + 1), seed=args.seed)
    policy.save(args.out)
    print(
        f"wrote {args.out}: K = {policy.n_components} components (BIC), "
        f"duration {policy.duration_s:.2f} s, {ds.n_executions} executions, {len(ds)} points"
    )
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("derive", help="derive a policy (weighted EM + BIC) from a dataset file")
    p.add_argument("dataset", help="dataset file (.npz, from teach or execute)")
    p.add_argument("--out", required=True, help="policy file to write (.npz)")
    p.add_argument("--k-max", type=int, default=10, help="largest number of components tried")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_run)
