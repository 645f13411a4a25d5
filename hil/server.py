"""The HIL plant server: the plant behind a CAN bus, one tick per millisecond.

One tick (DESIGN.md, "Data flow of one 1 ms tick")::

    bus.recv (bounded drain) -> screen (ids, length, flags) -> E2E + supervision
    -> decode, clamp to the DBC range, units to SI -> plant inputs
    -> plant.step(1 tick) -> frames due by their cycle time: encode, counter + CRC
    -> bus.send(timeout=0)
    then, off the latency-critical path: the tick's received and sent frames -> recorder

The same :meth:`PlantServer.tick` runs under the wall clock (HIL) and the virtual
clock (lockstep: tests, faster-than-real-time runs); nothing else differs, so the
lockstep tests speak for the HIL loop. Given the same received frames, lockstep
runs produce bit-identical plant frames.
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import can
import numpy as np

from hil.clock import RealTimeClock, VirtualClock, freeze_gc
from hil.e2e import E2ESender
from hil.errors import ServerAbort
from hil.mapping import SERVER_COUNTERS, Contract, TxBinding
from hil.supervision import TIMEOUT_FACTOR, FrameScreen, MessageSupervisor
from plant import signals as S
from plant.plant import Plant

log = logging.getLogger(__name__)

STATS_TICKS = 1 << 17          # ring of per-tick compute times and lateness (131 s)


@dataclass
class ServerConfig:
    max_overruns: int | None = None     # abort after more late ticks than this
    max_catchup: int = 5                # ticks run back-to-back to catch up, then skip
    rx_per_tick: int = 64               # frames processed per tick
    rx_discard_limit: int = 1024        # further pending frames dropped per tick (counted)
    timeout_factor: float = TIMEOUT_FACTOR


class _TxFrame:
    """State of one transmitted message: values, counter, phase in its cycle."""

    def __init__(self, b: TxBinding, phase: int, getters: dict[str, Callable[[], float]]):
        self.b = b
        self.phase = phase
        self.values = list(b.codec.initial)
        self.sender = E2ESender(b.e2e) if b.e2e else None
        self.server = [(pos, getters[name], f) for pos, name, f in b.server_sources]


class PlantServer:
    """Runs a :class:`Plant` behind a CAN bus according to a :class:`Contract`."""

    def __init__(self, plant: Plant, bus: can.BusABC, contract: Contract,
                 clock: RealTimeClock | VirtualClock, recorder=None,
                 config: ServerConfig | None = None, trace=None) -> None:
        """recorder: a :class:`hil.recorder.Recorder` for the frames; trace: a
        :class:`hil.plant_trace.PlantTrace` for every tick's plant outputs and inputs."""
        self.plant = plant
        self.bus = bus
        self.contract = contract
        self.clock = clock
        self.recorder = recorder
        self.trace = trace
        self._tick_wall = 0.0                   # time.time() at the tick's start
        self.config = config or ServerConfig()
        self.counts: Counter = Counter()
        self.supervisors = {k: MessageSupervisor(b, timeout_factor=self.config.timeout_factor)
                            for k, b in contract.rx.items()}
        self.screen = FrameScreen(contract.rx, contract.tx_ids, set(contract.codec.by_id))
        self.ticks = 0
        self.overruns = 0
        self.skipped_ticks = 0
        self.worst_lateness = 0.0
        self.compute = np.zeros(STATS_TICKS)    # s, receive .. last send (frames out)
        self.busy = np.zeros(STATS_TICKS)       # s, the whole tick, logging included
        self.lateness = np.zeros(STATS_TICKS)
        self._to_log: list[can.Message] = []    # this tick's frames, in bus order
        self.flags: Counter = Counter()         # per-message "clamped" flags
        getters = self._server_getters()
        self.tx = [_TxFrame(b, i % b.cycle_ticks, getters) for i, b in enumerate(contract.tx)]
        for idx, v in contract.fixed.items():
            self.plant.u[idx] = v
        self._stop = False
        self._apply_substitutes(force=True)

    # --- server fields of the status frame -------------------------------------
    def _server_getters(self) -> dict[str, Callable[[], float]]:
        g: dict[str, Callable[[], float]] = {
            "sim_time": lambda: self.plant.time,
            "overruns": lambda: float(self.overruns),
            "worst_lateness": lambda: self.worst_lateness,
        }
        for c in SERVER_COUNTERS:
            g[f"count.{c}"] = (lambda c=c: float(self.counts[c]))
        for sup in self.supervisors.values():
            name = sup.binding.codec.name
            g[f"rx_timeout.{name}"] = (lambda s=sup: float(s.timed_out))
            g[f"e2e_invalid.{name}"] = (lambda s=sup: float(s.e2e_invalid))
        return g

    # --- one tick -----------------------------------------------------------------
    def tick(self, now: float) -> None:
        """Receive, supervise, step the plant one tick, transmit what is due, log."""
        self.exchange(now)
        self.write_log()

    def exchange(self, now: float) -> None:
        """The latency-critical part of a tick: frames in, plant step, frames out."""
        if self.trace is not None:
            self._tick_wall = time.time()
        self._receive(now)
        for sup in self.supervisors.values():
            sup.on_tick(now, self.counts)
        self._apply_substitutes()
        self.plant.step(1)
        self._transmit(now)
        self.ticks += 1

    def write_log(self) -> None:
        """Hand the tick's frames to the recorder (and the plant's state to the trace),
        after they went out: formatting log lines and flushing them to disk must not
        delay the plant's frames."""
        if self.trace is not None and self._tick_wall:
            self.trace.record(self._tick_wall, self.plant.y, self.plant.u)
            self._tick_wall = 0.0
        if self.recorder is None:
            return
        for msg in self._to_log:
            self.recorder.log(msg)
        self._to_log.clear()
        self.recorder.maybe_flush(time.monotonic())

    def _receive(self, now: float) -> None:
        cfg = self.config
        for _ in range(cfg.rx_per_tick):
            msg = self.bus.recv(timeout=0)
            if msg is None:
                return
            self._on_frame(msg, now)
        for _ in range(cfg.rx_discard_limit):      # a flood: drop, count, stay on time
            if self.bus.recv(timeout=0) is None:
                return
            self.counts["rx_overflow"] += 1

    def _on_frame(self, msg: can.Message, now: float) -> None:
        b = self.screen.classify(msg, self.counts)
        if self.recorder is not None and (msg.arbitration_id, bool(msg.is_extended_id)) \
                not in self.screen.own:
            self._log(msg, now)
        if b is None:
            return
        self.counts["rx_frames"] += 1
        sup = self.supervisors[(b.codec.frame_id, b.codec.is_extended)]
        data = bytes(msg.data)
        if not sup.on_frame(now, data, self.counts):
            return
        values = b.codec.decode(data)
        lo, hi = b.codec.minimum, b.codec.maximum
        u = self.plant.u
        for pos, idx, factor in b.targets:
            v = values[pos]
            if not lo[pos] <= v <= hi[pos]:
                v = min(hi[pos], max(lo[pos], v))
                self.counts["clamped"] += 1
                self.flags[f"clamped.{b.codec.name}.{b.codec.names[pos]}"] += 1
            u[idx] = v * factor

    def _apply_substitutes(self, force: bool = False) -> None:
        """Fail-safe values for messages that are timed out or E2E-invalid."""
        u = self.plant.u
        for sup in self.supervisors.values():
            if force or not sup.usable:
                b = sup.binding
                for (pos, idx, factor), sub in zip(b.targets, b.substitute):
                    u[idx] = sub * factor

    def _transmit(self, now: float) -> None:
        y = self.plant.y
        for f in self.tx:
            if self.ticks % f.b.cycle_ticks != f.phase:
                continue
            mc = f.b.codec
            vals = f.values
            for pos, idx, factor in f.b.plant_sources:
                vals[pos] = _clip(y[idx] * factor, mc.minimum[pos], mc.maximum[pos])
            for pos, get, factor in f.server:
                vals[pos] = _clip(get() * factor, mc.minimum[pos], mc.maximum[pos])
            if f.sender is not None:
                vals[f.b.counter_pos] = f.sender.next_counter()
                data = f.sender.seal(mc.encode(vals))
            else:
                data = mc.encode(vals)
            msg = mc.frame(data, self._stamp(now))
            try:
                self.bus.send(msg, timeout=0)
                self.counts["tx_frames"] += 1
            except can.CanError as err:           # ENOBUFS, full queue: never block
                self.counts["tx_dropped"] += 1
                log.debug("send dropped %s: %s", mc.name, err)
            if self.recorder is not None:
                self._to_log.append(msg)

    def _stamp(self, now: float) -> float:
        """Frame timestamp: wall time under the real-time clock, sim time in lockstep."""
        return time.time() if self.clock.realtime else now

    def _log(self, msg: can.Message, now: float) -> None:
        if not self.clock.realtime:
            msg.timestamp = now                    # deterministic logs in lockstep
        self._to_log.append(msg)

    # --- loop ---------------------------------------------------------------------
    def stop(self) -> None:
        """Ask the loop to end after the current tick (signal handlers call this)."""
        self._stop = True

    def run(self, duration: float | None = None) -> None:
        """Tick until stop(), the duration (s of plant time) or too many overruns."""
        n_max = math.inf if duration is None else round(duration / self.clock.period)
        freeze_gc()                 # ~20 ms: before the first deadline, not after it
        self.clock.start()
        try:
            while not self._stop and self.ticks < n_max:
                t = self.clock.wait()
                if t is None:       # a stepped clock's end of run (hil/sync_step.py)
                    break
                start = time.perf_counter()
                self.exchange(t.now)
                frames_out = time.perf_counter()
                self.write_log()
                self._account(t, frames_out - start, time.perf_counter() - start)
        finally:
            self.write_log()        # frames of a tick an error cut short are still logged

    def _account(self, t, compute: float, busy: float) -> None:
        k = (self.ticks - 1) % STATS_TICKS
        self.compute[k] = compute
        self.busy[k] = busy
        self.lateness[k] = t.lateness
        self.worst_lateness = max(self.worst_lateness, t.lateness)
        if t.behind >= 1:
            self.overruns += 1
            if t.behind > self.config.max_catchup:
                self.skipped_ticks += t.behind
                self.clock.resync()
            limit = self.config.max_overruns
            if limit is not None and self.overruns > limit:
                raise ServerAbort(f"{self.overruns} overruns exceed --max-overruns {limit} "
                                  f"(worst lateness {self.worst_lateness * 1e3:.2f} ms)")

    # --- reporting ------------------------------------------------------------------
    def summary(self) -> dict:
        n = min(self.ticks, STATS_TICKS)
        comp = self.compute[:n] * 1e6
        busy = self.busy[:n] * 1e6
        late = self.lateness[:n] * 1e6
        out = {
            "ticks": self.ticks, "sim_time_s": self.plant.time,
            "overruns": self.overruns, "skipped_ticks": self.skipped_ticks,
            "worst_lateness_ms": self.worst_lateness * 1e3,
            "counts": dict(self.counts),
            "messages": {s.binding.codec.name: {"timed_out": s.timed_out,
                                                "e2e_invalid": s.e2e_invalid}
                         for s in self.supervisors.values()},
            "clamped_signals": dict(self.flags),
            "plant_faults": [name for bit, name in S.FAULT_NAMES.items()
                             if int(self.plant.output("fault_flags")) & bit],
        }
        if n:
            qs = (("p50", 50), ("p99", 99), ("p99.9", 99.9), ("max", 100))
            out["tick_compute_us"] = {q: float(np.percentile(comp, p)) for q, p in qs}
            out["tick_busy_us"] = {q: float(np.percentile(busy, p)) for q, p in qs}
            out["lateness_us"] = {q: float(np.percentile(late, p)) for q, p in qs}
        return out


def _clip(v: float, lo: float, hi: float) -> float:
    if v != v:                                   # NaN from the plant: never on the bus
        return lo if lo > -math.inf else 0.0
    return lo if v < lo else hi if v > hi else v
