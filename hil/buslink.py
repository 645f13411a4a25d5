"""The server's hold on its bus: bus errors counted and reported, a lost bus reopened.

A python-can bus raises on receive or send for reasons the plant must survive:
a datagram that is not a frame (udp_multicast: ``CanOperationError`` "could not
unpack received message"), bus-off and error-passive reports, a full transmit
queue (``ENOBUFS``), an interface that went down or away (``ENETDOWN``,
``ENODEV``), a bus already shut down. All of them are ``can.CanError`` subclasses
or ``OSError``. :class:`BusLink` is what the server calls when one happens:

* every error is counted by *kind* (operation, exception class, errno name:
  ``"recv CanOperationError"``, ``"send CanOperationError ENOBUFS"``; a bounded
  set) and in the server's counters (``bus_errors``, ``rx_errors``, ``tx_errors``);
* it is logged rate-limited (:class:`RateLimitedLog`): the first error of a kind at
  once, then at most one line per kind and ``interval`` (1 s) with the count since;
* a bus that showed no sign of life for ``down_after`` seconds after an error (no
  frame received, no send that went out; the plant sends every tick, and an empty
  receive is no sign: a socketcan socket whose interface went down or was deleted
  just stays quiet) is shut down and reopened through the factory the server was
  given (``hil.bus.open_bus`` with the command's bus configuration, the one place
  buses are built), first after ``backoff[0]`` seconds, the wait doubling up to
  ``backoff[1]`` while opening fails or the reopened bus fails again; it is reset
  once a reopened bus has worked for ``down_after``. Without a factory the bus is
  kept and its errors are only counted.

While the bus is down the server neither receives nor sends: its input messages
time out (their substitute values) and the plant keeps stepping. Times are the
server's tick times (wall clock in real time, virtual in lockstep).
"""

from __future__ import annotations

import errno
import logging
import time
from collections import Counter
from collections.abc import Callable

import can

log = logging.getLogger(__name__)

BUS_ERRORS = (can.CanError, OSError)     # what a python-can bus raises on recv/send

DOWN_AFTER = 0.2            # s of nothing but errors: the bus is gone
BACKOFF = (0.1, 5.0)        # s: first reopen attempt, longest wait between attempts
LOG_INTERVAL = 1.0          # s: at most one log line per error kind this often


class RateLimitedLog:
    """At most one log line per kind and ``interval`` seconds, with the count since."""

    def __init__(self, logger: logging.Logger, level: int = logging.WARNING,
                 interval: float = LOG_INTERVAL,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.logger = logger
        self.level = level
        self.interval = interval
        self.clock = clock
        self._last: dict[str, float] = {}
        self._held: Counter = Counter()

    def report(self, kind: str, detail: object) -> None:
        """Count one event of ``kind``; log it unless one was logged within the
        interval. ``detail`` (an exception, a string) is only formatted when logged."""
        now = self.clock()
        last = self._last.get(kind)
        if last is not None and now - last < self.interval:
            self._held[kind] += 1
            return
        held = self._held.pop(kind, 0)
        self._last[kind] = now
        more = f" ({held} more since the last report)" if held else ""
        self.logger.log(self.level, "%s: %s%s", kind, _describe(detail), more)


def _describe(detail: object, limit: int = 200) -> str:
    """An error and its cause on one line, at most ``limit`` characters (a datagram's
    bytes can be in the cause's text)."""
    text = str(detail)
    if isinstance(detail, BaseException) and detail.__cause__ is not None:
        text = f"{text} ({detail.__cause__!r})"
    text = text.replace("\n", "\\n")
    return text if len(text) <= limit else text[:limit] + "..."


def error_kind(op: str, err: BaseException) -> str:
    """``"<op> <exception class>[ <errno name>]"``, the errno from the error or its cause."""
    code = None
    for e in (err, err.__cause__):
        number = e.errno if isinstance(e, OSError) else getattr(e, "error_code", None)
        if isinstance(number, int) and number:
            code = errno.errorcode.get(number, str(number))
            break
    name = type(err).__name__
    return f"{op} {name} {code}" if code else f"{op} {name}"


class BusLink:
    """The bus the server uses now, its error accounting and its reopening."""

    def __init__(self, bus: can.BusABC, counts: Counter,
                 factory: Callable[[], can.BusABC] | None = None, *,
                 down_after: float = DOWN_AFTER,
                 backoff: tuple[float, float] = BACKOFF,
                 log_interval: float = LOG_INTERVAL) -> None:
        self.bus: can.BusABC | None = bus
        self.counts = counts
        self.factory = factory
        self.down_after = down_after
        self.backoff = backoff
        self.kinds: Counter = Counter()         # error kind -> count
        self.reopens = 0
        self.failing_since: float | None = None  # first error of a run of nothing but errors
        self._wait = backoff[0]
        self._next_attempt = 0.0
        self._opened_at: float | None = None
        self._closed = False
        self._lost_at_close = False
        self._report = RateLimitedLog(log, interval=log_interval)

    @property
    def down(self) -> bool:
        return self.bus is None

    def error(self, op: str, err: BaseException, now: float) -> None:
        """A bus operation ("recv"/"send") raised ``err`` at tick time ``now``."""
        kind = error_kind(op, err)
        self.kinds[kind] += 1
        self.counts["bus_errors"] += 1
        self.counts["rx_errors" if op == "recv" else "tx_errors"] += 1
        if self.failing_since is None:
            self.failing_since = now
        self._report.report(f"bus {kind}", err)

    def malformed(self, what: str, now: float) -> None:
        """A receive returned a frame whose fields are not a frame's (udp_multicast
        passes any msgpack map through): counted and reported like a receive error."""
        kind = "recv malformed frame"
        self.kinds[kind] += 1
        self.counts["bus_errors"] += 1
        self.counts["rx_errors"] += 1
        self._report.report(f"bus {kind}", what)

    def maintain(self, now: float) -> None:
        """Once per tick, before receiving: take a failed bus down, reopen a down one."""
        if self.bus is not None:
            since = self.failing_since
            if since is None:
                if self._opened_at is not None and now - self._opened_at >= self.down_after:
                    self._wait = self.backoff[0]    # the reopened bus works: backoff reset
                    self._opened_at = None
                return
            if self.factory is None or now - since < self.down_after:
                return
            log.error("bus failing for %.3f s (every send raised, nothing received): "
                      "shutting it down, reopening in %.3g s", now - since, self._wait)
            self._shutdown()
            self._next_attempt = now + self._wait
            return
        if now < self._next_attempt:
            return
        try:
            bus = self.factory()
        except BUS_ERRORS as err:
            self._wait = min(2 * self._wait, self.backoff[1])
            self._next_attempt = now + self._wait
            self.kinds["open " + type(err).__name__] += 1
            self._report.report("bus reopen failed", f"{err}; next attempt in {self._wait:.3g} s")
            return
        self.bus = bus
        self.reopens += 1
        self.counts["bus_reopens"] += 1
        self.failing_since = None
        self._opened_at = now
        # until it has worked for down_after, a failure means the next wait is longer
        self._wait = min(2 * self._wait, self.backoff[1])
        log.warning("bus reopened (%d reopen(s) so far): %s", self.reopens, bus.channel_info)

    def _shutdown(self) -> None:
        bus, self.bus = self.bus, None
        self.failing_since = None
        try:
            bus.shutdown()
        except BUS_ERRORS as err:
            log.debug("shutting down the failed bus: %s", err)

    def close(self) -> None:
        """Shut the current bus down (end of the run)."""
        if not self._closed:
            self._closed = True
            self._lost_at_close = self.bus is None
        if self.bus is not None:
            self._shutdown()

    def summary(self) -> dict:
        """Errors by kind, reopens, and whether the bus was down (lost, not reopened)
        when the run ended."""
        return {"errors": dict(self.kinds), "reopens": self.reopens,
                "down": self._lost_at_close if self._closed else self.bus is None}
