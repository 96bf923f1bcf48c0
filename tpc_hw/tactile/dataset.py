"""Labelled skin recordings: an append-and-flush JSON-lines log (no pickle), and its reader.

One file holds any number of labelling sessions. Every line is one JSON object, written and
flushed as soon as it happens (fsync at each episode end and at least once a second), so Ctrl-C
or a crash loses at most the line being written; a torn last line is ignored on load.

Lines::

    {"format": "tpc-hw.skin-recording", "version": 1, "n_taxels": 360, "classes": [...], ...}
                                      (optional "layout": n_taxels x [x, y, z] m, forearm frame)
    {"ev": "session", "t_ns": ..., "info": {...}}                       a labelling session starts
    {"ev": "begin", "ep": 3, "cls": 0, "t_ns": ...}                     an example of class 0
    {"ep": 3, "t": 123456789, "c": 1, "raw": "ffff...", "inv": "..."}   one skin frame
    {"ev": "end", "ep": 3, "status": "accepted", "t_ns": ...}           (or redo, skipped, aborted)

``raw`` is the frame's uint8 taxels as hex; ``c`` the live contact flag; ``inv`` (optional)
the hex ``numpy.packbits`` of the not-valid mask. An episode without an ``end`` line (crash) has
status ``incomplete``. Labels (003 §3.1): the example's class from its first to its last
contact frame, null before and after (:meth:`Episode.labels`).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from tpc_hw.store import StoreError

FORMAT = "tpc-hw.skin-recording"
VERSION = 1
NULL = 8
STATUSES = ("accepted", "redo", "skipped", "aborted", "incomplete")
TRAIN_STATUSES = ("accepted", "incomplete")
"""Episodes used for training by default: accepted ones, and those cut off by a crash."""


@dataclass
class Episode:
    """One example: frames ``raw`` (T, n_taxels) uint8 at ``t_ns`` (T,), live ``contact`` (T,)."""

    index: int
    cls: int
    status: str
    t_ns: np.ndarray
    raw: np.ndarray
    contact: np.ndarray
    valid: np.ndarray

    def clean_raw(self) -> np.ndarray:
        """``raw`` with not-valid taxels read as untouched (255), as at run time."""
        return np.where(self.valid, self.raw, np.uint8(255)).astype(np.uint8)

    def labels(self) -> np.ndarray:
        """(T,) labels: ``cls`` from the first to the last contact frame, null elsewhere."""
        y = np.full(len(self.contact), NULL, dtype=np.int64)
        on = np.flatnonzero(self.contact)
        if len(on):
            y[on[0]: on[-1] + 1] = self.cls
        return y


@dataclass
class Recording:
    header: dict[str, Any]
    episodes: list[Episode] = field(default_factory=list)
    n_torn: int = 0
    """Lines that could not be parsed (only a final torn line is tolerated)."""

    @property
    def n_taxels(self) -> int:
        return int(self.header["n_taxels"])

    @property
    def layout(self) -> np.ndarray | None:
        """(n_taxels, 3) taxel positions (m, forearm frame) of the skin, if the header has them."""
        lay = self.header.get("layout")
        if lay is None:
            return None
        P = np.asarray(lay, dtype=np.float64)
        if P.shape != (self.n_taxels, 3) or not np.all(np.isfinite(P)):
            raise StoreError(f"recording layout has shape {P.shape}, "
                             f"expected ({self.n_taxels}, 3) finite positions")
        return P

    def usable(self, statuses: Iterable[str] = TRAIN_STATUSES) -> list[Episode]:
        keep = set(statuses)
        return [e for e in self.episodes if e.status in keep and len(e.t_ns) > 0]

    def counts(self, statuses: Iterable[str] = TRAIN_STATUSES) -> dict[int, int]:
        """Number of usable examples per class."""
        out: dict[int, int] = {}
        for e in self.usable(statuses):
            out[e.cls] = out.get(e.cls, 0) + 1
        return out


class RecordingWriter:
    """Appends to a recording file (created with its header if missing)."""

    def __init__(self, path: str | Path, n_taxels: int, classes: Iterable[str],
                 info: dict[str, Any] | None = None, fsync_period_s: float = 1.0,
                 layout: np.ndarray | None = None) -> None:
        """``layout``: (n_taxels, 3) taxel positions (m) written in a new file's header."""
        self.path = Path(path)
        self.n_taxels = int(n_taxels)
        if layout is not None and np.shape(layout) != (self.n_taxels, 3):
            raise ValueError(f"layout must be ({n_taxels}, 3), got {np.shape(layout)}")
        self._fsync_period = fsync_period_s
        self._last_sync = time.monotonic()
        self.next_episode = 0
        self._ep: int | None = None
        if self.path.exists() and self.path.stat().st_size > 0:
            rec = load_recording(self.path)
            if rec.n_taxels != self.n_taxels:
                raise StoreError(f"{self.path}: holds {rec.n_taxels}-taxel frames, not {n_taxels}")
            self.next_episode = 1 + max((e.index for e in rec.episodes), default=-1)
            self._f: IO[str] = open(self.path, "a", encoding="ascii")  # noqa: SIM115
            self._repair_tail()
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._f = open(self.path, "w", encoding="ascii")  # noqa: SIM115
            head: dict[str, Any] = {"format": FORMAT, "version": VERSION,
                                    "n_taxels": self.n_taxels, "classes": list(classes)}
            if layout is not None:
                head["layout"] = np.round(np.asarray(layout, dtype=np.float64), 7).tolist()
            self._line(head)
        self._line({"ev": "session", "t_ns": time.time_ns(), "info": info or {}})
        self.sync()

    def _repair_tail(self) -> None:
        # a crash may have left a line without its newline: terminate it so it stays one bad line
        with open(self.path, "rb") as f:
            f.seek(-1, os.SEEK_END)
            last = f.read(1)
        if last != b"\n":
            self._f.write("\n")

    def _line(self, obj: dict[str, Any]) -> None:
        self._f.write(json.dumps(obj, separators=(",", ":")) + "\n")
        self._f.flush()
        if time.monotonic() - self._last_sync > self._fsync_period:
            self.sync()

    def sync(self) -> None:
        self._f.flush()
        os.fsync(self._f.fileno())
        self._last_sync = time.monotonic()

    @property
    def episode(self) -> int | None:
        """Index of the open episode, if any."""
        return self._ep

    def begin_episode(self, cls: int, t_ns: int) -> int:
        if self._ep is not None:
            self.end_episode("aborted", t_ns)
        self._ep = self.next_episode
        self.next_episode += 1
        self._line({"ev": "begin", "ep": self._ep, "cls": int(cls), "t_ns": int(t_ns)})
        return self._ep

    def frame(self, t_ns: int, raw: np.ndarray, contact: bool,
              valid: np.ndarray | None = None) -> None:
        if self._ep is None:
            raise RuntimeError("frame() outside an episode: call begin_episode() first")
        raw = np.asarray(raw, dtype=np.uint8)
        if raw.shape != (self.n_taxels,):
            raise ValueError(f"expected ({self.n_taxels},) raw frame, got {raw.shape}")
        obj: dict[str, Any] = {"ep": self._ep, "t": int(t_ns), "c": int(bool(contact)),
                               "raw": raw.tobytes().hex()}
        if valid is not None and not np.all(valid):
            obj["inv"] = np.packbits(~np.asarray(valid, dtype=bool)).tobytes().hex()
        self._line(obj)

    def end_episode(self, status: str, t_ns: int) -> None:
        if status not in STATUSES:  # "incomplete": kept unreviewed, as after a crash
            raise ValueError(f"status must be one of {STATUSES}, got {status!r}")
        if self._ep is None:
            return
        self._line({"ev": "end", "ep": self._ep, "status": status, "t_ns": int(t_ns)})
        self._ep = None
        self.sync()

    def close(self) -> None:
        if self._f.closed:
            return
        if self._ep is not None:
            self.end_episode("aborted", time.time_ns())
        self.sync()
        self._f.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def load_recording(path: str | Path) -> Recording:
    """Read a recording; a torn final line is skipped, corruption elsewhere raises StoreError."""
    path = Path(path)
    try:
        lines = path.read_bytes().split(b"\n")
    except FileNotFoundError as exc:
        raise StoreError(f"{path}: no such file") from exc
    if lines and lines[-1] == b"":
        lines.pop()
    if not lines:
        raise StoreError(f"{path}: empty file, not a {FORMAT}")
    try:
        header = json.loads(lines[0])
    except ValueError as exc:
        raise StoreError(f"{path}: not a {FORMAT} file ({exc})") from exc
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise StoreError(f"{path}: not a {FORMAT} file")
    if not isinstance(header.get("version"), int) or not 1 <= header["version"] <= VERSION:
        raise StoreError(f"{path}: {FORMAT} version {header.get('version')!r} not supported")
    n = header.get("n_taxels")
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise StoreError(f"{path}:1: header key 'n_taxels': expected a positive integer, "
                         f"got {n!r}")
    eps: dict[int, dict[str, Any]] = {}
    torn = 0
    for k, line in enumerate(lines[1:], start=2):
        try:
            obj = json.loads(line)
            if "ev" in obj:
                ev = obj["ev"]
                if ev == "begin":
                    eps[int(obj["ep"])] = {"cls": int(obj["cls"]), "status": "incomplete",
                                           "t": [], "raw": [], "c": [], "inv": []}
                elif ev == "end":
                    eps[int(obj["ep"])]["status"] = str(obj["status"])
                continue
            e = eps[int(obj["ep"])]
            raw = bytes.fromhex(obj["raw"])
            if len(raw) != n:
                raise ValueError(f"frame of {len(raw)} taxels, expected {n}")
            inv = (np.unpackbits(np.frombuffer(bytes.fromhex(obj["inv"]), np.uint8))[:n]
                   .astype(bool) if "inv" in obj else None)
            e["t"].append(int(obj["t"]))
            e["raw"].append(raw)
            e["c"].append(bool(obj["c"]))
            e["inv"].append(inv)
        except (ValueError, KeyError, TypeError) as exc:
            if k == len(lines) or line.strip() == b"" or not line.endswith(b"}"):
                torn += 1  # a line cut by a crash: what came before it is intact
                continue
            raise StoreError(f"{path}:{k}: corrupt line ({exc})") from exc
    rec = Recording(header, n_torn=torn)
    for idx in sorted(eps):
        e = eps[idx]
        raw = (np.frombuffer(b"".join(e["raw"]), np.uint8).reshape(-1, n) if e["raw"]
               else np.zeros((0, n), np.uint8))
        valid = np.ones(raw.shape, dtype=bool)
        for i, inv in enumerate(e["inv"]):
            if inv is not None:
                valid[i] = ~inv
        rec.episodes.append(Episode(idx, e["cls"], e["status"], np.asarray(e["t"], np.int64),
                                    raw, np.asarray(e["c"], bool), valid))
    return rec
