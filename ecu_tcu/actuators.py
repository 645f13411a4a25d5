"""TCU actuator loops: shift-rail positioner and clutch slip control.

The TCU only sees sensor frames (fork positions at 1 ms, shaft speeds) and only
commands valve currents and a clutch position demand, as a real TCU does.
"""

from __future__ import annotations

from dataclasses import dataclass

DEAD_BAND_A = 0.1       # A: valve current below which no pressure builds (valve curve)
I_MAX = 1.0             # A: full valve current


@dataclass
class RailPositioner:
    """PD position loop of one double-acting shift rail: current on the chamber that
    pushes towards the target, the other chamber vented."""

    kp: float = 450.0           # A/m: 1 A at ~2 mm error
    kd: float = 4.0             # A/(m/s): damps the approach to neutral
    i_max: float = I_MAX
    last_x: float | None = None

    def currents(self, x: float, target: float, dt: float) -> tuple[float, float]:
        """(minus-chamber, plus-chamber) currents in A for position x (m): the PD
        output plus the valve's dead band, at most i_max."""
        v = 0.0 if self.last_x is None else (x - self.last_x) / dt
        self.last_x = x
        u = self.kp * (target - x) - self.kd * v
        i = min(self.i_max, DEAD_BAND_A + abs(u)) if abs(u) > 1e-6 else 0.0
        return (i, 0.0) if u < 0 else (0.0, i)


@dataclass
class ClutchIn:
    """Clutch-in after a shift: from the bite point the demand rises at a rate that
    grows as the slip falls (a proportional term on the remaining slip), and the
    clutch closes fully once the slip is inside the lock band. Smooth torque build-up
    with slip, then lock-up without a torque step."""

    bite: float = 0.22          # fraction of travel where torque starts (clamp curve)
    ramp: float = 2.5           # 1/s: base rate from the bite point
    gain: float = 0.25          # 1/s per rad/s below slip_ref: faster as slip vanishes
    slip_ref: float = 40.0      # rad/s
    lock_slip: float = 3.0      # rad/s: below this, close fully
    demand: float = 0.0

    def start(self, demand: float) -> None:
        """Begin at the present demand, at least at the bite point."""
        self.demand = max(self.bite, demand)

    def step(self, slip: float, dt: float) -> float:
        """Next clutch position demand (0..1) for slip = engine - input speed (rad/s)."""
        if abs(slip) < self.lock_slip:
            self.demand = 1.0
        else:
            rate = self.ramp + self.gain * max(0.0, self.slip_ref - abs(slip))
            self.demand = min(1.0, self.demand + rate * dt)
        return self.demand
