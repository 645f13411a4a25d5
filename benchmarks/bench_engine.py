"""Cost of one engine substep: jitted vs. JIT disabled, and JIT compile time.

Runs itself in fresh processes so that each figure is measured alone:
  cold   - empty numba cache: import + compile + first call
  cached - same cache again: import + load from cache
  jit    - per-substep cost of the compiled kernel (6 cylinders, all torque parts,
           maps, delays, motor), best of 7 runs of 100 000 substeps
  nojit  - the same kernel interpreted (NUMBA_DISABLE_JIT=1), 2 000 substeps
Target (issue 2): under 1 us per substep jitted.

    .venv/bin/python benchmarks/bench_engine.py
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time


def worker(mode: str) -> dict:
    t0 = time.perf_counter()
    import numpy as np

    from plant import engine as E
    from plant.dyno import EngineCommand
    from plant.layout import size_of
    from plant.params import load_params
    from plant.units import RPM

    data = E.pack_engine(load_params())
    x = E.new_engine_state()
    E.engine_initialize(x, data, 4000 * RPM, 0.3)
    u = EngineCommand(throttle=0.3, retard=0.05, em_demand=0.2, eturbo=0.5).vector()
    out = np.zeros(size_of(E.EngineOut))
    E.engine_run(x, u, data.p, data.pe, data.tables, 2e-5, 1, False, out)
    first_call = time.perf_counter() - t0
    n = 100_000 if mode == "jit" else 2_000
    runs = 7 if mode == "jit" else 1
    best = float("inf")
    for _ in range(runs):
        t = time.perf_counter()
        E.engine_run(x, u, data.p, data.pe, data.tables, 2e-5, n, False, out)
        best = min(best, time.perf_counter() - t)
    return {"first_call_s": first_call, "us_per_substep": best / n * 1e6,
            "speed_rpm": x[E.EngineState.omega] / RPM}


def spawn(mode: str, env_extra: dict) -> dict:
    env = {**os.environ, **env_extra}
    res = subprocess.run([sys.executable, __file__, "--worker", mode], env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    with tempfile.TemporaryDirectory() as cache:
        cold = spawn("jit", {"NUMBA_CACHE_DIR": cache})
        cached = spawn("jit", {"NUMBA_CACHE_DIR": cache})
    nojit = spawn("nojit", {"NUMBA_DISABLE_JIT": "1"})
    print("engine substep (6 cylinders, maps, delays, turbo, P1 motor), dt = 20 us")
    print(f"{'':28s}{'jitted':>14s}{'JIT disabled':>16s}{'ratio':>10s}")
    print(f"{'us per substep':28s}{cached['us_per_substep']:14.3f}"
          f"{nojit['us_per_substep']:16.1f}"
          f"{nojit['us_per_substep'] / cached['us_per_substep']:10.0f}x")
    for khz in (20, 50):
        print(f"{f'us per 1 ms tick at {khz} kHz':28s}{cached['us_per_substep'] * khz:14.1f}"
              f"{nojit['us_per_substep'] * khz:16.0f}")
    print(f"{'import + first call, s':28s}{'cold cache':>14s}{'warm cache':>16s}")
    print(f"{'':28s}{cold['first_call_s']:14.2f}{cached['first_call_s']:16.2f}")
    ok = cached["us_per_substep"] < 1.0
    print(f"target < 1 us per substep jitted: {'met' if ok else 'NOT met'}")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--worker":
        sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
        print(json.dumps(worker(sys.argv[2])))
    else:
        main()
