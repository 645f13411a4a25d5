"""A whole 1->2 upshift: lockstep speed, and what each node costs in wall-clock mode.

1. Lockstep (one process, virtual bus): plant server + ECU + TCU + driver run a
   1.3 s upshift; printed: wall time and real-time factor (best of 5 untimed runs),
   then the share of each node (driver, ECU, TCU, plant server) from a run that
   times their steps.
2. Wall clock (four processes on udp_multicast, as in the cross-process test): the
   CPU time each process used over the run (os.wait4 rusage), as a share of one core.
   The script runs itself in a private network namespace (tools/private_network.py)
   so the multicast stays on this machine.

Target (issue 5): lockstep at least 20x faster than real time.

    .venv/bin/python benchmarks/bench_shift.py
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

import private_network  # noqa: E402

from ecu_tcu import nodes as N  # noqa: E402
from ecu_tcu.system import run_shift  # noqa: E402
from hil import server as HS  # noqa: E402


def lockstep_speed(runs: int = 5) -> tuple[float, float]:
    """(simulated s, best wall s) of the 1.3 s shift, untimed nodes (no wrappers)."""
    run_shift(1, 2, "conventional", duration=0.2)          # JIT caches loaded
    best = min(run_shift(1, 2, "conventional", duration=1.3).wall_time for _ in range(runs))
    return 1.3, best


def lockstep() -> tuple[float, float, dict[str, float]]:
    """The same run with each node's step timed (the timing adds its own cost)."""
    spent: dict[str, float] = {"driver": 0.0, "ECU": 0.0, "TCU": 0.0, "plant server": 0.0}
    originals = {}

    def timed(cls, attr, key):
        fn = getattr(cls, attr)
        originals[(cls, attr)] = fn

        def wrapper(self, *a, **kw):
            t = time.perf_counter()
            r = fn(self, *a, **kw)
            spent[key] += time.perf_counter() - t
            return r
        setattr(cls, attr, wrapper)

    run_shift(1, 2, "conventional", duration=0.2)          # JIT caches loaded
    timed(N.DriverNode, "step", "driver")
    timed(N.EcuNode, "step", "ECU")
    timed(N.TcuNode, "step", "TCU")
    timed(HS.PlantServer, "tick", "plant server")
    try:
        r = run_shift(1, 2, "conventional", duration=1.3)
    finally:
        for (cls, attr), fn in originals.items():
            setattr(cls, attr, fn)
    sim = r.t[-1] + 1e-3
    return sim, r.wall_time, spent


def wall_clock(seconds: float = 8.0) -> dict[str, float]:
    ch = "239.76.1.1"
    bus = ["--interface", "udp_multicast", "--channel", ch]
    cli = [sys.executable, "-m", "hil.cli"]
    with tempfile.TemporaryDirectory() as d:
        scen = ROOT / "scenarios" / "driver_upshift.toml"
        cmds = {"plant server": cli + ["serve", *bus, "--gear", "1", "--speed", "30",
                                       "--duration", str(seconds + 4)],
                "ECU": cli + ["ecu", *bus, "--duration", str(seconds)],
                "TCU": cli + ["tcu", *bus, "--duration", str(seconds), "--no-auto",
                              "--history", str(Path(d) / "h.json")],
                "driver": cli + ["driver", str(scen), *bus, "--duration", str(seconds - 3)]}
        procs = {}
        for name, cmd in cmds.items():
            procs[name] = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL,
                                           stderr=subprocess.DEVNULL)
            time.sleep(1.0 if name != "TCU" else 2.0)
        shares = {}
        for name, p in procs.items():
            _, _, ru = os.wait4(p.pid, 0)
            wall = float(cmds[name][cmds[name].index("--duration") + 1])
            shares[name] = (ru.ru_utime + ru.ru_stime) / wall
    return shares


def main() -> None:
    private_network.reexec_inside()   # udp_multicast stays on this machine
    sim, wall = lockstep_speed()
    print(f"lockstep 1->2 upshift: {sim:.2f} s simulated in {wall:.3f} s wall time (best of "
          f"5), real-time factor {sim / wall:.1f} (target >= 20: "
          f"{'met' if sim / wall >= 20 else 'NOT met'})")
    sim, _, spent = lockstep()
    total = sum(spent.values())
    print(f"{'node (timed run)':16s}{'us per tick':>12s}{'share':>8s}")
    for k, v in spent.items():
        print(f"{k:16s}{v / (sim / 1e-3) * 1e6:12.1f}{100 * v / total:7.0f} %")
    shares = wall_clock()
    print("\nwall clock, four processes on udp_multicast: CPU time / run time")
    for k, v in shares.items():
        print(f"{k:16s}{100 * v:7.0f} % of one core (incl. start-up and spin-waiting)")


if __name__ == "__main__":
    main()
