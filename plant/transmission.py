"""Automated manual transmission (thesis 4.2.1, 4.2.2.2, 5.5), from first principles.

Gear set: an input shaft with fixed drive gears, idler gears on the output shaft,
one synchronizer per idler. All idlers always mesh with the input shaft, so the
"input side" is one inertia (input shaft + idlers reflected by 1/r^2); the output
shaft with hubs, sleeves and the differential is the "output side".

Hydraulics: an electric pump charges the line; a pressure regulating valve driven
by the TCU's line current vents the line to its setpoint. Each shift rail has a
double-acting piston; each chamber's proportional pressure valve, driven by a TCU
current, regulates towards the valve's pressure (current characteristic, at most
line pressure; the spool follows with a first-order lag) through a conductance
with a flow limit; chamber
pressure follows from the flow balance with the piston's displacement and the
chamber compliance; the valve's conductance decides how much back pressure a
moving piston builds in a venting chamber.

Fork and sleeve: mass, Karnopp rail friction, a three-notch detent, end stops,
and the synchronizer phases along the travel (per side of neutral):

* ``|x| < free_travel``: free travel;
* ``free_travel .. block_position``: presync, the struts push the ring onto the cone;
* ``block_position``: the sleeve's chamfers meet the blocker ring. While the
  speeds differ the ring blocks (a stiff contact); the sleeve's axial force F_ax
  presses the cone, whose friction torque ``z F_ax mu r_c / sin(alpha)`` brings
  idler and hub together (Karnopp on the cone, static limit x cone ratio);
* synchronised (slip in the stick band): the ring indexes, the block vanishes, the
  sleeve moves on;
* ``dog_position``: the sleeve teeth enter the dog teeth: the gear is engaged, a
  rigid coupling (Karnopp with unlimited capacity) whose torque T_dog locks the
  sleeve axially with ``dog_friction x |T_dog| / dog_radius``, so a gear can only
  be pulled out once the torque is low.

Interlock: only one rail may be out of neutral. A second rail is stopped at the
edge of its free travel and the INTERLOCK fault bit is set: two gears on one shaft
cannot be engaged at once.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from plant.friction import ground_friction
from plant.jit import kernel
from plant.layout import Layout
from plant.tables import interp1_clamped
from plant.params import DrivelineParams, TransmissionParams

N_RAILS = 4
N_GEARS_MAX = 8
V_STICK = 1e-3       # m/s, Karnopp stick band of the rails

TRANS_PARAMS = Layout("transmission_params", (
    ("n_gears", 1), ("pump_flow", 1), ("c_line", 1), ("k_reg", 1), ("p_relief", 1),
    ("tau_valve", 1), ("q_valve", 1), ("k_valve", 1), ("c_ch", 1), ("area", 1),
    ("m_sleeve", 1), ("f_static", 1), ("f_dynamic", 1), ("f_detent", 1),
    ("x_free", 1), ("x_block", 1), ("x_dog", 1), ("x_end", 1),
    ("k_contact", 1), ("d_contact", 1), ("f_presync", 1), ("mu_dog", 1), ("r_dog", 1),
    ("static_ratio", 1), ("sync_band", 1),
    ("j_in", 1), ("j_out", 1), ("i_fd", 1), ("c_drag", 1),
))
T = TRANS_PARAMS
TP_NG, TP_QPUMP, TP_CLINE, TP_KREG, TP_PRELIEF = T.n_gears, T.pump_flow, T.c_line, T.k_reg, T.p_relief
TP_TAUV, TP_QV, TP_KV, TP_CCH, TP_AREA = T.tau_valve, T.q_valve, T.k_valve, T.c_ch, T.area
TP_M, TP_FS, TP_FD, TP_FDET = T.m_sleeve, T.f_static, T.f_dynamic, T.f_detent
TP_XFREE, TP_XBLOCK, TP_XDOG, TP_XEND = T.x_free, T.x_block, T.x_dog, T.x_end
TP_KC, TP_DC, TP_FPRE, TP_MUDOG, TP_RDOG = T.k_contact, T.d_contact, T.f_presync, T.mu_dog, T.r_dog
TP_SRATIO, TP_SBAND = T.static_ratio, T.sync_band
TP_JIN, TP_JOUT, TP_IFD, TP_CDRAG = T.j_in, T.j_out, T.i_fd, T.c_drag

TRANS_STATE = Layout("transmission_state", (
    ("p_line", 1),          # Pa
    ("low_p_time", 1),      # s, time the line has been below half its setpoint
    ("owner", 1),           # rail out of neutral (-1: none)
    ("engaged", 1),         # engaged gear 1..n (0: none)
    ("dog_torque", 1),      # N*m on the output side, last substep
    ("sync_slip", 1),       # rad/s of the synchronizer in contact
    ("sync_torque", 1),     # N*m of the synchronizer in contact
    ("x", N_RAILS),         # m, sleeve positions
    ("v", N_RAILS),         # m/s
    ("p_minus", N_RAILS),   # Pa
    ("p_plus", N_RAILS),    # Pa
    ("cmd_minus", N_RAILS), # Pa, valve pressure command after the spool's PT1
    ("cmd_plus", N_RAILS),  # Pa
    ("indexed", N_RAILS),   # 1 once the ring has indexed (synchronised) this engagement
))
TS = TRANS_STATE
TS_PLINE, TS_LOWP, TS_OWNER, TS_ENGAGED, TS_TDOG = TS.p_line, TS.low_p_time, TS.owner, TS.engaged, TS.dog_torque
TS_SSLIP, TS_STORQUE = TS.sync_slip, TS.sync_torque
TS_X, TS_V, TS_PM, TS_PP, TS_IDX = TS.x, TS.v, TS.p_minus, TS.p_plus, TS.indexed
TS_CM, TS_CP = TS.cmd_minus, TS.cmd_plus


class TransmissionData(NamedTuple):
    p: np.ndarray
    ratio: np.ndarray        # gear ratios, input/output
    rail: np.ndarray         # rail of each gear (float-coded int)
    side: np.ndarray         # -1 / +1
    cone_gain: np.ndarray    # N*m per N axial: z mu r_c / sin(alpha)
    gear_of: np.ndarray      # [rail*2 + (side>0)] -> gear index or -1
    line_x: np.ndarray       # A
    line_y: np.ndarray       # Pa
    valve_x: np.ndarray      # A
    valve_y: np.ndarray      # Pa


def pack_transmission(t: TransmissionParams, d: DrivelineParams) -> TransmissionData:
    n = len(d.gear_ratios)
    p = np.zeros(TRANS_PARAMS.size)
    p[TP_NG] = n
    p[TP_QPUMP] = t.pump_flow
    p[TP_CLINE] = t.line_compliance
    p[TP_KREG] = t.line_regulator_gain
    p[TP_PRELIEF] = t.line_relief_pressure
    p[TP_TAUV] = t.valve_time_constant
    p[TP_QV] = t.valve_max_flow
    p[TP_KV] = t.valve_conductance
    p[TP_CCH] = t.chamber_compliance
    p[TP_AREA] = t.piston_area
    p[TP_M] = t.sleeve_mass
    p[TP_FS] = t.fork_friction_static
    p[TP_FD] = t.fork_friction_dynamic
    p[TP_FDET] = t.detent_force
    p[TP_XFREE] = t.free_travel
    p[TP_XBLOCK] = t.block_position
    p[TP_XDOG] = t.dog_position
    p[TP_XEND] = t.end_position
    p[TP_KC] = t.contact_stiffness
    p[TP_DC] = t.contact_damping
    p[TP_FPRE] = t.presync_force
    p[TP_MUDOG] = t.dog_friction
    p[TP_RDOG] = t.dog_radius
    p[TP_SRATIO] = t.cone_friction_static_ratio
    p[TP_SBAND] = t.sync_stick_band
    ratio = np.asarray(d.gear_ratios, dtype=float)
    p[TP_JIN] = d.input_shaft_inertia + float(np.sum(np.asarray(d.idler_inertias) / ratio ** 2))
    p[TP_JOUT] = d.output_shaft_inertia + d.differential_inertia / d.final_drive_ratio ** 2
    p[TP_IFD] = d.final_drive_ratio
    p[TP_CDRAG] = d.input_drag
    gear_of = -np.ones(2 * N_RAILS)
    for g in range(n):
        gear_of[2 * t.gear_rail[g] + (1 if t.gear_side[g] > 0 else 0)] = g
    cone_gain = (np.asarray(t.cone_count) * np.asarray(t.cone_friction)
                 * np.asarray(t.cone_radius) / math.sin(t.cone_angle))
    return TransmissionData(
        p=p, ratio=ratio, rail=np.asarray(t.gear_rail, dtype=float),
        side=np.asarray(t.gear_side, dtype=float), cone_gain=cone_gain, gear_of=gear_of,
        line_x=t.line_pressure_setpoint.x.copy(), line_y=t.line_pressure_setpoint.y.copy(),
        valve_x=t.valve_pressure.x.copy(), valve_y=t.valve_pressure.y.copy())


# ---------------------------------------------------------------------------
# Hydraulics
# ---------------------------------------------------------------------------


@kernel
def line_pressure_step(p_line: float, i_line: float, q_use: float, p: np.ndarray,
                       td: TransmissionData, dt: float) -> float:
    """Line pressure after dt: C dp/dt = Q_pump - Q_use - Q_regulator (Pa).

    The regulating valve vents k_reg (p - p_set) above its setpoint; the relief valve
    caps the pressure.
    """
    return line_pressure_advance(p_line, line_setpoint(i_line, td), q_use, p, dt)


@kernel
def line_setpoint(i_line: float, td: TransmissionData) -> float:
    """Setpoint of the line pressure regulator at line current i_line (Pa)."""
    return interp1_clamped(td.line_x, td.line_y, i_line)


@kernel
def line_pressure_advance(p_line: float, p_set: float, q_use: float, p: np.ndarray,
                          dt: float) -> float:
    """:func:`line_pressure_step` with the setpoint p_set = :func:`line_setpoint` given."""
    q_reg = p[TP_KREG] * max(0.0, p_line - p_set)
    p_new = p_line + dt * (p[TP_QPUMP] - q_use - q_reg) / p[TP_CLINE]
    return min(p[TP_PRELIEF], max(0.0, p_new))


@kernel
def valve_command(cmd: float, current: float, p_line: float, td: TransmissionData,
                  lag: float) -> float:
    """Pressure the valve regulates to (Pa) after one step: the current characteristic,
    at most line pressure, through the spool's first-order response.

    lag: 1 - exp(-dt/tau_valve), the exact PT1 factor of the step (same for all valves).
    """
    return valve_command_advance(cmd, valve_pressure(current, td), p_line, lag)


@kernel
def valve_pressure(current: float, td: TransmissionData) -> float:
    """Pressure the valve's current characteristic asks for at `current` (Pa)."""
    return interp1_clamped(td.valve_x, td.valve_y, current)


@kernel
def valve_command_advance(cmd: float, p_valve: float, p_line: float, lag: float) -> float:
    """:func:`valve_command` with the characteristic's p_valve = :func:`valve_pressure`
    given (constant while the current is)."""
    target = min(p_valve, p_line)
    return cmd + (target - cmd) * lag


@kernel
def valve_flow(p_ch: float, cmd: float, p: np.ndarray) -> float:
    """Flow into the chamber (m^3/s): conductance x (command - chamber pressure), clipped
    to the valve's flow limit. Negative flow vents to tank."""
    q = p[TP_KV] * (cmd - p_ch)
    return min(p[TP_QV], max(-p[TP_QV], q))


@kernel
def chamber_step(p_ch: float, q_valve: float, q_piston: float, p: np.ndarray,
                 dt: float) -> float:
    """Chamber pressure after dt: C_ch dp/dt = Q_valve - Q_piston, never below 0."""
    return max(0.0, p_ch + dt * (q_valve - q_piston) / p[TP_CCH])


# ---------------------------------------------------------------------------
# Fork, sleeve and synchronizer forces
# ---------------------------------------------------------------------------


@kernel
def detent_force(x: float, p: np.ndarray) -> float:
    """Three-notch detent (neutral, both gears): -F sin(2 pi x / x_end), N."""
    if abs(x) >= p[TP_XEND]:
        return 0.0
    return -p[TP_FDET] * math.sin(2.0 * math.pi * x / p[TP_XEND])


@kernel
def stop_force(x: float, v: float, limit: float, p: np.ndarray) -> float:
    """Penalty contact of a stop at +-limit (N, pushes back towards the inside)."""
    if x > limit:
        return -max(0.0, p[TP_KC] * (x - limit) + p[TP_DC] * v)
    if x < -limit:
        return max(0.0, p[TP_KC] * (-limit - x) - p[TP_DC] * v)
    return 0.0


@kernel
def cone_axial_force(xs: float, vs: float, indexed: bool, p: np.ndarray) -> float:
    """Axial force on the synchronizer cone (N >= 0) for sleeve travel xs >= 0 on its side.

    Presync force between free travel and the ring; a stiff chamfer contact at the
    blocking position while the ring has not indexed; nothing once indexed.
    """
    if xs <= p[TP_XFREE] or indexed:
        return 0.0
    f = p[TP_FPRE]
    if xs > p[TP_XBLOCK]:
        f += max(0.0, p[TP_KC] * (xs - p[TP_XBLOCK]) + p[TP_DC] * vs)
    return f


@kernel
def sleeve_step(x: float, v: float, f_drive: float, f_static: float, f_dynamic: float,
                p: np.ndarray, dt: float) -> tuple[float, float]:
    """Semi-implicit Euler of sleeve + fork with Karnopp rail friction.

    f_drive: all forces but friction (N); f_static/f_dynamic: friction limits incl.
    the dog-teeth lock when engaged (N). Returns (x, v).
    """
    fr, stuck = ground_friction(v, f_drive, f_static, f_dynamic, V_STICK)
    if stuck:
        return x, 0.0
    v_new = v + dt * (f_drive + fr) / p[TP_M]
    if v != 0.0 and v_new * v < 0.0 and abs(f_drive) <= f_static:
        v_new = 0.0                 # friction stops the sleeve within this step
    return x + v_new * dt, v_new


@kernel
def sleeve_held(v: float, f_bound: float, f_static: float) -> bool:
    """True if :func:`sleeve_step` surely takes its stuck branch (x stays, v = 0) for
    any drive force of magnitude at most f_bound: v inside the stick band and f_bound
    below the static friction. The 1e-9 relative margin covers the rounding of the
    force sum that f_bound (the sum of the terms' magnitudes) bounds, so a caller can
    skip a term whose exact value cannot change the outcome (the detent's sine)."""
    return abs(v) <= V_STICK and f_bound * (1.0 + 1e-9) <= f_static


def transmission_initialize(x: np.ndarray, td: TransmissionData, gear: int,
                            p_line: float) -> None:
    """Neutral or gear `gear` (1..n) engaged, line at p_line, chambers empty."""
    x[:] = 0.0
    x[TS_PLINE] = p_line
    x[TS_OWNER] = -1.0
    x[TS_ENGAGED] = float(gear)
    if gear > 0:
        g = gear - 1
        r = int(td.rail[g])
        x[TS_X + r] = td.side[g] * td.p[TP_XEND]
        x[TS_IDX + r] = 1.0
        x[TS_OWNER] = float(r)
