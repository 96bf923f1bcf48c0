"""A faster ``__init__`` for the frozen, slotted dataclasses built once per sample.

``@dataclass(frozen=True, slots=True)`` generates an ``__init__`` that stores each field through
``object.__setattr__`` (frozen classes forbid plain assignment): a lookup and a generic call per
field, about 1.3-1.5 us for a four-field :class:`~tpc_hw.samples.Stamp` on the project's 2-core
machine. Every sample, every decoded payload and every stamp pays it, in the device daemons and
in the 1 kHz loop. :func:`fast_init` replaces that ``__init__`` by one that stores through the
class's own slot descriptors (bound once), about half the time, with the same signature,
defaults, immutability, ``repr``, ``==`` and pickling. No library offers this (``attrs``'
frozen classes use the same ``object.__setattr__`` path), so it is written here; it is used
only where the generated method would be equivalent, and refuses any other class.
"""

from __future__ import annotations

import dataclasses
from typing import TypeVar

T = TypeVar("T", bound=type)


def fast_init(cls: T) -> T:
    """Give a frozen, slotted dataclass an equivalent ``__init__`` that stores through its
    slot descriptors. Applied above ``@dataclass(frozen=True, slots=True)``.

    Refused (TypeError) for a class it would not reproduce exactly: not frozen or not slotted,
    a ``__post_init__``, ``InitVar``/``init=False``/keyword-only fields or a
    ``default_factory``."""
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen or "__slots__" not in cls.__dict__:
        raise TypeError(f"fast_init: {cls.__name__} is not a frozen, slotted dataclass")
    if hasattr(cls, "__post_init__"):
        raise TypeError(f"fast_init: {cls.__name__} has a __post_init__")
    fields = dataclasses.fields(cls)
    if len(fields) != len(cls.__dataclass_fields__):  # an InitVar or a ClassVar
        raise TypeError(f"fast_init: {cls.__name__} has pseudo-fields")
    env: dict[str, object] = {}
    args: list[str] = []
    body: list[str] = []
    for i, f in enumerate(fields):
        if not f.init or f.kw_only or f.default_factory is not dataclasses.MISSING:
            raise TypeError(f"fast_init: {cls.__name__}.{f.name} needs the generated __init__")
        env[f"set_{i}"] = cls.__dict__[f.name].__set__
        if f.default is dataclasses.MISSING:
            args.append(f.name)
        else:
            env[f"default_{i}"] = f.default
            args.append(f"{f.name}=default_{i}")
        body.append(f"    set_{i}(self, {f.name})")
    src = f"def __init__(self, {', '.join(args)}):\n" + "\n".join(body or ["    pass"])
    exec(compile(src, f"<tpc_hw fast_init: {cls.__name__}>", "exec"), env)
    init = env["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"  # type: ignore[attr-defined]
    init.__doc__ = cls.__init__.__doc__  # type: ignore[misc]
    init.__annotations__ = {f.name: f.type for f in fields} | {"return": None}
    cls.__init__ = init  # type: ignore[misc]
    return cls
