"""``tpc-hw up --rig RIG.toml``: start a rig's daemons and the TPC session over them.

Every device of the rig with a local backend (simulated or real; not ``remote``/``replay``) is
served over zenoh, either inside this process (default) or as one ``tpc-hw serve`` process per
device (``--processes``), on its ``[transport] endpoints.<device>`` or a free loopback port.
The session side then sees the rig through ``remote`` proxies only, exactly as a control host
on another machine would:

* with ``--policy`` (and optionally ``--dataset``), one execution-correction cycle of the TPC
  loop (``tpc_hw.control.workflow.execute``) runs on the remote arm and touchpads, and the
  adapted policy/dataset are written like ``tpc-hw execute`` does;
* without it, the daemons run until SIGINT/SIGTERM or ``--max-s``, and the proxy rig a control
  host would use is printed (``--print-rig``).

SIGINT/SIGTERM during the execution interrupt the loop (its ``finally`` stops the arm), then the
session stops the arm again, the daemons stop and deactivate it; exit code 130/143. Without
``--policy`` they end the wait the same way (exit 130/143; 0 after ``--max-s``).

``--record FILE.mcap`` records every stream meanwhile. Shutdown always stops the arms first.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from tpc_hw.cli import signals
from tpc_hw.config import DeviceSpec, Rig, load_rig
from tpc_hw.errors import ConfigError, DeviceTimeoutError
from tpc_hw.transport.remote import RemoteConfig
from tpc_hw.transport.zenoh_config import free_port, from_transport, open_session
from tpc_hw.view.attach import add_view_argument

log = logging.getLogger("tpc_hw.cli.up")
PROXIES = {"remote", "replay"}


def plan_endpoints(rig: Rig) -> dict[str, str]:
    """Device name -> endpoint for every servable device (rig table, else a free port)."""
    table = getattr(rig.sections.get("transport"), "endpoints", {}) or {}
    return {name: str(table.get(name) or f"tcp/127.0.0.1:{free_port()}")
            for name, spec in rig.devices.items() if spec.backend not in PROXIES}


def proxy_rig(rig: Rig, endpoints: dict[str, str]) -> Rig:
    """The rig as a control host sees it: served devices replaced by ``remote`` proxies."""
    devices: dict[str, DeviceSpec] = {}
    for name, spec in rig.devices.items():
        if name in endpoints:
            cfg = RemoteConfig(protocol=spec.protocol, device=name,  # type: ignore[arg-type]
                               rig=rig.meta.name, connect=(endpoints[name],),
                               open_timeout_s=20.0)
            devices[name] = DeviceSpec(name, "remote", spec.protocol, cfg, spec.mounted_on)
        else:
            devices[name] = spec
    return Rig(replace(rig.meta, clock="monotonic"), devices, rig.sections, rig.source)


def proxy_rig_toml(rig: Rig) -> str:
    lines = [f'[rig]\nname = "{rig.meta.name}"\nclock = "monotonic"\n']
    for name, spec in rig.devices.items():
        if spec.backend != "remote":
            continue
        c = spec.config
        lines.append(f'[devices.{name}]\nbackend = "remote"\nprotocol = "{c.protocol}"\n'
                     f'rig = "{c.rig}"\ndevice = "{c.device}"\n'
                     f'connect = [{", ".join(repr(e) for e in c.connect)}]\n'.replace("'", '"')
                     + (f'mounted_on = "{spec.mounted_on}"\n' if spec.mounted_on else ""))
    return "\n".join(lines)


class InProcessDaemons:
    """All servable devices served by one zenoh session in this process."""

    def __init__(self, rig: Rig, endpoints: dict[str, str]) -> None:
        from tpc_hw.cli.serve import build_servers, check_listen_free, open_listening

        listen = sorted(set(endpoints.values()))
        check_listen_free(listen)
        self.session = open_listening(from_transport(rig.sections.get("transport"),
                                                     listen=listen), listen)
        self.servers = build_servers(rig, list(endpoints), self.session)
        for s in self.servers:
            s.start()

    def check(self) -> None:
        pass

    def stop(self) -> None:
        from tpc_hw.cli.serve import stop_arm_and_wait

        for s in self.servers:
            if s.protocol == "arm":
                stop_arm_and_wait(s.device, s.name)
        for s in reversed(self.servers):
            s.stop()
        self.session.close()


class ProcessDaemons:
    """One ``tpc-hw serve`` process per device; every wait bounded."""

    def __init__(self, rig_path: str, endpoints: dict[str, str], ready_s: float = 30.0) -> None:
        self.procs: dict[str, subprocess.Popen[str]] = {}
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        for name, ep in endpoints.items():
            self.procs[name] = subprocess.Popen(
                [sys.executable, "-m", "tpc_hw", "serve", name, "--rig", rig_path, "--listen", ep],
                stdout=subprocess.PIPE, text=True, env=env)
        deadline = time.monotonic() + ready_s
        for name, p in self.procs.items():
            assert p.stdout is not None
            while True:
                left = deadline - time.monotonic()
                if p.poll() is not None or left <= 0:
                    self.stop()
                    raise DeviceTimeoutError(f"daemon for {name!r} did not start "
                                             f"(exit code {p.returncode})")
                r, _, _ = select.select([p.stdout], [], [], min(0.2, left))
                if r and p.stdout.readline().startswith("ready"):
                    break

    def check(self) -> None:
        for name, p in self.procs.items():
            if p.poll() is not None:
                log.warning("daemon %s exited with %s", name, p.returncode)

    def stop(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=10)
            if p.stdout is not None:
                p.stdout.close()


def _execute(args: argparse.Namespace, client_rig: Rig, recorder: Any = None,
             rig_name: str = "") -> int:
    from tpc_hw.control.workflow import execute
    from tpc_hw.policy.dataset import Dataset
    from tpc_hw.policy.tpc import Policy
    from tpc_hw.store import load_checked
    from tpc_hw.view.attach import viewed_session

    policy = load_checked(Policy.load, args.policy, "policy")
    dataset = load_checked(Dataset.load, args.dataset, "dataset") if args.dataset else None
    with viewed_session(args, client_rig, only=("arm", "touchpads", "ft"), dataset=dataset) as (
            session, on_loop):
        if recorder is not None:  # the loop's own streams beside the daemons' streams
            from tpc_hw.recording.writer import LoopRecorder, observers

            on_loop = observers(on_loop,
                                LoopRecorder(recorder, rig_name, dataset=dataset).attach)
        print(f"up: running {args.policy} ({policy.duration_s:g} s) over zenoh", flush=True)
        try:
            res = execute(session, policy, dataset, mode=args.correct, side=args.side,
                          rate_hz=args.rate, on_loop=on_loop)
        except KeyboardInterrupt as exc:  # SIGINT/SIGTERM: the loop stopped the arm; check it
            signals.report_stop("up", session, exc)
            raise
    s = res.stats.summary()
    print(f"execution over zenoh: {len(res.taus)} steps, "
          f"{'completed' if res.completed else res.aborted}; {int(res.corrected.sum())} corrected"
          f"; loop {s['cycles']} cycles, compute p50 {s['compute_p50_us']:.0f} us, "
          f"missed deadlines {s['missed_deadlines']}", flush=True)
    for h in res.holds:
        print(f"hold: {h.reason}")
    if res.policy is not None and args.out_policy:
        res.policy.save(args.out_policy)
        print(f"wrote {args.out_policy}")
    if res.policy is not None and args.out_dataset:
        res.dataset.save(args.out_dataset)
        print(f"wrote {args.out_dataset}")
    return 0 if res.completed else 1


def _run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    rig = load_rig(args.rig)
    endpoints = plan_endpoints(rig)
    if not endpoints:
        raise ConfigError("nothing to serve: every device is a remote or replay proxy",
                          source=rig.source)
    if args.max_s is not None and not (math.isfinite(args.max_s) and args.max_s > 0):
        raise ConfigError(f"expected a finite number > 0, got {args.max_s!r}", key="--max-s")
    if args.rate is not None and not (math.isfinite(args.rate) and args.rate > 0):
        raise ConfigError(f"expected a finite number > 0, got {args.rate!r}", key="--rate")
    # the daemons start with signals only recorded (a signal ends the wait below, or is raised
    # as soon as the TPC execution starts: the loop's own finally stops the arm)
    latch = signals.daemon_mode()
    tmp: tempfile.TemporaryDirectory[str] | None = None
    daemons: Any
    if args.processes:
        rig_path = args.rig
        if rig_path in (None, "default", "builtin:default"):
            from importlib import resources

            tmp = tempfile.TemporaryDirectory(prefix="tpc-up-")
            rig_path = str(Path(tmp.name) / "default.toml")
            Path(rig_path).write_text(
                resources.files("tpc_hw").joinpath("rigs/default.toml").read_text())
        daemons = ProcessDaemons(rig_path, endpoints)
    else:
        daemons = InProcessDaemons(rig, endpoints)
    client_rig = proxy_rig(rig, endpoints)
    print(f"up: rig {rig.meta.name!r}, {len(endpoints)} daemon(s) "
          f"{'as processes' if args.processes else 'in this process'}: "
          + ", ".join(f"{n}@{e}" for n, e in endpoints.items()), flush=True)
    if args.print_rig:
        print(proxy_rig_toml(client_rig), flush=True)
    recorder = streams = rec_session = None
    try:
        if args.record:
            from tpc_hw.recording.writer import Recorder, StreamRecorder, rig_arm_models

            rec_session = open_session(from_transport(rig.sections.get("transport"),
                                                      connect=sorted(set(endpoints.values()))))
            recorder = Recorder(args.record, metadata={"rig": rig.meta.name},
                                models=rig_arm_models(rig))
            streams = StreamRecorder(rec_session, rig.meta.name, recorder)
        if args.policy:
            try:
                signals.raising_mode()
                return _execute(args, client_rig, recorder, rig.meta.name)
            finally:
                signals.daemon_mode()  # cleanup below is never cut by a second signal
        deadline = None if args.max_s is None else time.monotonic() + args.max_s
        while not latch.event.is_set() and (deadline is None or time.monotonic() < deadline):
            latch.event.wait(0.2)
            daemons.check()
        return 0 if latch.signum is None else 128 + latch.signum
    finally:
        if streams is not None:
            streams.close()
        if recorder is not None:
            recorder.close()
            print(f"recorded {sum(recorder.counts.values())} messages to {args.record}")
        if rec_session is not None:
            rec_session.close()
        daemons.stop()
        if tmp is not None:
            tmp.cleanup()


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("up", help="start a rig's daemons and the TPC session over zenoh")
    p.add_argument("--rig", default="default", help="rig TOML file (default: embedded rig)")
    p.add_argument("--processes", action="store_true",
                   help="one daemon process per device (default: all in this process)")
    p.add_argument("--policy", default=None, help="run one TPC execution with this policy")
    p.add_argument("--dataset", default=None, help="the policy's dataset (to adapt it)")
    p.add_argument("--correct", choices=("refine", "reuse"), default="refine")
    p.add_argument("--side", choices=("right", "left"), default=None)
    p.add_argument("--rate", type=float, default=None, help="control rate, Hz")
    p.add_argument("--out-policy", default=None)
    p.add_argument("--out-dataset", default=None)
    p.add_argument("--record", default=None, metavar="FILE.mcap",
                   help="record every stream (with --policy: the loop's streams too)")
    p.add_argument("--print-rig", action="store_true", help="print the proxy rig TOML")
    p.add_argument("--max-s", type=float, default=None, help="without --policy: stop after, s")
    add_view_argument(p)
    p.set_defaults(func=_run)
