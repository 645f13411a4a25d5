"""``amt-hil serve``: run the plant as a CAN node, in real time or in lockstep.

The bus comes from python-can: ``--interface`` and ``--channel`` (plus bit rates)
go to ``can.Bus``; whatever is left out comes from python-can's config file or
environment (CAN_INTERFACE, CAN_CHANNEL, ...), so every python-can interface works.
SIGINT/SIGTERM end the loop after the current tick; the log is closed complete and
a summary of ticks, overruns and supervision counters is printed.

The bus cannot kill the server: receive and send errors (malformed datagrams,
bus-off, ENOBUFS, an interface gone) are counted, logged at most once a second per
kind, and a bus that has gone away is reopened with backoff (hil/buslink.py). A log
that cannot be written (disk full, file removed) stops recording with an error
line; the plant runs on, the summary is written, and the exit code is 1.

The log holds every frame the server received or sent, with its direction, on the
channel --log-channel (default: --channel if it is an interface-like name such as
vcan0 or can0, else can0).
"""

from __future__ import annotations

import argparse
import functools
import json
import logging
import re
import signal
import sys

from hil.bus import add_bus_options, bus_config_from_args, open_bus
from hil.clock import RealTimeClock, VirtualClock, try_realtime_priority
from hil.errors import HilError, RecordingError, UsageError
from hil.mapping import load_contract
from hil.plant_trace import PlantTrace
from hil.server import PlantServer, ServerConfig
from plant.params import load_params
from plant.plant import OperatingPoint, Plant
from plant.units import KMH, RPM

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="run the plant as a CAN node (HIL server)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_options(p)
    p.add_argument("--params", default=None, help="plant parameter file [built-in]")
    p.add_argument("--dbc", default=None, help="DBC file [dbc/powertrain.dbc]")
    p.add_argument("--mapping", default=None, help="plant<->DBC mapping TOML [built-in]")
    p.add_argument("--e2e", default=None, help="E2E sidecar [<dbc stem>.e2e.toml if present]")
    p.add_argument("--log", default=None, metavar="FILE",
                   help="log every frame: .log (candump), .asc or .blf")
    p.add_argument("--trace", default=None, metavar="FILE.npz",
                   help="also keep every tick's plant outputs and applied inputs, written "
                        "here at the end; at most the first 10 minutes (hil/plant_trace.py)")
    p.add_argument("--log-channel", default=None, metavar="NAME",
                   help="channel name every frame gets in the log, e.g. vcan0 (candump "
                        "column; ASC/BLF: its trailing number + 1) [--channel if it is an "
                        "interface name like can0, else can0]")
    p.add_argument("--log-max-bytes", type=int, default=None, help="rotate the log at this size")
    p.add_argument("--log-retention", type=int, default=None, help="keep this many rotated logs")
    p.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    p.add_argument("--lockstep", action="store_true",
                   help="virtual clock: as fast as possible, deterministic (no wall clock)")
    p.add_argument("--max-overruns", type=int, default=None,
                   help="abort when more ticks than this start a full period late")
    p.add_argument("--realtime-priority", type=int, default=None, metavar="PRIO",
                   help="SCHED_FIFO priority (needs root or CAP_SYS_NICE)")
    p.add_argument("--cpu", type=int, action="append", default=None,
                   help="pin to this CPU (repeatable)")
    p.add_argument("--gear", type=int, default=1, help="initial gear [1]")
    p.add_argument("--speed", type=float, default=0.0, help="initial vehicle speed, km/h [0]")
    p.add_argument("--engine-speed", type=float, default=None,
                   help="initial engine speed, rpm [idle, or from gear and speed]")
    p.add_argument("--summary-json", default=None, help="also write the summary as JSON here")
    p.set_defaults(func=run)


def _operating_point(args: argparse.Namespace) -> OperatingPoint:
    v = args.speed * KMH
    w = None if args.engine_speed is None else args.engine_speed * RPM
    closed = args.gear > 0 and v > 0.5
    return OperatingPoint(gear=args.gear, vehicle_speed=v, engine_speed=w,
                          clutch_closed=closed if w is None else False)


_INTERFACE_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")


def log_channel(args: argparse.Namespace) -> str:
    """--log-channel, else --channel when it names an interface (vcan0, can0,
    PCAN_USBBUS1; not a multicast address), else can0."""
    if args.log_channel is not None:
        from hil.recorder import safe_channel
        if not safe_channel(args.log_channel):
            raise UsageError("--log-channel", f"{args.log_channel!r} is not a channel name "
                             "(letters, digits, '_', '.', '-', ':', at most 64)")
        return args.log_channel
    if args.channel and _INTERFACE_NAME.fullmatch(args.channel):
        return args.channel
    return "can0"


def run(args: argparse.Namespace) -> int:
    from hil.recorder import Recorder

    channel = log_channel(args)
    contract = load_contract(args.dbc, args.mapping, args.e2e)
    plant = Plant(load_params(args.params))
    plant.initialize(_operating_point(args))
    config = bus_config_from_args(args)
    bus = open_bus(**config)
    recorder = None
    if args.log:
        if hasattr(signal, "SIGXFSZ"):
            # past a file size limit (RLIMIT_FSIZE) a write then fails with EFBIG,
            # which stops the recording, instead of the signal killing the plant
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        recorder = Recorder(args.log, max_bytes=args.log_max_bytes,
                            retention=args.log_retention, channel=channel)
    clock = VirtualClock(plant.tick) if args.lockstep else RealTimeClock(plant.tick)
    if not args.lockstep:
        try_realtime_priority(args.realtime_priority, set(args.cpu) if args.cpu else None)
    trace = PlantTrace() if args.trace else None
    server = PlantServer(plant, bus, contract, clock, recorder,
                         ServerConfig(max_overruns=args.max_overruns), trace,
                         bus_factory=functools.partial(open_bus, **config))
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: server.stop())
    print(f"serving on {bus.channel_info} ({'lockstep' if args.lockstep else 'real time'}),"
          f" {len(contract.rx)} messages in, {len(contract.tx)} out; Ctrl-C to stop",
          file=sys.stderr, flush=True)
    failure = None
    try:
        server.run(args.duration)
    except HilError as err:         # the server gave up: the log and summary still count
        failure = err
    finally:
        if recorder is not None:
            recorder.close()
        if trace is not None:
            trace.save(args.trace)
        server.link.close()
    summary = server.summary()
    print(json.dumps(summary, indent=2))
    if args.summary_json:
        with open(args.summary_json, "w", encoding="utf-8") as fh:
            json.dump(summary, fh, indent=2)
    if failure is not None:
        raise failure               # reported and mapped to its exit code by hil.cli
    if recorder is not None and recorder.failed:
        raise RecordingError(f"the log is incomplete: recording stopped after "
                             f"{recorder.frames_written} frames ({recorder.frames_lost} "
                             f"not recorded): {recorder.error}")
    return 0
