"""``amt-hil dbc-info``: the bus contract at a glance, with its worst-case bus load.

Loads a DBC with cantools (``strict=True``: overlapping signals or signals outside
their frame are errors) and prints one line per message: identifier, name, sender,
data length in bytes with the DLC code, frame type (classic, FD, FD with bit-rate
switch), cycle time, number of signals, whether the E2E sidecar
``<dbc stem>.e2e.toml`` next to the DBC protects it, the worst-case frame time and
the share of bus time it uses. Then the total load of the periodic messages and
whether it stays within 50 %, and, if the DBC has the synchronised-lockstep frames
(``TESTER_Step``, ``<NODE>_StepDone``), the bus time one stepped tick takes: the
periodic frames of a tick plus a step frame and an answer per node, which bounds how
fast ``serve --sync`` can run on a real bus at these rates.

Frame times assume worst-case bit stuffing (see ``hil.busload``: Davis et al. 2007
for classic CAN, the ISO 11898-1:2015 FD frame format for CAN FD). The bit rates are
the DBC's ``Baudrate`` and ``BaudrateCANFD`` attributes unless given here.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import cantools

from hil import busload, paths
from hil.sync_step import STEP_MESSAGE, done_message
from hil.errors import UsageError
from plant.errors import ParameterError
from plant.params import parse_toml, read_text_file
from plant.units import PERCENT

#: the periodic load this project allows on the powertrain bus, percent
LOAD_LIMIT_PERCENT = 50.0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dbc-info", help="messages, E2E protection and worst-case bus load "
                       "of a DBC", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dbc", default=None, metavar="FILE",
                   help="DBC file [the shipped dbc/powertrain.dbc]")
    p.add_argument("--nominal-bitrate", type=float, default=None, metavar="BPS",
                   help="arbitration bit rate, bit/s [DBC attribute Baudrate]")
    p.add_argument("--data-bitrate", type=float, default=None, metavar="BPS",
                   help="CAN FD data-phase bit rate, bit/s [DBC attribute BaudrateCANFD]")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    for key, value in (("--nominal-bitrate", args.nominal_bitrate),
                       ("--data-bitrate", args.data_bitrate)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise UsageError(key, f"value {value:g} must be > 0 bit/s")
    path = Path(args.dbc) if args.dbc is not None else paths.default_dbc()
    db = load_dbc(path)
    e2e_path = paths.e2e_sidecar(path)
    e2e = load_e2e_names(e2e_path)
    report = busload.bus_load(db, args.nominal_bitrate, args.data_bitrate, source=str(path))
    print(format_report(path, db, report, e2e, e2e_path))
    return 0


def load_dbc(path: Path) -> cantools.database.Database:
    """The DBC loaded with ``strict=True``; any failure is a ParameterError naming it."""
    if not path.is_file():
        raise ParameterError(str(path), "<file>", "DBC file not found")
    try:
        return cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except (OSError, UnicodeDecodeError, ValueError, cantools.database.Error) as err:
        raise ParameterError(str(path), "<dbc>", f"cannot be loaded by cantools with "
                             f"strict=True: {err}") from err


def load_e2e_names(path: Path) -> set[str] | None:
    """Message names the E2E sidecar configures; None if there is no sidecar."""
    if not path.is_file():
        return None
    doc = parse_toml(read_text_file(path), str(path))
    return {name for name, entry in doc.items() if isinstance(entry, dict)}


def format_report(path: Path, db: cantools.database.Database, report: busload.BusLoadReport,
                  e2e: set[str] | None, e2e_path: Path) -> str:
    nodes = " ".join(n.name for n in db.nodes) or "-"
    data = (f"{_rate(report.data_bps)} data ({report.data_source})"
            if report.data_bps is not None else f"data rate {report.data_source}")
    lines = [f"{path}: {len(db.messages)} messages, nodes {nodes}",
             f"bit rates: {_rate(report.nominal_bps)} nominal ({report.nominal_source}), {data}",
             f"E2E sidecar: {e2e_path}" if e2e is not None
             else f"E2E sidecar: none ({e2e_path} not found)",
             ""]
    header = ("id", "name", "sender", "bytes (DLC)", "FD/BRS", "cycle ms", "signals", "E2E",
              "frame us", "load %")
    rows = []
    by_name = {m.name: m for m in db.messages}
    for r in report.messages:
        m = by_name[r.name]
        ident = f"0x{r.frame_id:08X}" if r.extended else f"0x{r.frame_id:03X}"
        kind = ("FD+BRS" if r.brs else "FD") if r.fd else "classic"
        dlc = busload.dlc_code(r.length, r.fd)
        rows.append((ident, r.name, ",".join(m.senders) or "-", f"{r.length} ({dlc})", kind,
                     f"{r.cycle_ms:g}" if r.cycle_ms is not None else "-",
                     str(len(m.signals)),
                     "-" if e2e is None else ("yes" if r.name in e2e else "no"),
                     f"{r.frame_time_us:.1f}",
                     f"{r.load_percent:.2f}" if r.load_percent is not None else "-"))
    left = {0, 1, 2, 3, 4, 7}           # text columns; the numbers are right-aligned
    widths = [max(len(h), *(len(row[i]) for row in rows)) if rows else len(h)
              for i, h in enumerate(header)]

    def fmt(cells):
        return "  ".join(c.ljust(w) if i in left else c.rjust(w)
                         for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

    lines.append(fmt(header))
    lines.extend(fmt(row) for row in rows)
    lines.append("")
    periodic = len(report.messages) - len(report.excluded)
    ok = report.total_percent <= LOAD_LIMIT_PERCENT
    lines.append(f"total bus load: {report.total_percent:.2f} % ({periodic} periodic messages, "
                 f"worst-case bit stuffing); <= {LOAD_LIMIT_PERCENT:g} %: "
                 f"{'yes' if ok else 'NO'}")
    if report.excluded:
        lines.append("excluded from the total (no GenMsgCycleTime): "
                     + ", ".join(r.name for r in report.excluded))
    sync = _sync_line(db, report)
    if sync:
        lines.append(sync)
    if e2e is not None:
        unknown = sorted(e2e - set(by_name))
        if unknown:
            lines.append(f"E2E entries without a message in the DBC: {', '.join(unknown)}")
    return "\n".join(lines)


def _sync_line(db: cantools.database.Database, report: busload.BusLoadReport) -> str:
    """Bus time of one tick of synchronised lockstep (serve --sync): one step frame and
    one answer per node the step frame addresses, on top of the periodic frames."""
    rows = {r.name: r for r in report.messages}
    step = rows.get(STEP_MESSAGE)
    if step is None:
        return ""
    sig = next((s for s in db.get_message_by_name(STEP_MESSAGE).signals if s.name == "Node"),
               None)
    nodes = [str(v) for v in (sig.choices or {}).values()] if sig is not None else []
    answers = [rows[done_message(n)] for n in nodes if done_message(n) in rows]
    if not answers:
        return ""
    tick_us = 1e3                                  # the plant's 1 ms tick
    periodic = report.total_percent * PERCENT * tick_us
    handshake = sum(step.frame_time_us + a.frame_time_us for a in answers)
    total = periodic + handshake
    return (f"synchronised lockstep (serve --sync, {len(answers)} nodes stepped): per "
            f"simulated tick {periodic:.0f} us of periodic frames + {handshake:.0f} us of "
            f"steps and answers = {total:.0f} us of bus time: at most "
            f"{tick_us / total:.2f}x real time on this bus")


def _rate(bps: float) -> str:
    if bps >= 1e6:
        return f"{bps / 1e6:g} Mbit/s"
    return f"{bps / 1e3:g} kbit/s"
