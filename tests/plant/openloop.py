"""A scripted 1->2 upshift used by the energy and convergence tests.

Not the reference TCU: fixed ramps for throttle, retard and clutch, and a plain
proportional positioner for the shift rails (valve current from the fork-position
error), the least a test needs to take gear 1 out and put gear 2 in reliably.
Gear 1 is rail A negative, gear 2 rail B negative.
"""

from __future__ import annotations

import numpy as np

from plant import signals as S
from plant.plant import OperatingPoint, Plant
from plant.units import KMH

# input -> (times in ms, values in SI), linear between points, held outside
RAMPS = {
    "throttle": ((0, 200, 300, 640, 720), (0.5, 0.5, 0.0, 0.0, 0.5)),
    "ignition_retard": ((0, 200, 300, 640, 700), (0.0, 0.0, 0.6, 0.6, 0.0)),
    "clutch_demand": ((0, 300, 420, 640, 780), (1.0, 1.0, 0.15, 0.15, 1.0)),
}
T_GEAR_OUT = 430            # ms: start pulling gear 1
K_POS = 400.0               # A/m: positioner gain (1 A at 2.5 mm error)
DURATION_MS = 1000


def _position(pl: Plant, rail: str, target: float, i_max: float = 1.0) -> None:
    """Proportional rail positioner: current on the chamber that pushes towards target."""
    err = target - pl.output(f"fork_{rail}")
    i = min(i_max, K_POS * abs(err) + 0.1)        # +0.1 A: the valves' dead band
    pl.set_input(f"valve_{rail}_plus", i if err > 0 else 0.0)
    pl.set_input(f"valve_{rail}_minus", i if err < 0 else 0.0)


def run_upshift(substeps: int | None = None, params=None) -> tuple[Plant, np.ndarray]:
    """Run the shift from gear 1 at 50 km/h, half throttle; returns plant and trace."""
    pl = Plant(params, substeps)
    pl.initialize(OperatingPoint(gear=1, vehicle_speed=50 * KMH, throttle=0.5))
    pl.set_input("line_valve", 1.0)
    trace = np.zeros((DURATION_MS, len(S.OUTPUTS)))
    phase = "drive"
    end_b = -pl.params.transmission.end_position
    for k in range(DURATION_MS):
        for name, (t, v) in RAMPS.items():
            pl.set_input(name, float(np.interp(k, t, v)))
        if phase == "drive" and k >= T_GEAR_OUT:
            phase = "out"
        if phase == "out":
            _position(pl, "a", 0.0)
            if abs(pl.output("fork_a")) < 0.5e-3:
                pl.set_inputs(valve_a_plus=0.0, valve_a_minus=0.0)
                phase = "in"
        elif phase == "in":
            _position(pl, "b", end_b)
            if pl.output("engaged_gear") == 2:
                phase = "hold"
        elif phase == "hold":
            pl.set_inputs(valve_b_minus=0.3, valve_b_plus=0.0)
        pl.step(1, trace[k:k + 1])
    return pl, trace


def column(trace: np.ndarray, name: str) -> np.ndarray:
    return trace[:, S.OUTPUT_INDEX[name]]
