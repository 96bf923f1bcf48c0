"""What one device kind is, in one place: :class:`Kind`, and the table :data:`KINDS`.

A kind (``"touchpads"``, ``"skin"``, ``"imu"``, ``"arm"``, ``"ft"``, ...) bundles everything the
generic machinery (remote proxies, replay, the daemon, the codec, the recorder, the contract
suite) needs to know about it, so adding a kind is one module that calls :func:`register_kind`:

* ``protocol``: the ``runtime_checkable`` Protocol class backends implement;
* ``sample_type``: the frozen sample dataclass ``read()`` returns (first field ``stamp``);
* ``empty(stamp, sizes)``: the WAITING_FOR_FIRST_READ sample: NaN floats, the wire's "nothing"
  value for integer/byte fields (e.g. 255 for ROBOSKIN ``raw``), False for flags;
* ``fields``: the ordered codec fields (:class:`Field`: name, dtype, shape spec, unit/doc) from
  which :meth:`Kind.schema_text` derives the recorder's schema text;
* ``merge``: how a proxy folds several samples received between two reads: ``"latest"`` keeps
  the newest, ``"sum"`` adds the ``summed`` fields (touchpad motion) and keeps the rest newest;
* ``methods``: extra daemon methods beyond the lifecycle and ``read`` (name -> signature text,
  e.g. ``"calibrate_baseline": "(duration_s: float) -> None"``);
* ``validate_command``: optional callable ``(device, command_name, values) -> values`` that
  raises (ValueError or LimitViolationError) on a bad command, the one check for every backend.

Shape specs: each entry is an ``int`` (fixed size), a ``str`` (a size shared by the fields that
name it, e.g. ``"n"`` taxels) or ``None`` (any). ``dtype`` is a numpy dtype or :data:`STR` for a
tuple of strings. Nothing here imports numpy-heavy or I/O modules; kinds are cheap to list.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from tpc_hw.samples import Stamp, Status

STR = "str"
"""``dtype`` of a field that holds a tuple of strings (names, labels)."""

ShapeSpec = tuple[int | str | None, ...]
Merge = Literal["latest", "sum"]


@dataclass(frozen=True)
class Field:
    """One codec field of a sample: ``name``, ``dtype`` (numpy dtype or :data:`STR`),
    ``shape`` (see the module docstring), ``unit`` (SI unit or ``""``) and ``doc``."""

    name: str
    dtype: np.dtype | str
    shape: ShapeSpec
    unit: str = ""
    doc: str = ""

    def __post_init__(self) -> None:
        if self.dtype != STR:
            object.__setattr__(self, "dtype", np.dtype(self.dtype))
        if self.dtype == STR and len(self.shape) != 1:
            raise ValueError(f"field {self.name!r}: a string field has a 1-D shape spec")
        for s in self.shape:
            if not (s is None or isinstance(s, str) or (isinstance(s, int) and s >= 0)):
                raise ValueError(f"field {self.name!r}: bad shape entry {s!r}")

    def empty_value(self, sizes: Mapping[str, int]) -> Any:
        """The "no data yet" content of this field for the given shared sizes."""
        shape = tuple(_size(s, sizes, self.name) for s in self.shape)
        if self.dtype == STR:
            return ("",) * shape[0]
        dt: np.dtype = self.dtype  # type: ignore[assignment]
        if dt.kind == "f":
            return np.full(shape, np.nan, dtype=dt)
        return np.zeros(shape, dtype=dt)  # False flags, zero counters


def _size(spec: int | str | None, sizes: Mapping[str, int], name: str) -> int:
    if isinstance(spec, int):
        return spec
    key = spec if spec is not None else name
    if key not in sizes:
        raise ValueError(f"field {name!r}: the empty sample needs the size {key!r}")
    return int(sizes[key])


@dataclass(frozen=True)
class Kind:
    """Everything the generic machinery needs about one device kind (module docstring)."""

    name: str
    protocol: type
    sample_type: type
    fields: tuple[Field, ...]
    merge: Merge = "latest"
    summed: tuple[str, ...] = ()
    methods: Mapping[str, str] = field(default_factory=dict)
    validate_command: Callable[..., Any] | None = None
    empty_factory: Callable[[Stamp, Mapping[str, int]], Any] | None = None
    """Builds the empty sample when the generic rule (:meth:`Field.empty_value`) is not
    enough (e.g. ROBOSKIN ``raw`` = 255); receives the stamp and the shared sizes."""
    doc: str = ""

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"a kind name is an identifier, got {self.name!r}")
        names = [f.name for f in self.fields]
        if len(set(names)) != len(names):
            raise ValueError(f"kind {self.name!r}: duplicate field names {names}")
        if self.merge not in ("latest", "sum"):
            raise ValueError(f"kind {self.name!r}: merge must be 'latest' or 'sum'")
        if self.merge == "sum" and not self.summed:
            raise ValueError(f"kind {self.name!r}: merge 'sum' needs the summed fields")
        if not set(self.summed) <= set(names):
            raise ValueError(f"kind {self.name!r}: summed fields {self.summed} not in {names}")

    def empty(self, stamp: Stamp | None = None, sizes: Mapping[str, int] | None = None) -> Any:
        """The WAITING_FOR_FIRST_READ sample (stamp seq -1 unless one is given)."""
        stamp = stamp if stamp is not None else Stamp(-1, 0, None, Status.WAITING_FOR_FIRST_READ)
        sizes = dict(sizes or {})
        if self.empty_factory is not None:
            return self.empty_factory(stamp, sizes)
        return self.sample_type(stamp=stamp, **{f.name: f.empty_value(sizes) for f in self.fields})

    def merge_samples(self, older: Any, newer: Any) -> Any:
        """Fold two consecutive samples per :attr:`merge` (the proxy's rule)."""
        if self.merge == "latest":
            return newer
        values = {f.name: getattr(newer, f.name) for f in self.fields}
        for name in self.summed:
            values[name] = np.asarray(getattr(older, name)) + np.asarray(getattr(newer, name))
        return self.sample_type(newer.stamp, **values)

    def schema_text(self) -> str:
        """A human- and machine-readable description of the sample layout (one line a field),
        generated from :attr:`fields` (what the recorder writes next to its data)."""
        lines = [f"{self.sample_type.__name__} ({self.name}): stamp(seq int64, t_host_ns int64, "
                 "t_device_s float64|none, status uint8)"]
        for f in self.fields:
            dt = "str" if f.dtype == STR else np.dtype(f.dtype).str
            shape = ",".join("*" if s is None else str(s) for s in f.shape)
            unit = f" [{f.unit}]" if f.unit else ""
            doc = f" {f.doc}" if f.doc else ""
            lines.append(f"  {f.name}: {dt} ({shape}){unit}{doc}")
        return "\n".join(lines) + "\n"


KINDS: dict[str, Kind] = {}
"""Kind name -> :class:`Kind`; filled by :func:`register_kind` when a kind module is imported
(:func:`tpc_hw.kinds.all_kinds` imports the built-in ones)."""


def register_kind(kind: Kind, *, replace: bool = False) -> Kind:
    """Add ``kind`` to :data:`KINDS`; ValueError if the name is taken by another kind."""
    old = KINDS.get(kind.name)
    if old is not None and old is not kind and not replace:
        raise ValueError(f"kind {kind.name!r} is already registered")
    KINDS[kind.name] = kind
    return kind


def get_kind(name: str) -> Kind:
    """The registered kind ``name``; KeyError naming the known ones."""
    try:
        return KINDS[name]
    except KeyError:
        raise KeyError(f"unknown device kind {name!r}; known: {sorted(KINDS)}") from None
