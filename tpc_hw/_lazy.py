"""Module attributes imported on first use (PEP 562), for names that moved to another module
but stay importable from their old one without an import cycle."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping


def lazy_attributes(module: str, where: Mapping[str, str]) -> Callable[[str], object]:
    """A module ``__getattr__`` serving each name of ``where`` (name -> defining module)."""

    def __getattr__(name: str) -> object:
        if name not in where:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        return getattr(importlib.import_module(where[name]), name)

    return __getattr__
