"""Plant tick cost and lockstep shift speed of two git revisions, side by side.

A refactor must not make the plant or the lockstep loop slower. This script checks
the base revision out into a temporary worktree and measures both trees the same
way, alternating between them (so a load that comes and goes on this shared
machine hits both alike), in fresh processes that import each tree's own code:

  tick      - us per 1 ms plant tick: 3rd gear, full throttle, line pressure on,
              best of 5 runs of 5 000 ticks (what bench_plant.py reports)
  lockstep  - real-time factor of the 1.3 s lockstep 1->2 upshift (plant server,
              ECU, TCU and driver on one virtual bus), best of 5 (bench_shift.py)

Only API both revisions share is used (Plant, OperatingPoint, ecu_tcu.system's
run_shift).

    .venv/bin/python benchmarks/compare_revisions.py [BASE [ROUNDS]]   # default BASE main~1
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

TICK = """
import time
from plant.plant import OperatingPoint, Plant
pl = Plant()
pl.initialize(OperatingPoint(gear=3, vehicle_speed=25.0, throttle=1.0))
pl.set_inputs(throttle=1.0, line_valve=1.0, valve_c_plus=0.3)
pl.step(5)
best = float("inf")
for _ in range(5):
    t = time.perf_counter()
    pl.step(5000)
    best = min(best, time.perf_counter() - t)
print(best / 5000 * 1e6)
"""

LOCKSTEP = """
from ecu_tcu.system import run_shift
run_shift(1, 2, "conventional", duration=0.2)
print(1.3 / min(run_shift(1, 2, "conventional", duration=1.3).wall_time for _ in range(5)))
"""


def measure(tree: Path, code: str) -> float:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run([sys.executable, "-c", code], cwd=tree, env=env, check=True,
                         capture_output=True, text=True).stdout
    return float(out.strip().splitlines()[-1])


def main(base: str = "main~1", rounds: int = 3) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        base_tree = Path(tmp) / "base"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q",
                        str(base_tree), base], check=True)
        try:
            results: dict[str, dict[str, list[float]]] = {
                "base": {"tick": [], "lockstep": []}, "this": {"tick": [], "lockstep": []}}
            trees = {"base": base_tree, "this": ROOT}
            for name in trees:             # compile both once, outside the measurement
                measure(trees[name], TICK)
            for _ in range(rounds):
                for name, tree in trees.items():
                    results[name]["tick"].append(measure(tree, TICK))
                    results[name]["lockstep"].append(measure(tree, LOCKSTEP))
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force",
                            str(base_tree)], check=False)
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True).stdout.strip()
    print(f"base = {base}, this = working tree at {head}; best of {rounds} rounds "
          "(alternating)")
    print(f"{'':34s}{'base':>10s}{'this':>10s}{'this/base':>11s}")
    b, t = min(results["base"]["tick"]), min(results["this"]["tick"])
    print(f"{'plant tick, us (lower is better)':34s}{b:10.2f}{t:10.2f}{t / b:10.3f}x")
    b, t = max(results["base"]["lockstep"]), max(results["this"]["lockstep"])
    print(f"{'lockstep real-time factor (higher)':34s}{b:10.2f}{t:10.2f}{t / b:10.3f}x")
    print("all rounds:", json.dumps(results))


if __name__ == "__main__":
    main(*(sys.argv[1:2] or ["main~1"]), *(int(a) for a in sys.argv[2:3]))
