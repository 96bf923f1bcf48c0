"""Device kinds: one module per kind (its protocol, sample, empty sample, codec fields, merge
rule, properties, extra daemon methods, command check) registered in
:data:`tpc_hw.kinds.base.KINDS`.

Adding a kind: a new module here calling :func:`register_kind` (found by :func:`all_kinds`
with no list to edit), its backends in :data:`tpc_hw.registry.BUILTIN_BACKENDS` (a ``sim.<kind>``
backend joins the remote and replay contract harnesses by that name) and, if it should be in
the default rig, a table there. The codec, the recorder's schema, the daemon's RPCs, the remote
proxy and the replay follow the kind with no change.
"""

from __future__ import annotations

import importlib
import pkgutil

from tpc_hw.kinds import base
from tpc_hw.kinds.base import KINDS, STR, Field, Kind, register_kind

BUILTIN_KIND_MODULES: tuple[str, ...] = tuple(
    f"{__name__}.{info.name}" for info in sorted(pkgutil.iter_modules(__path__),
                                                  key=lambda i: i.name)
    if info.name != "base")
"""Modules defining the built-in kinds: every module of this package but ``base`` (each
registers its kind on import), so a new kind is one new file here."""

__all__ = ["KINDS", "STR", "Field", "Kind", "all_kinds", "check_protocol", "get_kind",
           "register_kind"]


def all_kinds() -> dict[str, Kind]:
    """Every built-in kind (imported on first call) plus any registered at run time."""
    for module in BUILTIN_KIND_MODULES:
        importlib.import_module(module)
    return dict(KINDS)


def get_kind(name: str) -> Kind:
    """The kind ``name`` (built-in ones imported first); KeyError naming the known ones."""
    all_kinds()
    return base.get_kind(name)


def check_protocol(name: str) -> str:
    """``name`` if it is a known kind, else ValueError naming the protocols (for configs)."""
    kinds = all_kinds()
    if name not in kinds:
        raise ValueError(f"protocol {name!r} is not a device kind; expected one of {sorted(kinds)}")
    return name
