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
  raises (ValueError or LimitViolationError) on a bad command, the one check for every backend;
* ``code``: the codec's payload type code of the sample (1..15, unique; 0 = not on the wire);
* ``properties``: read-only attributes of the protocol beyond the lifecycle (name ->
  :class:`Field` describing the value): a daemon answers each as an RPC of that name, a remote
  proxy fetches them on ``open()`` and after every extra method, a replay takes them from the
  recorded samples (a field of the same name) or the field's empty value;
* ``identity``: the fields a backend knows before any data (field name -> the device
  attribute holding it, e.g. ``{"taxel_ids": "taxel_ids"}``); :meth:`Kind.waiting` takes them
  from the device, every other field is the empty sample's;
* ``check``: optional callable ``(values: dict, sizes: dict) -> None`` raising ValueError when a
  decoded sample's fields disagree beyond their shapes (e.g. joint names vs joint count).

Extra methods (``methods``) are state-changing calls with keyword arguments named in their
signature text (``"(duration_s: float) -> None"``): a daemon runs them for the owning session
only, in a worker beside its publisher (``duration_s`` at most its calibration cap); a remote
proxy that is not ACTIVE activates for the call and deactivates after it; a replay does
nothing and returns None (the recording already holds their effect).

Shape specs: each entry is an ``int`` (fixed size), a ``str`` (a size shared by the fields that
name it, e.g. ``"n"`` taxels) or ``None`` (any). ``dtype`` is a numpy dtype or :data:`STR` for a
tuple of strings. Nothing here imports numpy-heavy or I/O modules; kinds are cheap to list.
"""

from __future__ import annotations

import dataclasses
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
    fill: Any = None
    """The field's "no data yet" value when not the generic one (NaN floats, zero integers,
    False flags, empty strings): e.g. 255 for ROBOSKIN ``raw`` (no touch), -1 for a counter,
    or a tuple of names for a string field."""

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
        if self.dtype == STR:
            if self.fill is not None:
                return self.fill
            if self.shape == (1,):
                return ""  # a one-string field holds a plain str
            return ("",) * _size(self.shape[0], sizes, self.name)
        shape = tuple(_size(s, sizes, self.name) for s in self.shape)
        dt: np.dtype = self.dtype  # type: ignore[assignment]
        if self.fill is not None:
            return np.full(shape, self.fill, dtype=dt)
        if dt.kind == "f":
            return np.full(shape, np.nan, dtype=dt)
        return np.zeros(shape, dtype=dt)  # False flags, zero counters

    def coerce(self, value: Any) -> Any:
        """A JSON value (an RPC result) as this field's type."""
        if self.dtype == STR:
            return str(value) if self.shape == (1,) else tuple(str(v) for v in value)
        arr = np.asarray(value, dtype=self.dtype)
        if arr.size == 0 and len(self.shape) > 1:
            fixed = tuple(s if isinstance(s, int) else 0 for s in self.shape)
            arr = arr.reshape(fixed)
        return arr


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
    code: int = 0
    default_sizes: Mapping[str, int] = field(default_factory=dict)
    """Shared sizes of the empty sample when nothing else is known (e.g. ``{"p": 5}`` pads)."""
    properties: Mapping[str, Field] = field(default_factory=dict)
    check: Callable[[dict, dict], None] | None = None
    identity: Mapping[str, str] = field(default_factory=dict)
    """Field name -> device attribute of the fields known before any data (module docstring)."""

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
        if not 0 <= self.code <= 15:
            raise ValueError(f"kind {self.name!r}: codec type code {self.code} not in 0..15")
        if not set(self.identity) <= set(names):
            raise ValueError(f"kind {self.name!r}: identity fields {sorted(self.identity)} "
                             f"not in {names}")
        clash = set(self.methods) & set(self.properties)
        if clash:
            raise ValueError(f"kind {self.name!r}: {sorted(clash)} both method and property")

    def empty(self, stamp: Stamp | None = None, sizes: Mapping[str, int] | None = None) -> Any:
        """The WAITING_FOR_FIRST_READ sample (stamp seq -1 unless one is given)."""
        stamp = stamp if stamp is not None else Stamp(-1, 0, None, Status.WAITING_FOR_FIRST_READ)
        sizes = {**self.default_sizes, **(sizes or {})}
        if self.empty_factory is not None:
            return self.empty_factory(stamp, sizes)
        return self.sample_type(stamp=stamp, **{f.name: f.empty_value(sizes) for f in self.fields})

    def empty_like(self, stamp: Stamp, known: Mapping[str, Any]) -> Any:
        """The empty sample whose fields named in ``known`` (e.g. ``taxel_ids``, ``names``:
        what a proxy or a replay knows before any sample) take those values, the shared sizes
        following them."""
        sizes: dict[str, int] = {}
        fields = {f.name: f for f in self.fields}
        for name, value in known.items():
            f = fields.get(name)
            if f is None:
                continue
            got = (len(value),) if f.dtype == STR else np.shape(value)
            for spec, n in zip(f.shape, got, strict=False):
                if isinstance(spec, str):
                    sizes[spec] = int(n)
        empty = self.empty(stamp, sizes)
        given = {k: v for k, v in known.items() if k in fields}
        return dataclasses.replace(empty, **given) if given else empty

    def waiting(self, device: Any, stamp: Stamp | None = None) -> Any:
        """What ``device.read()`` returns before its first data, for every backend of the kind:
        :meth:`empty_like` with the :attr:`identity` fields read from ``device``, stamped
        ``stamp`` or (seq -1, ``device.clock.now_ns()``, no device time,
        WAITING_FOR_FIRST_READ)."""
        if stamp is None:
            stamp = Stamp(-1, device.clock.now_ns(), None, Status.WAITING_FOR_FIRST_READ)
        return self.empty_like(stamp, {f: getattr(device, a) for f, a in self.identity.items()})

    def consumed(self, sample: Any) -> Any:
        """What a later read reports when nothing new arrived after ``sample`` was read: the
        same sample for ``"latest"``, the summed fields zeroed for ``"sum"`` (no motion)."""
        if self.merge == "latest":
            return sample
        return dataclasses.replace(sample, **{n: np.zeros_like(getattr(sample, n))
                                              for n in self.summed})

    def method_args(self, method: str) -> tuple[str, ...]:
        """The keyword names of an extra method, from its signature text."""
        sig = self.methods[method]
        inner = sig[sig.index("(") + 1:sig.index(")")]
        return tuple(p.split(":")[0].split("=")[0].strip() for p in inner.split(",")
                     if p.strip())

    def merge_samples(self, older: Any, newer: Any) -> Any:
        """Fold two consecutive samples per :attr:`merge` (the proxy's rule)."""
        if self.merge == "latest":
            return newer
        if any(np.shape(getattr(older, n)) != np.shape(getattr(newer, n)) for n in self.summed):
            return newer  # the device changed size: nothing to add to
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

REGISTRATIONS = [0]
"""How many times :func:`register_kind` has run (one counter in a list): with ``len(KINDS)``
it tells a table derived from the kinds (the codec's) when to rebuild itself."""


def register_kind(kind: Kind, *, replace: bool = False) -> Kind:
    """Add ``kind`` to :data:`KINDS`; ValueError if the name is taken by another kind."""
    old = KINDS.get(kind.name)
    if old is not None and old is not kind and not replace:
        raise ValueError(f"kind {kind.name!r} is already registered")
    if kind.code:
        for other in KINDS.values():
            if other.code == kind.code and other.name != kind.name:
                raise ValueError(f"kind {kind.name!r}: codec type code {kind.code} is "
                                 f"{other.name!r}'s")
    KINDS[kind.name] = kind
    REGISTRATIONS[0] += 1
    return kind


def get_kind(name: str) -> Kind:
    """The registered kind ``name``; KeyError naming the known ones."""
    try:
        return KINDS[name]
    except KeyError:
        raise KeyError(f"unknown device kind {name!r}; known: {sorted(KINDS)}") from None
