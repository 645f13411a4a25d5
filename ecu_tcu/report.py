"""Shift results in numbers: the KPIs of a :class:`ecu_tcu.system.SystemResult` and
their table, shared by ``amt-hil shift`` and ``amt-hil compare``."""

from __future__ import annotations

from ecu_tcu.kpi import ShiftTrace, shift_kpis
from ecu_tcu.strategies import phase_names
from ecu_tcu.system import SystemResult
from plant.units import RPM, UNITS

MS = UNITS["ms"][1]

# (KPI key, label, display unit, SI per display unit: shown = value / factor)
KPI_ROWS = (("shift_time_s", "shift time (acceleration hole)", "ms", MS),
            ("torque_interruption_Nms", "torque interruption", "N*m*s", 1.0),
            ("jerk_peak_ms3", "peak jerk", "m/s^3", 1.0),
            ("jerk_rms_ms3", "RMS jerk", "m/s^3", 1.0),
            ("vdv_ms175", "vibration dose value", "m/s^1.75", 1.0),
            ("slip_at_engagement_rads", "sync slip at dog engagement", "rpm", RPM),
            ("energy_clutch_J", "clutch energy", "J", 1.0),
            ("energy_sync_J", "synchronizer energy", "J", 1.0),
            ("driveshaft_torque_peak_Nm", "peak driveshaft torque", "N*m", 1.0),
            ("engine_speed_undershoot_rads", "engine speed undershoot", "rpm", RPM),
            ("engine_speed_overshoot_rads", "engine speed overshoot", "rpm", RPM))


def kpis_of(res: SystemResult, gear_from: int, gear_to: int) -> dict:
    """The shift KPIs (:func:`ecu_tcu.kpi.shift_kpis`, SI) of a run, with its abort."""
    tr = ShiftTrace(
        t=res.t, accel=res.out("vehicle_accel"), driveshaft_torque=res.out("driveshaft_torque"),
        engine_speed=res.out("engine_speed"), input_shaft_speed=res.out("input_shaft_speed"),
        clutch_primary_speed=res.out("clutch_primary_speed"),
        clutch_secondary_speed=res.out("clutch_secondary_speed"),
        sync_slip=res.out("sync_slip"), engaged_gear=res.out("engaged_gear"),
        energy_clutch=res.out("energy_clutch"), energy_sync=res.out("energy_sync"),
        phase=res.phase, phase_names=phase_names(), t_request=res.t_request)
    k = shift_kpis(tr, gear_from=gear_from, gear_to=gear_to)
    k["aborted"] = bool(res.fault)
    if res.fault:
        k["abort_reason"] = res.fault
    return k


def kpi_table(columns: dict[str, dict]) -> str:
    """One column per run (name -> KPIs), one row per KPI in its display unit."""
    names = list(columns)
    w = max(14, *(len(n) for n in names)) + 2
    lines = [f"{'KPI':34s}{'unit':>9s}" + "".join(f"{n:>{w}s}" for n in names)]
    for key, label, unit, factor in KPI_ROWS:
        row = f"{label:34s}{unit:>9s}"
        for n in names:
            v = columns[n].get(key, float("nan"))
            row += f"{v / factor:>{w}.1f}" if isinstance(v, (int, float)) else f"{'-':>{w}s}"
        lines.append(row)
    phases = sorted({k for c in columns.values() for k in c if k.startswith("phase_")})
    for key in phases:
        row = f"{'  ' + key[6:-2] + ' phase':34s}{'ms':>9s}"
        for n in names:
            v = columns[n].get(key, float("nan"))
            row += f"{v / MS:>{w}.1f}"
        lines.append(row)
    return "\n".join(lines)
