"""Cost of the full plant per 1 ms tick: jitted vs. JIT disabled, real-time factor.

Each figure comes from a fresh process (so JIT and interpreter runs don't share
anything): the whole plant (engine with 6 cylinders, P1 motor, clutch, hydraulics,
4 rails, synchronizers, driveline, tyres, vehicle) accelerating in 3rd gear at
full throttle with line pressure on, at the parameter file's substep.

  jit    - best of 5 runs of 5 000 ticks
  nojit  - NUMBA_DISABLE_JIT=1, 20 ticks
  substeps - the same jitted run at 5, 10 and 40 substeps per tick, for the
             convergence study's trade-off (tests/plant/test_convergence.py)

Targets (issue 3): under 50 us per tick (20x headroom in 1 ms), offline
real-time factor at least 100.

    .venv/bin/python benchmarks/bench_plant.py
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time


def worker(mode: str, substeps: int | None) -> dict:
    from plant.plant import OperatingPoint, Plant

    pl = Plant(substeps=substeps)
    pl.initialize(OperatingPoint(gear=3, vehicle_speed=25.0, throttle=1.0))
    pl.set_inputs(throttle=1.0, line_valve=1.0, valve_c_plus=0.3)
    pl.step(5)
    n, runs = (5000, 5) if mode == "jit" else (20, 1)
    best = float("inf")
    for _ in range(runs):
        t = time.perf_counter()
        pl.step(n)
        best = min(best, time.perf_counter() - t)
    return {"us_per_tick": best / n * 1e6, "substeps": pl.n_sub}


def spawn(mode: str, substeps: int | None = None, env_extra: dict | None = None) -> dict:
    env = {**os.environ, **(env_extra or {})}
    cmd = [sys.executable, __file__, "--worker", mode, str(substeps or 0)]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    jit = spawn("jit")
    nojit = spawn("nojit", env_extra={"NUMBA_DISABLE_JIT": "1"})
    n = jit["substeps"]
    print(f"full plant, {n} substeps per 1 ms tick ({1000 / n:.0f} us substep)")
    print(f"{'':26s}{'jitted':>12s}{'JIT disabled':>16s}{'ratio':>9s}")
    print(f"{'us per tick':26s}{jit['us_per_tick']:12.1f}{nojit['us_per_tick']:16.0f}"
          f"{nojit['us_per_tick'] / jit['us_per_tick']:8.0f}x")
    print(f"{'real-time factor':26s}{1000 / jit['us_per_tick']:12.1f}"
          f"{1000 / nojit['us_per_tick']:16.3f}")
    print(f"{'headroom in a 1 ms tick':26s}{1000 / jit['us_per_tick']:11.1f}x")
    for k in (n // 4, n // 2, 2 * n):
        r = spawn("jit", k)
        print(f"{f'{k} substeps: us per tick':26s}{r['us_per_tick']:12.1f}"
              f"   real-time factor {1000 / r['us_per_tick']:.0f}")
    print(f"target < 50 us per tick: {'met' if jit['us_per_tick'] < 50 else 'NOT met'}; "
          f"real-time factor >= 100: {'met' if jit['us_per_tick'] <= 10 else 'NOT met'}")


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--worker":
        sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
        print(json.dumps(worker(sys.argv[2], int(sys.argv[3]) or None)))
    else:
        main()
