"""Supervision of received control frames: what reaches the plant and what does not.

Frame-level screening (:class:`FrameScreen`): error and remote frames, unknown IDs,
extended-ID copies of known standard IDs, wrong length or FD flag: counted and
dropped. Frames with the IDs the plant sends from another node (an impostor, or an
echo of the plant's own frame the server did not recognise as one) are dropped and
counted apart, as ``own_id``; the server counts recognised echoes as ``own_echo``.

Message-level supervision (:class:`MessageSupervisor`), one per received message:

* timeout: no valid frame for ``timeout_factor`` x cycle time -> the message is
  *timed out*, its plant inputs get their substitute (fail-safe) values and a flag
  is set; it recovers after ``recover_after`` consecutive good frames;
* E2E: a CRC or counter failure -> the frame is not applied and counted; after
  ``invalid_after`` failures in a row the message is *E2E-invalid* (substitute
  values) until ``recover_after`` consecutive good frames;
* range: physical values outside the DBC [min, max] are clamped and counted; NaN
  cannot come out of an integer bit field, and never reaches the plant.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import can

from hil.e2e import E2EReceiver, E2EStatus
from hil.mapping import RxBinding

TIMEOUT_FACTOR = 3          # cycle times without a good frame: timed out (plant and nodes)
INVALID_AFTER = 5
RECOVER_AFTER = 2


@dataclass
class MessageSupervisor:
    """Timeout, E2E and recovery state of one received message."""

    binding: RxBinding
    timeout_factor: float = TIMEOUT_FACTOR
    invalid_after: int = INVALID_AFTER
    recover_after: int = RECOVER_AFTER

    def __post_init__(self) -> None:
        self.e2e = E2EReceiver(self.binding.e2e) if self.binding.e2e else None
        self.timeout = self.timeout_factor * self.binding.cycle
        self.last_good: float | None = None
        # never received: substitute values until the first good frames
        self.timed_out = True
        self.e2e_invalid = False
        self.good_streak = 0
        self.fail_streak = 0
        self.values: list[float] | None = None      # last applied physical values

    @property
    def usable(self) -> bool:
        return not (self.timed_out or self.e2e_invalid)

    def on_frame(self, now: float, data: bytes, counts: Counter) -> bool:
        """Check a frame of this message; True if its values may be applied."""
        if self.e2e is not None:
            status = self.e2e.check(data)
            if status is not E2EStatus.OK:
                counts["e2e_errors"] += 1
                counts[f"e2e_{status.value}"] += 1
                self.fail_streak += 1
                self.good_streak = 0
                if self.fail_streak >= self.invalid_after:
                    self.e2e_invalid = True
                    self.e2e.reset()   # recovery: the next two consecutive good frames
                return False
        self.fail_streak = 0
        self.good_streak += 1
        self.last_good = now
        if (self.timed_out or self.e2e_invalid) and self.good_streak >= self.recover_after:
            self.timed_out = False
            self.e2e_invalid = False
        return self.usable

    def skip(self, n: int) -> None:
        """``n`` frames of this message were received but not checked (over the
        server's per-tick budget): the E2E receiver widens its next counter window."""
        if self.e2e is not None:
            self.e2e.skip(n)

    def on_tick(self, now: float, counts: Counter) -> None:
        """Declare a timeout when no good frame arrived within the timeout."""
        if self.timed_out or self.last_good is None:
            return
        if now - self.last_good > self.timeout + 1e-9:
            self.timed_out = True
            self.good_streak = 0
            counts["timeouts"] += 1
            if self.e2e is not None:
                self.e2e.reset()        # the sender may restart its counter


class FrameScreen:
    """Frame-level checks before a frame reaches its message's supervisor."""

    def __init__(self, rx: dict[tuple[int, bool], RxBinding], own: set[tuple[int, bool]],
                 known: set[tuple[int, bool]]) -> None:
        self.rx = rx
        self.own = own
        self.known = known
        self.known_std = {fid for fid, ext in known if not ext}

    def classify(self, msg: can.Message, counts: Counter) -> RxBinding | None:
        """The binding of an acceptable frame, or None (counted by reason)."""
        if msg.is_error_frame or msg.is_remote_frame:
            counts["other_rejected"] += 1
            return None
        key = (msg.arbitration_id, bool(msg.is_extended_id))
        if key in self.own:
            counts["own_id"] += 1      # another node sends the plant's ID
            return None
        b = self.rx.get(key)
        if b is None:
            if msg.is_extended_id and msg.arbitration_id in self.known_std:
                counts["other_rejected"] += 1        # extended-ID copy of a known ID
            elif key in self.known:
                counts["not_for_plant"] += 1          # e.g. TCU<->ECU traffic
            else:
                counts["unknown_id"] += 1
            return None
        if len(msg.data) != b.codec.length or bool(msg.is_fd) != b.codec.is_fd:
            counts["bad_length"] += 1
            return None
        return b
