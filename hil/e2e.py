"""AUTOSAR E2E profile 2 protection of frames: alive counter and CRC.

The configuration lives in a sidecar TOML next to the DBC (``powertrain.e2e.toml``):
per message the CRC and counter signal names, the 16 data IDs (DataIDList) and the
largest accepted counter jump. The CRC itself is cantools'
(:func:`cantools.autosar.end_to_end.compute_profile2_crc`): CRC-8H2F over bytes
1..n-1 and the data ID the counter selects; CRC in byte 0, counter in the low
nibble of byte 1.

:class:`E2ESender` numbers and seals outgoing payloads; :class:`E2EReceiver`
checks incoming ones and classifies them (AUTOSAR E2E_P02 receiver states, reduced
to what a plant needs): OK, repeated (counter unchanged), wrong sequence (jump
larger than allowed), CRC error.
"""

from __future__ import annotations

import enum
import functools
from dataclasses import dataclass
from pathlib import Path

import cantools
from cantools.autosar.end_to_end import compute_profile2_crc

from plant.errors import ParameterError
from plant.params import parse_toml, read_text_file

COUNTER_MODULO = 16
CRC_CACHE_SIZE = 8192   # payloads remembered (~1 MB); a 1 kHz frame's repeats hit it


@functools.lru_cache(maxsize=CRC_CACHE_SIZE)
def profile2_crc(body: bytes, data_id: int) -> int:
    """cantools' profile-2 CRC of a payload whose bytes 1..n-1 are ``body``, memoized.

    cantools computes CRC-8H2F bit by bit in pure Python (crccheck), slow for a 1 kHz
    loop, and twice per frame and hop (seal, check). The CRC is a pure function of the bytes and the data ID, so each distinct payload is
    computed once: a receiver in the sender's process (lockstep) finds the sender's
    result, and frames that repeat (steady commands: 16 counter values) cost a dict
    lookup.
    """
    return compute_profile2_crc(b"\x00" + body, data_id)


@dataclass(frozen=True)
class E2EConfig:
    """Profile-2 settings of one message."""

    message: str
    crc_signal: str
    counter_signal: str
    data_ids: tuple[int, ...]
    max_delta_counter: int = 2


class E2EStatus(enum.Enum):
    OK = "ok"
    REPEATED = "repeated"
    WRONG_SEQUENCE = "wrong_sequence"
    CRC_ERROR = "crc_error"


def load_e2e(path: str | Path, db: cantools.database.can.Database) -> dict[str, E2EConfig]:
    """Read and check the sidecar against the DBC; errors name the file and the key."""
    src = str(path)
    doc = parse_toml(read_text_file(path), src)
    out: dict[str, E2EConfig] = {}
    for name, table in doc.items():
        try:
            msg = db.get_message_by_name(name)
        except KeyError:
            raise ParameterError(src, name, "is not a message of the DBC") from None
        cfg = _entry(src, name, table)
        for key in ("crc_signal", "counter_signal"):
            sig_name = getattr(cfg, key)
            sigs = {s.name: s for s in msg.signals}
            if sig_name not in sigs:
                raise ParameterError(src, f"{name}.{key}", f"{sig_name!r} is not a signal "
                                     f"of {name}")
        crc = msg.get_signal_by_name(cfg.crc_signal)
        cnt = msg.get_signal_by_name(cfg.counter_signal)
        if (crc.start, crc.length, crc.byte_order) != (0, 8, "little_endian"):
            raise ParameterError(src, f"{name}.crc_signal", "profile 2 needs the CRC in byte 0 "
                                 "(start bit 0, 8 bits, little endian)")
        if (cnt.start, cnt.length, cnt.byte_order) != (8, 4, "little_endian"):
            raise ParameterError(src, f"{name}.counter_signal", "profile 2 needs the counter in "
                                 "the low nibble of byte 1 (start bit 8, 4 bits)")
        out[name] = cfg
    return out


def _entry(src: str, name: str, table: object) -> E2EConfig:
    if not isinstance(table, dict):
        raise ParameterError(src, name, "must be a table")
    allowed = {"crc_signal", "counter_signal", "data_ids", "max_delta_counter"}
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ParameterError(src, f"{name}.{unknown[0]}", f"unknown key (allowed: "
                             f"{', '.join(sorted(allowed))})")
    for key in ("crc_signal", "counter_signal", "data_ids"):
        if key not in table:
            raise ParameterError(src, f"{name}.{key}", "is missing")
    ids = table["data_ids"]
    if not (isinstance(ids, list) and len(ids) == COUNTER_MODULO
            and all(isinstance(i, int) and 0 <= i <= 255 for i in ids)):
        raise ParameterError(src, f"{name}.data_ids", "must be 16 integers 0..255 "
                             "(profile 2 DataIDList)")
    delta = table.get("max_delta_counter", 2)
    if not (isinstance(delta, int) and 1 <= delta <= 14):
        raise ParameterError(src, f"{name}.max_delta_counter", f"value {delta!r} out of "
                             "range [1, 14]")
    return E2EConfig(message=name, crc_signal=table["crc_signal"],
                     counter_signal=table["counter_signal"], data_ids=tuple(ids),
                     max_delta_counter=delta)


class E2ESender:
    """Alive counter and CRC for one transmitted message."""

    def __init__(self, cfg: E2EConfig) -> None:
        self.cfg = cfg
        self.counter = 0

    def next_counter(self) -> int:
        """Counter value for the frame about to be encoded (0..15, then wraps)."""
        c = self.counter
        self.counter = (c + 1) % COUNTER_MODULO
        return c

    def seal(self, payload: bytes | bytearray) -> bytes:
        """Write the profile-2 CRC into byte 0 of an encoded payload."""
        body = bytes(payload[1:])
        return bytes((profile2_crc(body, self.cfg.data_ids[body[0] & 0x0F]),)) + body


class E2EReceiver:
    """Checks received payloads of one message: CRC, then the counter sequence."""

    def __init__(self, cfg: E2EConfig) -> None:
        self.cfg = cfg
        self.last_counter: int | None = None
        self.skipped = 0        # frames received but not checked since the last good one

    def check(self, payload: bytes) -> E2EStatus:
        counter = payload[1] & 0x0F
        if payload[0] != profile2_crc(bytes(payload[1:]), self.cfg.data_ids[counter]):
            return E2EStatus.CRC_ERROR
        last = self.last_counter
        self.last_counter = counter
        if last is None:
            return E2EStatus.OK                        # first frame (or after a reset)
        skipped = self.skipped
        allowed = self.cfg.max_delta_counter
        if skipped:
            self.skipped = 0
            allowed += skipped
            if allowed >= COUNTER_MODULO - 1:
                return E2EStatus.OK                    # any counter can follow that many
        delta = (counter - last) % COUNTER_MODULO
        if delta == 0:
            return E2EStatus.REPEATED
        if delta > allowed:
            return E2EStatus.WRONG_SEQUENCE
        return E2EStatus.OK

    def skip(self, n: int) -> None:
        """``n`` frames were received but deliberately not checked (the server keeps
        only each message's newest frames of a tick): the next counter may jump by up
        to ``n`` more than ``max_delta_counter``. (Not a lower bound: some of the
        skipped frames may have been corrupt ones that did not advance the sender's
        counter.)"""
        self.skipped += n

    def reset(self) -> None:
        """Forget the counter history (after a timeout the sender may have restarted)."""
        self.last_counter = None
        self.skipped = 0
