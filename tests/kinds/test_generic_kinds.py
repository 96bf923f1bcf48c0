"""The machinery is generic over the table of kinds: a kind registered at run time crosses the
codec, the recorder (schema text generated from its fields) and the replay with no code of
its own there; the empty samples come from the one definition of each kind."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from tests.recording.test_foxglove import check_every_channel_decodes
from tpc_hw.clock import SimClock
from tpc_hw.interfaces import Device, Lifecycle
from tpc_hw.kinds import KINDS, Field, Kind, get_kind, register_kind
from tpc_hw.recording import foxglove
from tpc_hw.recording.replay import ReplayConfig, ReplayDevice
from tpc_hw.recording.writer import Recorder
from tpc_hw.samples import Stamp, Status
from tpc_hw.transport import codec, keys
from tpc_hw.transport.remote import RemoteConfig, RemoteDevice


@dataclass(frozen=True, slots=True)
class Blip:
    stamp: Stamp
    level: np.ndarray
    hits: np.ndarray


class BlipSensor(Lifecycle):
    def read(self) -> Blip: ...


@pytest.fixture
def blip_kind():
    kind = register_kind(Kind(
        name="blip", protocol=BlipSensor, sample_type=Blip, code=9, merge="sum", summed=("hits",),
        fields=(Field("level", "<f8", ("k",), "V", "level per channel"),
                Field("hits", "<i8", ("k",), "", "hits since the previous read")),
        properties={"gain": Field("gain", "<f8", (), "", "amplifier gain", fill=2.0)},
        methods={"zero": "(duration_s: float) -> None"}, default_sizes={"k": 2}))
    yield kind
    KINDS.pop("blip", None)


def _blip(seq: int, level: float, hits: int) -> Blip:
    return Blip(Stamp(seq, seq * 10_000_000, None, Status.OK), np.full(2, level),
                np.full(2, hits, dtype=np.int64))


def test_a_kind_registered_at_run_time_is_recorded_and_replayed(tmp_path: Path,
                                                                blip_kind: Kind) -> None:
    out = codec.decode(codec.encode(_blip(1, 0.5, 3)))
    assert isinstance(out, Blip) and np.array_equal(out.hits, [3, 3])
    path = tmp_path / "blip.mcap"
    with Recorder(path) as rec:
        for i in range(1, 6):
            rec.write_sample(keys.state_key("r", "b"), _blip(i, 0.1 * i, 1), log_time_ns=i * 10**7)
    with open(path, "rb") as f:
        schemas = {s.name: json.loads(s.data) for s in
                   make_reader(f).get_summary().schemas.values()}
    assert "level: <f8 (k) [V]" in schemas["tpc_hw.codec.Blip"]["description"]
    # Foxglove sees it typed too: a JSON schema built from the kind's fields, messages valid
    msgs = check_every_channel_decodes(path)
    typed = msgs[keys.state_key("r", "b") + foxglove.JSON_SUFFIX]
    assert typed and all(m["hits"] == [1, 1] for m in typed)  # decimated to the view rate
    assert typed[-1]["level"] == [0.5, 0.5] and typed[-1]["status"] == "OK"
    assert schemas["tpc_hw.Blip"]["properties"]["level"]["items"] == {"type": "number"}
    clock = SimClock()
    dev = ReplayDevice(ReplayConfig(protocol="blip", path=str(path), device="b"), clock=clock)
    with dev:
        assert dev.gain == 2.0  # a property not in the samples: its declared empty value
        assert dev.zero(0.5) is None  # a replayed extra method does nothing
        clock.advance_s(0.1)
        s = dev.read()
        assert s.stamp.seq == 5 and np.array_equal(s.hits, [5, 5])  # summed: 5 frames, 1 each
        assert np.array_equal(dev.read().hits, [0, 0])  # nothing new: no hits


def test_a_remote_proxy_of_a_new_kind_has_its_properties_and_methods(blip_kind: Kind) -> None:
    dev = RemoteDevice(RemoteConfig(protocol="blip", device="b"))
    assert dev.protocol == "blip" and isinstance(dev, Device)
    assert dev.gain == 2.0  # before open: the declared empty value
    assert "zero" in keys.rpc_methods() and "gain" in keys.rpc_methods()


def test_the_skin_empty_sample_is_no_touch_everywhere() -> None:
    """ROBOSKIN raw 255 = no touch: the one empty sample, used by remote and replay alike."""
    ids = np.array([[0, 0, 0], [0, 0, 1], [0, 1, 0]], dtype=np.int32)
    empty = get_kind("skin").empty_like(Stamp(-1, 0, None, Status.WAITING_FOR_FIRST_READ),
                                        {"taxel_ids": ids})
    assert empty.raw.dtype == np.uint8 and np.all(empty.raw == 255) and len(empty.raw) == 3
    assert np.all(np.isnan(empty.pressure)) and not empty.valid.any()
    proxy = RemoteDevice(RemoteConfig(protocol="skin", device="s"))
    proxy._props["taxel_ids"] = ids  # what open() fetches from the daemon
    assert np.all(proxy._empty(empty.stamp).raw == 255)
