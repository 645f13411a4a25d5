"""Run one controller node on a real bus in wall-clock time (``amt-hil ecu|tcu|driver``).

Shares the server's absolute-deadline clock; the node's own frames go out at their
DBC cycle times. Stops on SIGINT/SIGTERM or after the duration.
"""

from __future__ import annotations

import signal
from collections.abc import Callable

from hil.clock import RealTimeClock, freeze_gc

NODE_SPIN = 50e-6   # s: a controller node needs less precision than the plant server,
                    # and four spinning processes would starve a two-core machine


def run_realtime(step: Callable[[int, float], None], duration: float | None,
                 period: float = 1e-3) -> int:
    """Call step(k, t) every period until stopped; returns the number of ticks run."""
    stop = {"flag": False}

    def handler(*_):
        stop["flag"] = True

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)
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
