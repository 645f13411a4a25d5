"""Worst-case CAN / CAN FD frame lengths and the bus load of a DBC.

Classic CAN (ISO 11898-1 classical base and extended frames)
------------------------------------------------------------
Worst-case frame length in bit times, including the 3-bit intermission, from
R. I. Davis, A. Burns, R. J. Bril, J. J. Lukkien, "Controller Area Network (CAN)
schedulability analysis: Refuted, revisited and revised", Real-Time Systems 35(3),
239-272 (2007), doi:10.1007/s11241-007-9012-7, the transmission time ``C_m``::

    C = g + 8n + 13 + floor((g + 8n - 1) / 4)

``n`` data bytes; ``g`` = 34 bits subject to stuffing in a standard (11-bit ID)
frame (SOF, ID, RTR, IDE, r0, DLC, CRC-15) or 54 in an extended (29-bit ID) frame;
13 = CRC delimiter, ACK slot, ACK delimiter, EOF (7) and intermission (3), which are
not stuffed. ``floor((g + 8n - 1) / 4)`` is the worst-case number of stuff bits: the
first after 5 equal bits, then one after every 4 further bits, because a stuff bit
is the first of the next run. 8 data bytes: 135 bits standard, 160 extended.

CAN FD (ISO 11898-1:2015 FD base and extended frames)
-----------------------------------------------------
The same worst-case reasoning applied field by field to the FD frame format, split
into the part sent at the nominal (arbitration) bit rate and the part sent at the
data bit rate when the bit-rate switch (BRS) is set::

    arbitration phase, nominal rate:
        SOF 1, ID 11, RRS 1, IDE 1, FDF 1, res 1, BRS 1            a = 17 (standard)
        SOF 1, ID 11, SRR 1, IDE 1, ID 18, RRS 1, FDF 1, res 1, BRS 1   a = 36 (extended)
    data phase, data rate:
        ESI 1, DLC 4, data 8n                                     d = 5 + 8n
        stuff count 4 (3-bit Gray count + parity), CRC L,
        fixed stuff bits F, CRC delimiter 1                       L = 17 (n <= 16) or 21
    nominal rate again:
        ACK slot 1, ACK delimiter 1, EOF 7, intermission 3       12

SOF .. data (``k = a + d`` bits) is dynamically stuffed; worst case
``S = floor((k - 1) / 4)`` stuff bits, of which ``S_a = floor((a - 1) / 4)`` fall in
the arbitration phase (the pattern that maximises S stuffs every 4 bits from the
start, so it maximises S_a at the same time) and ``S - S_a`` in the data phase. The
stuff count and the CRC carry fixed stuff bits instead: one before the stuff count
and one after every 4 further bits, ``F = ceil((4 + L) / 4)`` = 6 for CRC-17 and 7
for CRC-21. So::

    nominal bits = a + S_a + 12
    data bits    = 5 + 8n + (S - S_a) + 4 + L + F + 1
    time         = nominal bits / nominal rate + data bits / data rate   (BRS set)
    time         = (nominal bits + data bits) / nominal rate              (BRS clear)

Counting the fixed bits (RRS, IDE, FDF, res) as if they could extend a run is
pessimistic, as in Davis et al.'s ``g`` (which counts RTR, IDE, r0). Example, 8 bytes
standard: k = 86, S = 21, S_a = 4: 33 nominal + 114 data bits, 88.8 us at
500 kbit/s / 5 Mbit/s.

CAN FD data lengths are 0..8, 12, 16, 20, 24, 32, 48, 64 bytes; any other length is
padded on the wire to the next one, and the frame time is that of the padded frame.

Bus load of a DBC
-----------------
:func:`bus_load` adds ``frame time / cycle time`` over the messages with a
``GenMsgCycleTime``: the share of bus time the periodic traffic uses, with every
frame at its worst-case stuffing. Messages without a cycle time (none, or 0) are
listed but excluded from the total. The bit rates are the DBC's network attributes
``Baudrate`` (nominal) and ``BaudrateCANFD`` (data phase), each the ``BA_`` value or,
without one, the ``BA_DEF_DEF_`` default; the arguments override them. FD frames use
the message attribute ``CANFD_BRS`` (``"1"``: switch; default from ``BA_DEF_DEF_``);
a DBC that does not define it is taken as no switch, the conservative choice.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

from plant.errors import ParameterError
from plant.units import PERCENT

#: bits subject to stuffing in a classic frame besides the data (Davis et al. 2007)
CLASSIC_G_STANDARD = 34
CLASSIC_G_EXTENDED = 54
#: CRC delimiter + ACK slot + ACK delimiter + EOF + intermission
CLASSIC_TAIL = 13

#: SOF, ID 11, RRS, IDE, FDF, res, BRS
FD_ARBITRATION_STANDARD = 17
#: SOF, base ID 11, SRR, IDE, ID extension 18, RRS, FDF, res, BRS
FD_ARBITRATION_EXTENDED = 36
#: ACK slot, ACK delimiter, EOF 7, intermission 3
FD_TAIL = 12
#: data lengths a CAN FD frame can carry (DLC 0..15)
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)

NOMINAL_ATTRIBUTE = "Baudrate"
DATA_ATTRIBUTE = "BaudrateCANFD"
BRS_ATTRIBUTE = "CANFD_BRS"


def classic_frame_bits(n_bytes: int, extended: bool = False) -> int:
    """Worst-case length of a classic CAN data frame in bit times (Davis et al. 2007).

    ``C = g + 8n + 13 + floor((g + 8n - 1) / 4)``, g = 34 (11-bit ID) or 54 (29-bit
    ID); includes the 3-bit intermission.
    """
    n = _check_bytes(n_bytes, 8, "classic CAN")
    g = CLASSIC_G_EXTENDED if extended else CLASSIC_G_STANDARD
    return g + 8 * n + CLASSIC_TAIL + (g + 8 * n - 1) // 4


def fd_padded_length(n_bytes: int) -> int:
    """The CAN FD data length that carries ``n_bytes`` (a payload is padded up to it)."""
    n = _check_bytes(n_bytes, 64, "CAN FD")
    return next(length for length in FD_LENGTHS if length >= n)


def dlc_code(n_bytes: int, fd: bool = True) -> int:
    """The DLC code of a frame carrying ``n_bytes`` (FD: 9..15 for 12..64 bytes)."""
    if not fd:
        return _check_bytes(n_bytes, 8, "classic CAN")
    return FD_LENGTHS.index(fd_padded_length(n_bytes))


def fd_frame_bits(n_bytes: int, extended: bool = False) -> tuple[int, int]:
    """Worst-case CAN FD frame bits ``(nominal-rate bits, data-rate bits)``.

    Arbitration phase and ACK/EOF/intermission at the nominal rate, ESI to CRC
    delimiter at the data rate; see the module docstring for the field list.
    """
    n = fd_padded_length(n_bytes)
    a = FD_ARBITRATION_EXTENDED if extended else FD_ARBITRATION_STANDARD
    d = 1 + 4 + 8 * n                       # ESI, DLC, data
    stuff = (a + d - 1) // 4                # dynamic, SOF .. end of data
    stuff_a = (a - 1) // 4                  # of which in the arbitration phase
    crc = 17 if n <= 16 else 21
    fixed = -(-(4 + crc) // 4)              # ceil: one per 4 bits of stuff count + CRC
    nominal = a + stuff_a + FD_TAIL
    data = d + (stuff - stuff_a) + 4 + crc + fixed + 1
    return nominal, data


class FdFrameTime(NamedTuple):
    """Worst-case duration of one CAN FD frame."""

    seconds: float
    nominal_bits: int   # arbitration phase and ACK .. intermission
    data_bits: int      # ESI .. CRC delimiter (at the nominal rate too without BRS)


def fd_frame_time(n_bytes: int, extended: bool, nominal_bps: float, data_bps: float | None,
                  brs: bool = True) -> FdFrameTime:
    """Worst-case time on the bus of a CAN FD frame, seconds, and its two bit counts.

    With ``brs`` the data phase runs at ``data_bps``; without, the whole frame runs
    at ``nominal_bps`` (``data_bps`` is then not used and may be None).
    """
    nominal, data = fd_frame_bits(n_bytes, extended)
    _check_rate(nominal_bps, "nominal_bps")
    if brs:
        _check_rate(data_bps, "data_bps")
        if data_bps < nominal_bps:
            raise ParameterError("bit rates", "data_bps", f"data rate {data_bps:g} bit/s "
                                 f"is below the nominal rate {nominal_bps:g} bit/s")
        seconds = nominal / nominal_bps + data / data_bps
    else:
        seconds = (nominal + data) / nominal_bps
    return FdFrameTime(seconds, nominal, data)


def classic_frame_time(n_bytes: int, extended: bool, nominal_bps: float) -> float:
    """Worst-case time on the bus of a classic CAN frame, seconds."""
    _check_rate(nominal_bps, "nominal_bps")
    return classic_frame_bits(n_bytes, extended) / nominal_bps


# --- bus load of a database --------------------------------------------------


@dataclass(frozen=True)
class MessageLoad:
    frame_id: int
    name: str
    length: int                 # bytes as declared in the DBC
    extended: bool
    fd: bool
    brs: bool
    cycle_ms: float | None      # None: no GenMsgCycleTime (excluded from the total)
    nominal_bits: int
    data_bits: int
    frame_time_us: float        # worst case, at the report's bit rates
    load_percent: float | None  # frame time / cycle time; None without a cycle time


@dataclass(frozen=True)
class BusLoadReport:
    nominal_bps: float
    data_bps: float | None      # None if no frame switches the bit rate
    nominal_source: str         # where the rate came from, e.g. 'DBC attribute Baudrate'
    data_source: str
    messages: tuple[MessageLoad, ...]
    total_percent: float        # sum of load_percent over the periodic messages

    @property
    def excluded(self) -> tuple[MessageLoad, ...]:
        """Messages without a cycle time, not part of :attr:`total_percent`."""
        return tuple(m for m in self.messages if m.load_percent is None)


def bus_load(db: Any, nominal_bps: float | None = None, data_bps: float | None = None, *,
             source: str = "database") -> BusLoadReport:
    """Worst-case bus load of a cantools database's periodic messages.

    The rates default to the DBC's ``Baudrate`` / ``BaudrateCANFD`` network
    attributes; a missing one is a ParameterError naming the attribute (the data
    rate is only needed if some FD frame has ``CANFD_BRS`` set). ``source`` names
    the database in errors.
    """
    if nominal_bps is None:
        nominal_bps = _network_rate(db, NOMINAL_ATTRIBUTE, source)
        nominal_source = f"DBC attribute {NOMINAL_ATTRIBUTE}"
    else:
        nominal_source = "override"
    _check_rate(nominal_bps, "nominal bit rate")
    brs_flags = [bool(m.is_fd) and message_brs(db, m) for m in db.messages]
    if data_bps is None and any(brs_flags):
        data_bps = _network_rate(db, DATA_ATTRIBUTE, source)
        data_source = f"DBC attribute {DATA_ATTRIBUTE}"
    elif data_bps is None:
        data_source = "not needed (no frame switches the bit rate)"
    else:
        data_source = "override"
    rows = []
    for m, brs in zip(db.messages, brs_flags):
        extended = bool(m.is_extended_frame)
        if m.is_fd:
            t = fd_frame_time(m.length, extended, nominal_bps, data_bps, brs)
            seconds, nbits, dbits = t.seconds, t.nominal_bits, t.data_bits
        else:
            nbits, dbits = classic_frame_bits(m.length, extended), 0
            seconds = classic_frame_time(m.length, extended, nominal_bps)
        cycle = m.cycle_time if m.cycle_time else None
        load = seconds / (cycle * 1e-3) / PERCENT if cycle else None
        rows.append(MessageLoad(m.frame_id, m.name, m.length, extended, bool(m.is_fd), brs,
                                float(cycle) if cycle else None, nbits, dbits, seconds * 1e6,
                                load))
    total = sum(r.load_percent for r in rows if r.load_percent is not None)
    return BusLoadReport(float(nominal_bps), None if data_bps is None else float(data_bps),
                         nominal_source, data_source, tuple(rows), total)


def message_brs(db: Any, message: Any) -> bool:
    """Whether an FD message switches the bit rate (``CANFD_BRS`` is ``"1"``)."""
    dbc = getattr(db, "dbc", None)
    definition = (dbc.attribute_definitions.get(BRS_ATTRIBUTE)
                  if dbc is not None and dbc.attribute_definitions else None)
    if definition is None:
        return False
    attrs = message.dbc.attributes if message.dbc is not None else {}
    value = attrs[BRS_ATTRIBUTE].value if BRS_ATTRIBUTE in attrs else definition.default_value
    choices = definition.choices or []
    if isinstance(value, int) and not isinstance(value, bool) and 0 <= value < len(choices):
        value = choices[value]          # an ENUM value is stored as its index
    return str(value).strip() == "1"


def _network_rate(db: Any, name: str, source: str) -> float:
    dbc = getattr(db, "dbc", None)
    value = None
    if dbc is not None:
        if dbc.attributes and name in dbc.attributes:
            value = dbc.attributes[name].value
        elif dbc.attribute_definitions and name in dbc.attribute_definitions:
            value = dbc.attribute_definitions[name].default_value
    if value is None:
        raise ParameterError(source, name, "network attribute is missing (neither BA_ nor "
                             "BA_DEF_DEF_); give the bit rate on the command line")
    try:
        rate = float(value)
    except (TypeError, ValueError) as err:
        raise ParameterError(source, name, f"value {value!r} is not a bit rate") from err
    if not (math.isfinite(rate) and rate > 0):
        raise ParameterError(source, name, f"value {value!r} must be > 0 bit/s")
    return rate


def _check_bytes(n_bytes: int, limit: int, kind: str) -> int:
    try:
        ok = not isinstance(n_bytes, bool) and int(n_bytes) == n_bytes and 0 <= n_bytes <= limit
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ParameterError("frame", "n_bytes", f"value {n_bytes!r} is not a {kind} data "
                             f"length (0..{limit} bytes)")
    return int(n_bytes)


def _check_rate(bps: float | None, key: str) -> None:
    if bps is None or not (math.isfinite(bps) and bps > 0):
        raise ParameterError("bit rates", key, f"value {bps!r} must be a bit rate > 0 bit/s")
