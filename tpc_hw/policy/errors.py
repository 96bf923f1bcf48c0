"""Errors of the policy layer (datasets, weighted EM, GMR, TPC adaptation).

All derive from :class:`tpc_hw.errors.TpcHwError` and from :class:`ValueError`, so callers can
catch either the project root or the builtin.
"""

from __future__ import annotations

from tpc_hw.errors import TpcHwError


class PolicyError(TpcHwError, ValueError):
    """Invalid input to a dataset, model or adaptation function (shape, value, state)."""


class DegenerateDataError(PolicyError):
    """The data cannot support the requested model (too few points, a constant dimension, NaN)."""


class ReuseRefusedError(PolicyError):
    """Reuse was asked for an execution that did not follow the regression mean (002 Sec 2.4.2)."""
