"""The learning half of TPC: datasets, weighted EM, GMR, refinement, reuse, mirroring, metrics.

Pure numpy/scipy; no device I/O. Modules: :mod:`.dataset` (the dataset D), :mod:`.gmm` (weighted
EM + BIC), :mod:`.gmr` (regression), :mod:`.tpc` (Policy, derive, delta_lambda, refine, reuse,
mirror), :mod:`.frames` (root / object / other-hand frames), :mod:`.metrics` (002 Ch. 3).

``tpc_hw.policy.gmr`` stays the module (``gmr.gmr(gmm, tau)``); the function is not re-exported
here so that it does not shadow the module.
"""

from tpc_hw.policy.dataset import Dataset, Source
from tpc_hw.policy.errors import DegenerateDataError, PolicyError, ReuseRefusedError
from tpc_hw.policy.gmm import GMM, fit_gmm, select_by_bic
from tpc_hw.policy.gmr import gmr_batch
from tpc_hw.policy.tpc import (
    Execution,
    Policy,
    delta_lambda,
    derive,
    mirror_dataset,
    mirror_policy,
    refine,
    reuse,
)

__all__ = [
    "GMM",
    "Dataset",
    "DegenerateDataError",
    "Execution",
    "Policy",
    "PolicyError",
    "ReuseRefusedError",
    "Source",
    "delta_lambda",
    "derive",
    "fit_gmm",
    "gmr_batch",
    "mirror_dataset",
    "mirror_policy",
    "refine",
    "reuse",
    "select_by_bic",
]
