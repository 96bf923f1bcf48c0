"""``tpc-hw record --rig RIG.toml --out FILE.mcap``: record every stream of a rig's daemons.

Connects (zenoh peer, scouting off) to ``--connect`` endpoints, or to the rig's
``[transport] endpoints`` and the ``connect`` lists of its ``remote`` devices, subscribes to
``tpc/<rig>/*/state``, ``tpc/<rig>/*/cmd`` and ``tpc/<rig>/*/cmd_accepted`` (the commands each
arm daemon accepted, with the client and session that sent them: peers do not forward each
other's ``cmd`` puts, so this is how commands reach a recording) and appends each payload to
an MCAP file, flushed
every 0.25 s (a kill -9 loses at most that). SIGINT/SIGTERM or ``--max-s`` end the recording
cleanly (summary written). Prints the per-topic counts at the end.
"""

from __future__ import annotations

import argparse
import signal
import threading
import time

from tpc_hw.config import Rig, load_rig
from tpc_hw.errors import ConfigError
from tpc_hw.recording.writer import Recorder, StreamRecorder
from tpc_hw.transport.zenoh_config import from_transport, open_session


def rig_endpoints(rig: Rig) -> list[str]:
    """Every daemon endpoint a rig names (transport table and remote devices)."""
    out: set[str] = set()
    transport = rig.sections.get("transport")
    out.update(str(e) for e in (getattr(transport, "endpoints", {}) or {}).values())
    for spec in rig.devices.values():
        if spec.backend == "remote":
            out.update(spec.config.connect)
    return sorted(out)


def stream_rig_name(rig: Rig) -> str:
    """The rig name the daemons publish under (the remote devices' ``rig`` if they agree)."""
    names = {spec.config.rig for spec in rig.devices.values() if spec.backend == "remote"}
    return names.pop() if len(names) == 1 else rig.meta.name


def _run(args: argparse.Namespace) -> int:
    rig = load_rig(args.rig)
    endpoints = args.connect or rig_endpoints(rig)
    if not endpoints:
        raise ConfigError("no daemon endpoints: pass --connect or name them in the rig",
                          source=rig.source)
    name = args.rig_name or stream_rig_name(rig)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    session = open_session(from_transport(rig.sections.get("transport"), connect=endpoints))
    recorder = Recorder(args.out, metadata={"rig": name, "source": rig.source})
    streams = StreamRecorder(session, name, recorder)
    print(f"recording tpc/{name}/* from {' '.join(endpoints)} to {args.out}", flush=True)
    deadline = None if args.max_s is None else time.monotonic() + args.max_s
    try:
        while not stop.is_set():
            if deadline is not None and time.monotonic() >= deadline:
                break
            stop.wait(0.1)
    finally:
        streams.close()
        recorder.close()
        session.close()
    for topic, n in sorted(recorder.counts.items()):
        print(f"  {topic:<40} {n}")
    if recorder.rejected.total:
        print(f"  rejected payloads: {recorder.rejected.total} ({recorder.rejected.last})")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("record", help="record a rig's daemon streams to an MCAP file")
    p.add_argument("--rig", default="default", help="rig TOML file")
    p.add_argument("--out", required=True, help="MCAP file to create (never overwritten)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="daemon endpoint (repeatable; default: from the rig)")
    p.add_argument("--rig-name", default=None, help="rig name of the streams (default: rig's)")
    p.add_argument("--max-s", type=float, default=None, help="stop after this long, s")
    p.set_defaults(func=_run)
