"""Run one controller node on a real bus (``amt-hil ecu|tcu|driver``): in wall-clock
time, or stepped by a test master (``--sync``).

Wall clock: shares the server's absolute-deadline clock; the node's own frames go out
at their DBC cycle times. Stepped (:func:`run_stepped`): one step per ``TESTER_Step``
addressed to the node, at simulated time k x period (:mod:`hil.sync_step`). Stops on
SIGINT/SIGTERM, after the duration or (stepped) on the master's End.
"""

from __future__ import annotations

import signal
from collections.abc import Callable

from hil.clock import RealTimeClock, freeze_gc
from hil.sync_step import SyncPort

NODE_SPIN = 50e-6   # s: a controller node needs less precision than the plant server,
                    # and four spinning processes would starve a two-core machine


def _stop_on_signals() -> dict[str, bool]:
    stop = {"flag": False}

    def handler(*_):
        stop["flag"] = True

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)
    return stop


def run_realtime(step: Callable[[int, float], None], duration: float | None,
                 period: float = 1e-3) -> int:
    """Call step(k, t) every period until stopped; returns the number of ticks run."""
    stop = _stop_on_signals()
    clock = RealTimeClock(period, spin=NODE_SPIN)
    n_max = None if duration is None else round(duration / period)
    freeze_gc()                     # ~20 ms: before the first deadline, not after it
    clock.start()
    k = 0
    while not stop["flag"] and (n_max is None or k < n_max):
        t = clock.wait()
        step(k, t.now)
        if t.behind > 5:
            clock.resync()
        k += 1
    return k


def run_stepped(step: Callable[[int, float], None], port: SyncPort, duration: float | None,
                period: float = 1e-3) -> int:
    """Call step(k, k x period) once per Step k of the test master, with the frames
    received before it (the node's bus is ``port.gate``), then answer; until End,
    SIGINT/SIGTERM or the duration. Returns the number of steps run."""
    stop = _stop_on_signals()
    n_max = None if duration is None else round(duration / period)
    freeze_gc()
    n = 0
    while n_max is None or n < n_max:
        k = port.receive(lambda: stop["flag"])
        if k is None:
            break
        port.release()
        step(k, k * period)
        port.done(k)
        n += 1
    return n
