"""Shift strategies: the phase sequences of thesis chapter 6 (Figs. 36-39).

A strategy is a list of phases; each phase computes the TCU's commands for one tick
and says when it is done. The :class:`ecu_tcu.tcu.Tcu` runs them, supervises their
time limits and aborts into the safe state on faults.

* **conventional** (Fig. 36): clutch opens while the engine torque is cut (throttle,
  spark, negative e-motor torque); gear out once the clutch no longer carries
  torque; the new gear's synchronizer brakes the input side alone while the ECU
  matches the engine speed to the new gear with the P1 motor; clutch in, torque back.
* **partial-clutch** (Fig. 38): throttle stays open; the torque is cut by spark and
  e-motor only, with the clutch closed; gear out near zero torque; engine and motor
  pull the input side down through the closed clutch towards the new gear's speed;
  only around the synchronizer engagement the clutch opens by ``clutch_opening``
  (1 = fully, smaller = partly; Fig. 39's comparison), then closes and torque returns.
* **downshift** (basic): clutch open, throttle blip by a speed target above the
  new gear's speed, gear out, synchronize, clutch in.
"""

from __future__ import annotations

from dataclasses import dataclass, field

INTERVENTION_NONE, INTERVENTION_TORQUE, INTERVENTION_SPEED = 0, 1, 2

# phase ids as they appear in traces and on the bus
PHASES = {0: "drive", 1: "torque_down", 2: "gear_out", 3: "speed_match", 4: "sync",
          5: "clutch_in", 9: "abort"}
DRIVE, TORQUE_DOWN, GEAR_OUT, SPEED_MATCH, SYNC, CLUTCH_IN, ABORT = 0, 1, 2, 3, 4, 5, 9


@dataclass
class ShiftCalibration:
    """TCU calibration of the shift phases (times in s, speeds in rad/s)."""

    clutch_open_time: float = 0.04       # conventional: clutch demand 1 -> 0
    torque_down_time: float = 0.04       # torque limit ramp to zero
    emotor_pull: float = -0.6            # e-motor request while the engine speed falls
    neutral_band: float = 0.5e-3         # m: |fork| below this is neutral
    sync_speed_offset: float = 3.0       # rad/s: engine target above the new input speed
    match_band: float = 150.0            # rad/s at the input shaft: partial-clutch sync start
    clutch_opening: float = 1.0          # partial-clutch: fraction of travel opened at sync
    torque_up_time: float = 0.10         # torque limit ramp back to full
    clutch_match_slip: float = 200.0     # rad/s: conventional clutch-in waits at the bite
    clutch_match_wait: float = 0.06      # point until the slip is below this, at most this long
    hold_current: float = 0.3            # A: keeps the new sleeve in gear
    low_torque: float = 40.0             # N*m: estimate below which a gear may come out
    timeout_torque_down: float = 0.3
    timeout_gear_out: float = 0.3
    timeout_speed_match: float = 0.6
    timeout_sync: float = 0.6
    timeout_clutch_in: float = 0.8


@dataclass
class ShiftContext:
    """What a phase needs to know about the shift in progress."""

    gear_from: int
    gear_to: int
    t_start: float
    t_phase: float = 0.0
    phase: int = TORQUE_DOWN
    torque_at_start: float = 0.0
    notes: dict = field(default_factory=dict)


def sequence(strategy: str, upshift: bool) -> tuple[int, ...]:
    """Phase order of a strategy."""
    if not upshift:
        return (TORQUE_DOWN, GEAR_OUT, SYNC, CLUTCH_IN)
    if strategy == "conventional":
        return (TORQUE_DOWN, GEAR_OUT, SYNC, CLUTCH_IN)
    if strategy == "partial-clutch":
        return (TORQUE_DOWN, GEAR_OUT, SPEED_MATCH, SYNC, CLUTCH_IN)
    raise ValueError(f"unknown shift strategy {strategy!r} (conventional, partial-clutch)")


STRATEGIES = ("conventional", "partial-clutch")
