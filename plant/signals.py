"""The plant's named inputs and outputs: one registry, SI units.

Each :class:`Signal` has a name, an SI unit, a physical range and a description;
its index in the plant's input or output vector comes from the registry order,
as a member of the :data:`Input` and :data:`Output` layouts, so kernels write
``u[Input.throttle]`` rather than ``u[0]``. The CAN server maps these names to DBC
signals (the DBC does the scaling to rpm, %, mA on the bus).

Inputs are clipped to their range and NaN is replaced by the signal's default
before they reach the physics (:func:`sanitize_inputs`, first thing in every tick).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plant.jit import kernel
from plant.layout import N_FACES_MAX, N_RAILS, state_layout
from plant.units import DEG

RAILS = ("a", "b", "c", "d")
assert len(RAILS) == N_RAILS


@dataclass(frozen=True)
class Signal:
    name: str
    unit: str
    lo: float
    hi: float
    description: str
    default: float = 0.0


def _valve_inputs() -> list[Signal]:
    out = []
    for r in RAILS:
        for side, word in (("minus", "negative"), ("plus", "positive")):
            out.append(Signal(f"valve_{r}_{side}", "A", 0.0, 1.2,
                              f"rail {r.upper()} valve current, {word} chamber"))
    return out


INPUTS: tuple[Signal, ...] = (
    Signal("throttle", "1", 0.0, 1.0, "throttle demand (ECU)"),
    Signal("ignition_retard", "rad", 0.0, 60 * DEG, "ignition retard from base timing (ECU)"),
    Signal("ignition_cut", "1", 0.0, 6.0, "cylinders cut per 6 firings (ECU)"),
    Signal("emotor_demand", "1", -1.0, 1.0, "P1 motor torque demand, fraction of available (ECU)"),
    Signal("eturbo_assist", "1", 0.0, 1.0, "electric turbo assist (ECU)"),
    Signal("wastegate", "1", 0.0, 1.0, "wastegate opening (ECU)"),
    Signal("clutch_demand", "1", 0.0, 1.0, "clutch position demand, fraction of travel at full clamp (TCU)"),
    Signal("line_valve", "A", 0.0, 1.2, "line-pressure regulating valve current (TCU)"),
    *_valve_inputs(),
    Signal("brake", "1", 0.0, 1.0, "brake pedal, fraction of maximum brake torque (driver)"),
    Signal("grade", "1", -0.3, 0.3, "road grade, rise over run (driver/test bench)"),
)


def _rail_outputs() -> list[Signal]:
    out = [Signal(f"fork_{r}", "m", -0.01, 0.01, f"rail {r.upper()} sleeve position") for r in RAILS]
    for r in RAILS:
        for side in ("minus", "plus"):
            out.append(Signal(f"pressure_{r}_{side}", "Pa", 0.0, 1e7,
                              f"rail {r.upper()} {side} chamber pressure"))
    return out


OUTPUTS: tuple[Signal, ...] = (
    Signal("time", "s", 0.0, 1e9, "plant time since initialize"),
    Signal("crank_angle", "rad", 0.0, 4 * math.pi, "crank angle, 0 = cylinder 1 gas-exchange TDC"),
    Signal("engine_speed", "rad/s", 0.0, 1200.0, "crankshaft speed, instantaneous"),
    Signal("engine_speed_avg", "rad/s", 0.0, 1200.0, "crankshaft speed averaged over 720 deg"),
    Signal("engine_torque", "N*m", -3000.0, 6000.0, "engine crank torque, cylinder-resolved, incl. friction"),
    Signal("engine_torque_mean", "N*m", -500.0, 1500.0, "engine effective torque, cycle mean"),
    Signal("emotor_torque", "N*m", -500.0, 500.0, "P1 motor torque at the crank"),
    Signal("turbo_torque", "N*m", 0.0, 1000.0, "turbo share of the indicated torque"),
    Signal("clutch_torque", "N*m", -3000.0, 3000.0, "torque through the clutch"),
    Signal("clutch_primary_speed", "rad/s", 0.0, 1200.0, "clutch primary (basket) speed"),
    Signal("clutch_secondary_speed", "rad/s", -100.0, 1200.0, "clutch secondary (hub) speed"),
    Signal("clutch_position", "1", 0.0, 1.0, "clutch actuator travel"),
    Signal("clutch_clamp_force", "N", 0.0, 1e5, "clamp force on the first face (pressure plate)"),
    *[Signal(f"clamp_force_{k + 1}", "N", 0.0, 1e5, f"clamp force of plate pair {k + 1}")
      for k in range(N_FACES_MAX)],
    *[Signal(f"face_torque_{k + 1}", "N*m", -1e3, 1e3, f"torque of plate pair {k + 1}")
      for k in range(N_FACES_MAX)],
    Signal("input_shaft_speed", "rad/s", -100.0, 1200.0, "gearbox input shaft speed"),
    Signal("output_shaft_speed", "rad/s", -100.0, 1200.0, "gearbox output shaft speed"),
    *_rail_outputs(),
    Signal("line_pressure", "Pa", 0.0, 1e7, "hydraulic line pressure"),
    Signal("engaged_gear", "1", 0.0, 7.0, "gear whose dog teeth are engaged (0 = none)"),
    Signal("wheel_speed_rl", "rad/s", -50.0, 400.0, "rear left wheel speed"),
    Signal("wheel_speed_rr", "rad/s", -50.0, 400.0, "rear right wheel speed"),
    Signal("vehicle_speed", "m/s", -10.0, 100.0, "vehicle speed"),
    Signal("vehicle_accel", "m/s^2", -20.0, 20.0, "vehicle longitudinal acceleration"),
    Signal("driveshaft_torque", "N*m", -5000.0, 5000.0, "torque of one driveshaft"),
    Signal("sync_slip", "rad/s", -1000.0, 1000.0, "slip of the synchronizer in contact (idler - hub)"),
    Signal("sync_torque", "N*m", -2000.0, 2000.0, "cone torque of the synchronizer in contact"),
    Signal("dog_torque", "N*m", -1e4, 1e4, "torque through the engaged dog teeth (output side)"),
    Signal("energy_clutch", "J", 0.0, 1e9, "energy dissipated in the clutch since initialize"),
    Signal("energy_sync", "J", 0.0, 1e9, "energy dissipated in the synchronizers"),
    Signal("fault_flags", "1", 0.0, 65535.0, "plant fault bits (plant.signals.FAULT_*)"),
)

# fault bits in the fault_flags output
FAULT_INTERLOCK = 1      # a second rail was pushed out of neutral: blocked by the interlock
FAULT_ENGINE_STALL = 2   # engine speed fell to zero while fired
FAULT_OVERSPEED = 4      # engine above 110 % of the rev limit or input shaft overspeed
FAULT_DOG_CLASH = 8      # dog teeth met at a slip above the clash limit
FAULT_LOW_LINE_PRESSURE = 16  # line pressure below 50 % of its setpoint for > 100 ms

FAULT_NAMES = {FAULT_INTERLOCK: "interlock", FAULT_ENGINE_STALL: "engine_stall",
               FAULT_OVERSPEED: "overspeed", FAULT_DOG_CLASH: "dog_clash",
               FAULT_LOW_LINE_PRESSURE: "low_line_pressure"}

Input = state_layout("Input", ((s.name, 1) for s in INPUTS))
Output = state_layout("Output", ((s.name, 1) for s in OUTPUTS))
INPUT_INDEX = {s.name: i for i, s in enumerate(INPUTS)}
OUTPUT_INDEX = {s.name: i for i, s in enumerate(OUTPUTS)}
INPUT_LO = np.array([s.lo for s in INPUTS])
INPUT_HI = np.array([s.hi for s in INPUTS])
INPUT_DEFAULT = np.array([s.default for s in INPUTS])


def input_signal(name: str) -> Signal:
    return INPUTS[INPUT_INDEX[name]]


def output_signal(name: str) -> Signal:
    return OUTPUTS[OUTPUT_INDEX[name]]


@kernel
def sanitize_inputs(u: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                    default: np.ndarray) -> None:
    """Clip inputs to their registry range [lo, hi] in place; NaN/inf become default."""
    for i in range(u.shape[0]):
        v = u[i]
        if not math.isfinite(v):
            u[i] = default[i]
        else:
            u[i] = min(hi[i], max(lo[i], v))
