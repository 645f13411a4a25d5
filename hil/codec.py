"""DBC message codecs: cantools' semantics, with a fast path for the 1 kHz loop.

cantools' ``Message.encode/decode`` are too slow for several frames per 1 ms tick
(README, Benchmarks). A
:class:`MessageCodec` keeps cantools' own scaling (each signal's
``conversion.numeric_scaled_to_raw`` / ``raw_to_scaled``) and replaces only the bit
packing: for messages whose signals are all little-endian integers the payload is
one Python integer built by shifts. Anything else (big-endian, float or
multiplexed signals) goes through cantools unchanged. tests/hil/test_codec.py
proves the fast path byte-identical to cantools for every message of the DBC.

Values are passed as lists in the message's signal order (``codec.names``), not
dicts, to keep the hot path cheap.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import can
import cantools
from cantools.database.can import Database, Message
from cantools.database.conversion import (IdentityConversion, LinearConversion,
                                          LinearIntegerConversion, NamedSignalConversion)

from hil.errors import ConfigError


def load_dbc(path: str | Path) -> Database:
    """Load a DBC strictly (overlapping signals etc. are errors)."""
    try:
        db = cantools.database.load_file(str(path), strict=True)
    except (OSError, cantools.database.UnsupportedDatabaseFormatError, ValueError) as err:
        raise ConfigError(str(path), [f"cannot load the DBC: {err}"]) from err
    if not isinstance(db, Database):
        raise ConfigError(str(path), ["is not a CAN database"])
    return db


class MessageCodec:
    """Encode/decode one message; physical values in DBC units, in signal order."""

    def __init__(self, message: Message) -> None:
        self.message = message
        self.name = message.name
        self.frame_id = message.frame_id
        self.length = message.length
        self.is_fd = bool(message.is_fd)
        self.is_extended = bool(message.is_extended_frame)
        self.signals = list(message.signals)
        self.names = [s.name for s in self.signals]
        self.index = {n: i for i, n in enumerate(self.names)}
        self.minimum = [s.minimum if s.minimum is not None else float("-inf")
                        for s in self.signals]
        self.maximum = [s.maximum if s.maximum is not None else float("inf")
                        for s in self.signals]
        self.initial = [float(s.initial) if isinstance(s.initial, (int, float)) else 0.0
                        for s in self.signals]
        self.fast = (not message.is_multiplexed()
                     and all(s.byte_order == "little_endian" and not s.is_float
                             for s in self.signals))
        self._layout = [(s.start, (1 << s.length) - 1, s.is_signed, s.length,
                         s.conversion.numeric_scaled_to_raw, s.conversion.raw_to_scaled)
                        for s in self.signals]
        self.linear = self.fast and all(_is_linear(s.conversion) for s in self.signals)
        self._lin = [(s.start, (1 << s.length) - 1, s.is_signed, s.length,
                      s.conversion.offset, s.conversion.scale) for s in self.signals]

    def encode(self, values: Sequence[float]) -> bytes:
        """Payload from physical values (one per signal, DBC units and range)."""
        if not self.fast:
            return self.message.encode(dict(zip(self.names, values)), scaling=True,
                                       strict=False, padding=False)
        word = 0
        if self.linear:
            for (start, mask, _signed, _n, off, sc), v in zip(self._lin, values):
                word |= (round((v - off) / sc) & mask) << start
            return word.to_bytes(self.length, "little")
        for (start, mask, _signed, _n, to_raw, _), v in zip(self._layout, values):
            word |= (int(to_raw(v)) & mask) << start      # & mask: two's complement
        return word.to_bytes(self.length, "little")

    def frame(self, data: bytes, timestamp: float = 0.0) -> can.Message:
        """The frame of this message carrying ``data``: the one place frames of the
        contract are built. Identifier format and FD flag come from the DBC message
        (``is_extended_frame``, ``is_fd``); FD frames switch bit rate."""
        return can.Message(timestamp=timestamp, arbitration_id=self.frame_id,
                           is_extended_id=self.is_extended, is_fd=self.is_fd,
                           bitrate_switch=self.is_fd, data=data)

    def decode(self, data: bytes) -> list[float]:
        """Physical values in signal order (choices not decoded: numbers only)."""
        if not self.fast:
            d = self.message.decode(data, decode_choices=False, scaling=True)
            return [d[n] for n in self.names]
        word = int.from_bytes(data, "little")
        out = []
        if self.linear:
            for start, mask, signed, n, off, sc in self._lin:
                raw = (word >> start) & mask
                if signed and raw >> (n - 1):
                    raw -= 1 << n
                out.append(raw * sc + off)
            return out
        for start, mask, signed, n, _, to_phys in self._layout:
            raw = (word >> start) & mask
            if signed and raw >> (n - 1):
                raw -= 1 << n
            out.append(to_phys(raw, False))
        return out


def _is_linear(conv) -> bool:
    """cantools conversions whose formulas the inlined loop repeats exactly."""
    if isinstance(conv, NamedSignalConversion):
        conv = getattr(conv, "_conversion", None)   # cantools delegates numbers to it
    return type(conv) in (LinearConversion, LinearIntegerConversion, IdentityConversion)


class DbcCodec:
    """Codecs of every message of a database, by frame id and by name."""

    def __init__(self, db: Database) -> None:
        self.db = db
        self.codecs = [MessageCodec(m) for m in db.messages]
        self.by_name = {c.name: c for c in self.codecs}
        self.by_id = {(c.frame_id, c.is_extended): c for c in self.codecs}
