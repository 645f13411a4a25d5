"""The coupled powertrain plant: lifecycle and the jitted 1 ms tick.

Topology (each arrow a rotary spring-damper coupling, thesis 5.8)::

    crank (engine + P1) -> clutch primary =Karnopp= clutch secondary -> input side
    input side =cone / dog (Karnopp, gear ratio)= output side -> final drive, open diff
    -> 2 driveshafts -> rear wheels -> tyres -> vehicle body

One tick is ``substeps_per_tick`` substeps of semi-implicit Euler (velocities
first, then angles); couplings are explicit, Karnopp contacts are resolved per
substep with momentum-conserving locking, so energy is accounted for: every
dissipation (clutch, synchronizers, dog engagement, dampers, drag, tyres, brakes,
aero, rolling) is integrated into an energy counter.

Lifecycle after FMI: ``Plant(params)`` -> ``initialize(...)`` -> ``step(n)`` ...
-> ``terminate()``. Inputs and outputs are named by :mod:`plant.signals`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from plant import engine as E
from plant import signals as S
from plant.clutch import (CP_BAND, CP_JP, CP_JS, ClutchData, actuator_step, axial_forces,
                          capacities, clamp_force, pack_clutch, split_torque)
from plant.coupling import coupling_torque
from plant.errors import ParameterError, PlantStateError
from plant.friction import ground_friction, karnopp, lock_speeds, stick_torque
from plant.jit import entry_point, flush_tiny, inlined_kernel, kernel
from plant.layout import Layout
from plant.params import PlantParams, load_params
from plant.transmission import (N_RAILS, TP_AREA, TP_TAUV, TP_CDRAG, TP_FD, TP_FDET, TP_FS, TP_IFD,
                                TP_JIN,
                                TP_JOUT, TP_MUDOG, TP_RDOG, TP_SBAND, TP_SRATIO, TP_XDOG,
                                TP_XEND, TP_XFREE, TS_ENGAGED, TS_IDX, TS_LOWP, TS_OWNER,
                                TS_CM, TS_CP, TS_PLINE, TS_PM, TS_PP, TS_SSLIP, TS_STORQUE, TS_TDOG,
                                TS_V, TS_X, TRANS_STATE, TransmissionData, chamber_step,
                                cone_axial_force, detent_force, line_pressure_advance,
                                line_setpoint, pack_transmission, sleeve_held, sleeve_step,
                                stop_force,
                                transmission_initialize, valve_command_advance, valve_flow,
                                valve_pressure)
from plant.vehicle import (VP_AERO, VP_BFRONT, VP_BMAX, VP_DDS, VP_JW, VP_KDS, VP_MEQ,
                           VP_RW, V_STICK, W_STICK, VehicleData, pack_vehicle,
                           rear_wheel_load, road_forces, slip_advance, slip_decay,
                           tyre_force)

N_FACES = S.N_FACES_MAX
CLASH_SLIP = 20.0         # rad/s at the idler (~190 rpm): above, back-tapered dog teeth ratchet (clash)

COUPLINGS = Layout("coupling_params", (("k1", 1), ("d1", 1), ("k2", 1), ("d2", 1)))
CK1, CD1, CK2, CD2 = COUPLINGS.k1, COUPLINGS.d1, COUPLINGS.k2, COUPLINGS.d2

DRIVE_STATE = Layout("drive_state", (
    ("tw_crank", 1),       # rad, twist crank -> clutch primary
    ("w_cp", 1),           # rad/s clutch primary
    ("w_cs", 1),           # rad/s clutch secondary
    ("tw_input", 1),       # rad, twist clutch secondary -> input shaft
    ("w_in", 1),           # rad/s input side
    ("w_out", 1),          # rad/s output shaft
    ("tw_ds", 1),          # rad, driveshaft twist (each)
    ("w_wl", 1), ("w_wr", 1),   # rad/s rear wheels
    ("v", 1),              # m/s vehicle
    ("dist", 1),           # m travelled
    ("kappa_l", 1), ("kappa_r", 1),
    ("clutch_pos", 1),     # 1 actuator travel
    ("clutch_torque", 1),  # N*m last substep
    ("forces", N_FACES),   # N face clamp forces
    ("face_t", N_FACES),   # N*m face torques
    ("a_x", 1),            # m/s^2
    ("t_ds", 1),           # N*m driveshaft torque (each), last substep
    ("time", 1),
    ("faults", 1),         # fault bit set (float-coded)
    ("fired", 1),          # 1 once the engine has produced torque (stall detection)
    ("e_in", 1),           # J work of engine (without oscillating inertia) + motor
    ("e_clutch", 1), ("e_sync", 1), ("e_dog", 1), ("e_damp", 1), ("e_drag", 1),
    ("e_tyre", 1), ("e_aero", 1), ("e_roll", 1), ("e_brake", 1), ("e_grade", 1),
))
D = DRIVE_STATE
X_TW1, X_WCP, X_WCS, X_TW2, X_WIN, X_WOUT, X_TWDS = (D.tw_crank, D.w_cp, D.w_cs, D.tw_input,
                                                     D.w_in, D.w_out, D.tw_ds)
X_WL, X_WR, X_V, X_DIST, X_KL, X_KR = D.w_wl, D.w_wr, D.v, D.dist, D.kappa_l, D.kappa_r
X_CPOS, X_CTQ, X_F, X_FT, X_AX, X_TDS, X_TIME = (D.clutch_pos, D.clutch_torque, D.forces,
                                                 D.face_t, D.a_x, D.t_ds, D.time)
X_FAULTS, X_FIRED = D.faults, D.fired
X_EIN, X_ECL, X_ESYNC, X_EDOG, X_EDAMP, X_EDRAG = (D.e_in, D.e_clutch, D.e_sync, D.e_dog,
                                                  D.e_damp, D.e_drag)
X_ETYRE, X_EAERO, X_EROLL, X_EBRAKE, X_EGRADE = (D.e_tyre, D.e_aero, D.e_roll, D.e_brake,
                                                 D.e_grade)

IL = S.INPUT_LAYOUT
I_THROTTLE, I_RETARD, I_CUT, I_EM, I_ETURBO, I_WG = (IL.throttle, IL.ignition_retard,
                                                      IL.ignition_cut, IL.emotor_demand,
                                                      IL.eturbo_assist, IL.wastegate)
I_CLUTCH, I_LINE, I_VALVE0, I_BRAKE, I_GRADE = (IL.clutch_demand, IL.line_valve,
                                                IL.valve_a_minus, IL.brake, IL.grade)
SCRATCH = Layout("plant_scratch", (
    ("eu", E.ENGINE_INPUTS.size),
    ("eo", E.ENGINE_OUTPUTS.size),
    ("f_axial", N_RAILS),
    # constant over a tick (inputs and dt are), set once per tick by _tick_constants:
    ("k_throttle", 1), ("k_em", 1), ("k_valve", 1),   # PT1 factors 1 - exp(-dt/tau)
    ("p_set", 1),                                      # Pa, line pressure setpoint
    ("p_valve", 2 * N_RAILS),                          # Pa, valve characteristic at its current
))
SC_EU, SC_EO, SC_FAX = SCRATCH.eu, SCRATCH.eo, SCRATCH.f_axial
SC_EU_END, SC_EO_END = SC_EU + E.ENGINE_INPUTS.size, SC_EO + E.ENGINE_OUTPUTS.size
SC_KTH, SC_KEM, SC_KVALVE, SC_PSET, SC_PVALVE = (SCRATCH.k_throttle, SCRATCH.k_em,
                                                SCRATCH.k_valve, SCRATCH.p_set, SCRATCH.p_valve)
OL = S.OUTPUT_LAYOUT
Y_CLAMP_FORCE_1 = OL.clamp_force_1
Y_CLUTCH_CLAMP_FORCE = OL.clutch_clamp_force
Y_CLUTCH_POSITION = OL.clutch_position
Y_CLUTCH_PRIMARY_SPEED = OL.clutch_primary_speed
Y_CLUTCH_SECONDARY_SPEED = OL.clutch_secondary_speed
Y_CLUTCH_TORQUE = OL.clutch_torque
Y_CRANK_ANGLE = OL.crank_angle
Y_DOG_TORQUE = OL.dog_torque
Y_DRIVESHAFT_TORQUE = OL.driveshaft_torque
Y_EMOTOR_TORQUE = OL.emotor_torque
Y_ENERGY_CLUTCH = OL.energy_clutch
Y_ENERGY_SYNC = OL.energy_sync
Y_ENGAGED_GEAR = OL.engaged_gear
Y_ENGINE_SPEED = OL.engine_speed
Y_ENGINE_SPEED_AVG = OL.engine_speed_avg
Y_ENGINE_TORQUE = OL.engine_torque
Y_ENGINE_TORQUE_MEAN = OL.engine_torque_mean
Y_FACE_TORQUE_1 = OL.face_torque_1
Y_FAULT_FLAGS = OL.fault_flags
Y_FORK_A = OL.fork_a
Y_INPUT_SHAFT_SPEED = OL.input_shaft_speed
Y_LINE_PRESSURE = OL.line_pressure
Y_OUTPUT_SHAFT_SPEED = OL.output_shaft_speed
Y_PRESSURE_A_MINUS = OL.pressure_a_minus
Y_SYNC_SLIP = OL.sync_slip
Y_SYNC_TORQUE = OL.sync_torque
Y_TIME = OL.time
Y_TURBO_TORQUE = OL.turbo_torque
Y_VEHICLE_ACCEL = OL.vehicle_accel
Y_VEHICLE_SPEED = OL.vehicle_speed
Y_WHEEL_SPEED_RL = OL.wheel_speed_rl
Y_WHEEL_SPEED_RR = OL.wheel_speed_rr


class PlantData(NamedTuple):
    """All packed parameter arrays of the plant."""

    engine: E.EngineData
    clutch: ClutchData
    trans: TransmissionData
    vehicle: VehicleData
    couplings: np.ndarray
    u_lo: np.ndarray
    u_hi: np.ndarray
    u_default: np.ndarray


def pack_plant(params: PlantParams) -> PlantData:
    d = params.driveline
    cpl = np.zeros(COUPLINGS.size)
    cpl[CK1] = d.crank_clutch_stiffness
    cpl[CD1] = d.crank_clutch_damping
    cpl[CK2] = d.clutch_input_stiffness
    cpl[CD2] = d.clutch_input_damping
    if len(d.gear_ratios) > S.OUTPUTS[S.OUTPUT_INDEX["engaged_gear"]].hi:
        raise ParameterError(params.source, "driveline.gear_ratios", "at most 7 gears are "
                             "supported by the signal registry")
    return PlantData(engine=E.pack_engine(params), clutch=pack_clutch(params.clutch),
                     trans=pack_transmission(params.transmission, d),
                     vehicle=pack_vehicle(params.vehicle, d), couplings=cpl,
                     u_lo=S.INPUT_LO.copy(), u_hi=S.INPUT_HI.copy(),
                     u_default=S.INPUT_DEFAULT.copy())


# ---------------------------------------------------------------------------
# Substep pieces
# ---------------------------------------------------------------------------


@kernel
def _sanitize(u: np.ndarray, pd: PlantData) -> None:
    """Clip inputs to their registry range; NaN/inf become the default."""
    for i in range(u.shape[0]):
        v = u[i]
        if not math.isfinite(v):
            u[i] = pd.u_default[i]
        else:
            u[i] = min(pd.u_hi[i], max(pd.u_lo[i], v))


@kernel
def _engine_inputs(u: np.ndarray, eu: np.ndarray, load: float) -> None:
    eu[E.U_THROTTLE] = u[I_THROTTLE]
    eu[E.U_RETARD] = u[I_RETARD]
    eu[E.U_CUT] = u[I_CUT]
    eu[E.U_EM] = u[I_EM]
    eu[E.U_ETURBO] = u[I_ETURBO]
    eu[E.U_WG] = u[I_WG]
    eu[E.U_LOAD] = load


@kernel
def _tick_constants(u: np.ndarray, sc: np.ndarray, pd: PlantData, dt: float) -> None:
    """Everything that only depends on the (sanitized) inputs and dt, which are constant
    over a tick: the engine's inputs but its load, the PT1 factors of fixed time
    constants, the line setpoint and each valve's characteristic at its current.
    The substeps then use exactly the values they used to compute each time."""
    _engine_inputs(u, sc[SC_EU:SC_EU_END], 0.0)
    sc[SC_KTH], sc[SC_KEM] = E.step_factors(pd.engine.p, pd.engine.pe, dt)
    td = pd.trans
    sc[SC_KVALVE] = 1.0 - math.exp(-dt / td.p[TP_TAUV])
    sc[SC_PSET] = line_setpoint(u[I_LINE], td)
    for k in range(2 * N_RAILS):
        sc[SC_PVALVE + k] = valve_pressure(u[I_VALVE0 + k], td)


@inlined_kernel
def _clutch_step(xd: np.ndarray, u: np.ndarray, t1: float, t2: float,
                 cd: ClutchData, dt: float) -> None:
    """Actuator, axial chain, Karnopp torque and the two clutch inertias."""
    p = cd.p
    xd[X_CPOS] = actuator_step(xd[X_CPOS], u[I_CLUTCH], p, dt)
    f_in = clamp_force(xd[X_CPOS], cd)
    forces = xd[X_F:X_F + N_FACES]
    face_t = xd[X_FT:X_FT + N_FACES]
    axial_forces(f_in, face_t, forces, p)
    total, t_s, t_d = capacities(forces, p)
    w_p, w_s = xd[X_WCP], xd[X_WCS]
    slip = w_p - w_s
    t_stick = stick_torque(t1, p[CP_JP], -t2, p[CP_JS], 1.0)
    tc, stuck = karnopp(slip, t_stick, t_s, t_d, p[CP_BAND])
    if total <= 0.0:
        tc, stuck = 0.0, False
    w_p_new = w_p + dt * (t1 - tc) / p[CP_JP]
    w_s_new = w_s + dt * (tc - t2) / p[CP_JS]
    slip_new = w_p_new - w_s_new
    if stuck or (total > 0.0 and slip * slip_new < 0.0):
        w_p_new, w_s_new, loss = lock_speeds(w_p_new, p[CP_JP], w_s_new, p[CP_JS], 1.0)
        xd[X_ECL] += loss
    if not stuck:
        xd[X_ECL] += tc * 0.5 * (slip + slip_new) * dt
    xd[X_WCP] = w_p_new
    xd[X_WCS] = w_s_new
    xd[X_CTQ] = tc
    split_torque(tc, forces, total, face_t, p)


@kernel
def _chambers_idle(xt: np.ndarray, sc: np.ndarray, r: int, p_line: float) -> bool:
    """True if rail r's hydraulics are at rest: both valves asking for 0 Pa, commands
    and chamber pressures 0, piston still, line not negative. Then every term of its
    update below is exactly 0 and the update can be skipped (no flow, nothing drawn)."""
    return (sc[SC_PVALVE + 2 * r] == 0.0 and sc[SC_PVALVE + 2 * r + 1] == 0.0
            and xt[TS_CM + r] == 0.0 and xt[TS_CP + r] == 0.0 and xt[TS_PM + r] == 0.0
            and xt[TS_PP + r] == 0.0 and xt[TS_V + r] == 0.0 and p_line >= 0.0)


@inlined_kernel
def _hydraulics_step(xt: np.ndarray, sc: np.ndarray, p: np.ndarray, dt: float) -> None:
    """Chamber pressures of all rails, then the line pressure they draw from.

    sc: scratch with this tick's constants (valve characteristics, line setpoint,
    valve PT1 factor; see :func:`_tick_constants`). p: TRANS_PARAMS.
    """
    p_line = xt[TS_PLINE]
    area = p[TP_AREA]
    q_use = 0.0
    lag = sc[SC_KVALVE]
    for r in range(N_RAILS):
        v = xt[TS_V + r]
        if _chambers_idle(xt, sc, r, p_line):
            continue
        xt[TS_CM + r] = valve_command_advance(xt[TS_CM + r], sc[SC_PVALVE + 2 * r], p_line, lag)
        xt[TS_CP + r] = valve_command_advance(xt[TS_CP + r], sc[SC_PVALVE + 2 * r + 1], p_line,
                                              lag)
        q_m = valve_flow(xt[TS_PM + r], xt[TS_CM + r], p)
        q_p = valve_flow(xt[TS_PP + r], xt[TS_CP + r], p)
        xt[TS_PM + r] = chamber_step(xt[TS_PM + r], q_m, -area * v, p, dt)
        xt[TS_PP + r] = chamber_step(xt[TS_PP + r], q_p, area * v, p, dt)
        q_use += max(0.0, q_m) + max(0.0, q_p)
    p_set = sc[SC_PSET]
    xt[TS_PLINE] = line_pressure_advance(p_line, p_set, q_use, p, dt)
    if p_set > 0.0 and xt[TS_PLINE] < 0.5 * p_set:
        xt[TS_LOWP] += dt
    else:
        xt[TS_LOWP] = 0.0


@kernel
def _contact_gear(xt: np.ndarray, r: int, td: TransmissionData) -> int:
    """Gear (0-based) on the side of neutral rail r's sleeve is on, or -1."""
    x = xt[TS_X + r]
    if x == 0.0:
        return -1
    return int(td.gear_of[2 * r + (1 if x > 0.0 else 0)])


@inlined_kernel
def _gearbox_step(xd: np.ndarray, xt: np.ndarray, t2: float, t_ds: float,
                  f_axial: np.ndarray, td: TransmissionData, dt: float) -> None:
    """Input and output side with the engaged dog teeth or the cone in contact."""
    p = td.p
    j_in, j_out = p[TP_JIN], p[TP_JOUT]
    w_in, w_out = xd[X_WIN], xd[X_WOUT]
    t_drag = p[TP_CDRAG] * w_in
    t_a = t2 - t_drag
    t_b = -2.0 * t_ds / p[TP_IFD]
    engaged = int(xt[TS_ENGAGED]) - 1
    gear = engaged
    t_c = 0.0
    stuck = False
    dog = engaged >= 0
    if dog:
        t_c = stick_torque(t_a, j_in, t_b, j_out, td.ratio[engaged])
        stuck = True
    else:
        owner = int(xt[TS_OWNER])
        if owner >= 0:
            gear = _contact_gear(xt, owner, td)
            if gear >= 0 and f_axial[owner] > 0.0:
                r = td.ratio[gear]
                cap = td.cone_gain[gear] * f_axial[owner]
                slip = w_in / r - w_out
                t_st = stick_torque(t_a, j_in, t_b, j_out, r)
                t_c, stuck = karnopp(slip, t_st, cap * p[TP_SRATIO], cap, p[TP_SBAND])
            else:
                gear = -1
    if gear < 0:
        xd[X_WIN] = w_in + dt * t_a / j_in
        xd[X_WOUT] = w_out + dt * t_b / j_out
        xt[TS_SSLIP] = 0.0
        xt[TS_STORQUE] = 0.0
        xt[TS_TDOG] = 0.0
    else:
        r = td.ratio[gear]
        slip = w_in / r - w_out
        w_in_new = w_in + dt * (t_a - t_c / r) / j_in
        w_out_new = w_out + dt * (t_b + t_c) / j_out
        slip_new = w_in_new / r - w_out_new
        if stuck or slip * slip_new < 0.0:
            w_in_new, w_out_new, loss = lock_speeds(w_in_new, j_in, w_out_new, j_out, r)
            if dog:
                xd[X_EDOG] += loss
            else:
                xd[X_ESYNC] += loss
        if not stuck:
            xd[X_ESYNC] += t_c * 0.5 * (slip + slip_new) * dt
        xd[X_WIN] = w_in_new
        xd[X_WOUT] = w_out_new
        xt[TS_SSLIP] = 0.0 if dog else w_in_new / r - w_out_new
        xt[TS_STORQUE] = 0.0 if dog else t_c
        xt[TS_TDOG] = t_c if dog else 0.0
    xd[X_EDRAG] += t_drag * w_in * dt


@inlined_kernel
def _rails_step(xd: np.ndarray, xt: np.ndarray, f_axial: np.ndarray,
                td: TransmissionData, dt: float) -> None:
    """Sleeve dynamics, interlock, ring indexing and dog engagement of every rail."""
    p = td.p
    area = p[TP_AREA]
    owner = int(xt[TS_OWNER])
    engaged = int(xt[TS_ENGAGED]) - 1
    for r in range(N_RAILS):
        x, v = xt[TS_X + r], xt[TS_V + r]
        side = 1.0 if x >= 0.0 else -1.0
        pinned = owner >= 0 and owner != r
        f_p = area * (xt[TS_PP + r] - xt[TS_PM + r])
        f_end = stop_force(x, v, p[TP_XEND], p)
        f_cone = side * f_axial[r]
        f_pin = stop_force(x, v, p[TP_XFREE], p) if pinned else 0.0     # interlock pin
        if pinned and abs(x) > p[TP_XFREE] + 5e-5:
            xd[X_FAULTS] = float(int(xd[X_FAULTS]) | S.FAULT_INTERLOCK)
        f_s, f_d = p[TP_FS], p[TP_FD]
        if engaged >= 0 and int(td.rail[engaged]) == r:
            lock = p[TP_MUDOG] * abs(xt[TS_TDOG]) / p[TP_RDOG]
            f_s += lock
            f_d += lock
        if sleeve_held(v, abs(f_p) + p[TP_FDET] + abs(f_end) + abs(f_cone) + abs(f_pin), f_s):
            # at rest and held by rail friction whatever the detent (|F| <= f_detent)
            # adds: sleeve_step's stuck branch, without evaluating the detent's sine
            xt[TS_V + r] = 0.0
        else:
            f = f_p + detent_force(x, p) + f_end - f_cone
            if pinned:
                f += f_pin
            xt[TS_X + r], xt[TS_V + r] = sleeve_step(x, v, f, f_s, f_d, p, dt)
        x = xt[TS_X + r]
        # ownership of the interlock: first rail out of neutral
        if owner < 0 and abs(x) > p[TP_XFREE]:
            owner = r
        elif owner == r and abs(x) <= p[TP_XFREE]:
            owner = -1
        if abs(x) <= p[TP_XFREE]:
            xt[TS_IDX + r] = 0.0
    xt[TS_OWNER] = float(owner)
    _engagement(xd, xt, td)


@inlined_kernel
def _engagement(xd: np.ndarray, xt: np.ndarray, td: TransmissionData) -> None:
    """Ring indexing at synchronism, dog engagement and disengagement by position."""
    p = td.p
    owner = int(xt[TS_OWNER])
    engaged = int(xt[TS_ENGAGED]) - 1
    if owner < 0:
        xt[TS_ENGAGED] = 0.0
        return
    gear = _contact_gear(xt, owner, td)
    xs = abs(xt[TS_X + owner])
    if gear < 0:
        xt[TS_ENGAGED] = 0.0
        return
    slip = xd[X_WIN] / td.ratio[gear] - xd[X_WOUT]
    if xs > p[TP_XFREE] and abs(slip) <= p[TP_SBAND]:
        xt[TS_IDX + owner] = 1.0                      # ring indexes: no more blocking
    if xs >= p[TP_XDOG]:
        if engaged != gear:
            if abs(slip) > CLASH_SLIP or xt[TS_IDX + owner] < 0.5:
                xd[X_FAULTS] = float(int(xd[X_FAULTS]) | S.FAULT_DOG_CLASH)
            xt[TS_IDX + owner] = 1.0
        xt[TS_ENGAGED] = float(gear + 1)
    else:
        xt[TS_ENGAGED] = 0.0


@inlined_kernel
def _axial_forces_on_cones(xt: np.ndarray, td: TransmissionData, out: np.ndarray) -> None:
    p = td.p
    for r in range(N_RAILS):
        x, v = xt[TS_X + r], xt[TS_V + r]
        side = 1.0 if x >= 0.0 else -1.0
        out[r] = cone_axial_force(abs(x), side * v, xt[TS_IDX + r] > 0.5, p)


@inlined_kernel
def _rear_wheel(w: float, kappa: float, v: float, fz: float, t_ds: float, t_brake: float,
                decay: float, p: np.ndarray,
                dt: float) -> tuple[float, float, float, float, float]:
    """One rear wheel over dt: tyre slip and force, brake (Karnopp against ground), speed.

    decay: :func:`plant.vehicle.slip_decay` (v, dt). Returns (kappa, tyre force N,
    wheel speed rad/s, brake energy J, tyre slip energy J).
    """
    kappa = slip_advance(kappa, w * p[VP_RW] - v, v, p, decay)
    f_x = tyre_force(kappa, fz, p)
    t_other = t_ds - f_x * p[VP_RW]
    fr, stuck = ground_friction(w, t_other, t_brake, t_brake, W_STICK)
    w_new = 0.0 if stuck else w + dt * (t_other + fr) / p[VP_JW]
    if not stuck and w != 0.0 and w * w_new < 0.0 and abs(t_other) <= t_brake:
        w_new = 0.0
    e_brake = abs(fr) * abs(0.5 * (w + w_new)) * dt
    e_tyre = f_x * (0.5 * (w + w_new) * p[VP_RW] - v) * dt
    return kappa, f_x, w_new, e_brake, e_tyre


@inlined_kernel
def _wheels_and_body(xd: np.ndarray, u: np.ndarray, t_ds: float, vd: VehicleData,
                     dt: float) -> None:
    p = vd.p
    v = xd[X_V]
    grade = u[I_GRADE]
    fz = rear_wheel_load(xd[X_AX], grade, p)
    t_brake = u[I_BRAKE] * p[VP_BMAX] * (1.0 - p[VP_BFRONT]) * 0.5
    decay = slip_decay(v, p, dt)
    k_l, f_l, w_l, eb_l, et_l = _rear_wheel(xd[X_WL], xd[X_KL], v, fz, t_ds, t_brake, decay,
                                            p, dt)
    if xd[X_WR] == xd[X_WL] and xd[X_KR] == xd[X_KL]:
        # same state, same driveshaft torque, load and brake: the right wheel's step is
        # the left one's (the driveline is symmetric, so this is the usual case)
        k_r, f_r, w_r, eb_r, et_r = k_l, f_l, w_l, eb_l, et_l
    else:
        k_r, f_r, w_r, eb_r, et_r = _rear_wheel(xd[X_WR], xd[X_KR], v, fz, t_ds, t_brake,
                                                decay, p, dt)
    xd[X_KL], xd[X_WL], xd[X_KR], xd[X_WR] = k_l, w_l, k_r, w_r
    xd[X_EBRAKE] += eb_l
    xd[X_ETYRE] += et_l
    xd[X_EBRAKE] += eb_r
    xd[X_ETYRE] += et_r
    f_x_total = 0.0 + f_l + f_r
    f_road, f_coulomb = road_forces(v, grade, u[I_BRAKE], p)
    f_other = f_x_total - f_road
    fr, stuck = ground_friction(v, f_other, f_coulomb, f_coulomb, V_STICK)
    v_new = 0.0 if stuck else v + dt * (f_other + fr) / p[VP_MEQ]
    if not stuck and v != 0.0 and v * v_new < 0.0 and abs(f_other) <= f_coulomb:
        v_new = 0.0
    v_mid = 0.5 * (v + v_new)
    f_aero_grade = f_road
    xd[X_EAERO] += p[VP_AERO] * v_mid * abs(v_mid) * v_mid * dt
    xd[X_EGRADE] += (f_aero_grade - p[VP_AERO] * v_mid * abs(v_mid)) * v_mid * dt
    xd[X_EROLL] += abs(fr) * abs(v_mid) * dt
    xd[X_AX] = (v_new - v) / dt
    xd[X_V] = v_new
    xd[X_DIST] += v_mid * dt


@inlined_kernel
def plant_substep(xe: np.ndarray, xd: np.ndarray, xt: np.ndarray, u: np.ndarray,
                  sc: np.ndarray, pd: PlantData, dt: float) -> None:
    """Advance the whole plant by one substep dt (s).

    sc: SCRATCH with this tick's constants set by :func:`_tick_constants`.
    """
    ed, cd, td, vd, cp = pd.engine, pd.clutch, pd.trans, pd.vehicle, pd.couplings
    eu = sc[SC_EU:SC_EU_END]
    eo = sc[SC_EO:SC_EO_END]
    f_axial = sc[SC_FAX:SC_FAX + N_RAILS]
    w_e = xe[E.S_OMEGA]
    # coupling torques from the current state (explicit)
    t1 = coupling_torque(xd[X_TW1], w_e - xd[X_WCP], cp[CK1], cp[CD1])
    t2 = coupling_torque(xd[X_TW2], xd[X_WCS] - xd[X_WIN], cp[CK2], cp[CD2])
    w_cage = xd[X_WOUT] / td.p[TP_IFD]
    w_wheels = 0.5 * (xd[X_WL] + xd[X_WR])
    t_ds = coupling_torque(xd[X_TWDS], w_cage - w_wheels, vd.p[VP_KDS], vd.p[VP_DDS])
    # engine and motor, loaded by the crank coupling
    eu[E.U_LOAD] = t1
    E.engine_advance(xe, eu, ed.p, ed.pe, ed.tables, dt, sc[SC_KTH], sc[SC_KEM], False, eo)
    w_e_new = xe[E.S_OMEGA]
    xd[X_EIN] += (eo[E.O_MENG] + eo[E.O_MMASS] + eo[E.O_MEM]) * 0.5 * (w_e + w_e_new) * dt
    # clutch, hydraulics, synchronizers, gears, rails
    w_cp_old, w_cs_old, w_in_old, w_out_old = xd[X_WCP], xd[X_WCS], xd[X_WIN], xd[X_WOUT]
    _clutch_step(xd, u, t1, t2, cd, dt)
    _hydraulics_step(xt, sc, td.p, dt)
    _axial_forces_on_cones(xt, td, f_axial)
    _gearbox_step(xd, xt, t2, t_ds, f_axial, td, dt)
    _rails_step(xd, xt, f_axial, td, dt)
    # wheels, tyres, body
    w_l_old, w_r_old = xd[X_WL], xd[X_WR]
    _wheels_and_body(xd, u, t_ds, vd, dt)
    # coupling twists with the new speeds (semi-implicit), damper losses
    dw1 = w_e_new - xd[X_WCP]
    dw2 = xd[X_WCS] - xd[X_WIN]
    dw3 = xd[X_WOUT] / td.p[TP_IFD] - 0.5 * (xd[X_WL] + xd[X_WR])
    xd[X_TW1] += dw1 * dt
    xd[X_TW2] += dw2 * dt
    xd[X_TWDS] += dw3 * dt
    dw1m = 0.5 * (dw1 + (w_e - w_cp_old))
    dw2m = 0.5 * (dw2 + (w_cs_old - w_in_old))
    dw3m = 0.5 * (dw3 + (w_out_old / td.p[TP_IFD] - 0.5 * (w_l_old + w_r_old)))
    xd[X_EDAMP] += (cp[CD1] * dw1m * dw1m + cp[CD2] * dw2m * dw2m
                    + 2.0 * vd.p[VP_DDS] * dw3m * dw3m) * dt
    xd[X_TDS] = t_ds
    xd[X_TIME] += dt
    _faults(xe, xd, xt, eo, ed)


@inlined_kernel
def _faults(xe: np.ndarray, xd: np.ndarray, xt: np.ndarray, eo: np.ndarray,
            ed: E.EngineData) -> None:
    bits = int(xd[X_FAULTS])
    if eo[E.O_MIND] > 0.0:
        xd[X_FIRED] = 1.0
    if xd[X_FIRED] > 0.5 and xe[E.S_OMEGA] == 0.0:
        bits |= S.FAULT_ENGINE_STALL
    if xe[E.S_OMEGA] > 1.1 * ed.p[E.P_WREV] or xd[X_WIN] > 1.3 * ed.p[E.P_WREV]:
        bits |= S.FAULT_OVERSPEED
    if xt[TS_LOWP] > 0.1:
        bits |= S.FAULT_LOW_LINE_PRESSURE
    xd[X_FAULTS] = float(bits)


@kernel
def _write_outputs(xe: np.ndarray, xd: np.ndarray, xt: np.ndarray, eo: np.ndarray,
                   y: np.ndarray, pd: PlantData) -> None:
    y[Y_TIME] = xd[X_TIME]
    y[Y_CRANK_ANGLE] = xe[E.S_THETA]
    y[Y_ENGINE_SPEED] = xe[E.S_OMEGA]
    y[Y_ENGINE_SPEED_AVG] = eo[E.O_WAVG]
    y[Y_ENGINE_TORQUE] = eo[E.O_MENG]
    y[Y_ENGINE_TORQUE_MEAN] = eo[E.O_MEFF]
    y[Y_EMOTOR_TORQUE] = eo[E.O_MEM]
    y[Y_TURBO_TORQUE] = eo[E.O_MTC]
    y[Y_CLUTCH_TORQUE] = xd[X_CTQ]
    y[Y_CLUTCH_PRIMARY_SPEED] = xd[X_WCP]
    y[Y_CLUTCH_SECONDARY_SPEED] = xd[X_WCS]
    y[Y_CLUTCH_POSITION] = xd[X_CPOS]
    y[Y_CLUTCH_CLAMP_FORCE] = xd[X_F]
    for k in range(N_FACES):
        y[Y_CLAMP_FORCE_1 + k] = xd[X_F + k]
        y[Y_FACE_TORQUE_1 + k] = xd[X_FT + k]
    y[Y_INPUT_SHAFT_SPEED] = xd[X_WIN]
    y[Y_OUTPUT_SHAFT_SPEED] = xd[X_WOUT]
    for r in range(N_RAILS):
        y[Y_FORK_A + r] = xt[TS_X + r]
        y[Y_PRESSURE_A_MINUS + 2 * r] = xt[TS_PM + r]
        y[Y_PRESSURE_A_MINUS + 2 * r + 1] = xt[TS_PP + r]
    y[Y_LINE_PRESSURE] = xt[TS_PLINE]
    y[Y_ENGAGED_GEAR] = xt[TS_ENGAGED]
    y[Y_WHEEL_SPEED_RL] = xd[X_WL]
    y[Y_WHEEL_SPEED_RR] = xd[X_WR]
    y[Y_VEHICLE_SPEED] = xd[X_V]
    y[Y_VEHICLE_ACCEL] = xd[X_AX]
    y[Y_DRIVESHAFT_TORQUE] = xd[X_TDS]
    y[Y_SYNC_SLIP] = xt[TS_SSLIP]
    y[Y_SYNC_TORQUE] = xt[TS_STORQUE]
    y[Y_DOG_TORQUE] = xt[TS_TDOG]
    y[Y_ENERGY_CLUTCH] = xd[X_ECL]
    y[Y_ENERGY_SYNC] = xd[X_ESYNC]
    y[Y_FAULT_FLAGS] = xd[X_FAULTS]


@kernel
def plant_tick(xe: np.ndarray, xd: np.ndarray, xt: np.ndarray, u: np.ndarray,
               y: np.ndarray, scratch: np.ndarray, pd: PlantData, n_sub: int,
               dt: float) -> None:
    """One tick: sanitize inputs, n_sub substeps of dt, write the outputs.

    scratch: SCRATCH-sized work array (engine inputs/outputs, cone forces, the tick's
    constants), so the loop allocates nothing.
    """
    _sanitize(u, pd)
    _tick_constants(u, scratch, pd, dt)
    for _ in range(n_sub):
        plant_substep(xe, xd, xt, u, scratch, pd, dt)
    flush_tiny(xe)
    flush_tiny(xd)
    flush_tiny(xt)
    _write_outputs(xe, xd, xt, scratch[SC_EO:SC_EO_END], y, pd)


@kernel
def _copy_row(src: np.ndarray, dst: np.ndarray) -> None:
    """dst[:] = src for two 1-D arrays of one length, element by element (a slice
    assignment would need numba's runtime for its overlap check, and cost more than
    the copy at one tick's outputs)."""
    if dst.shape[0] != src.shape[0]:
        raise ValueError("row length does not match")
    for i in range(src.shape[0]):
        dst[i] = src[i]


@kernel
def plant_run(xe: np.ndarray, xd: np.ndarray, xt: np.ndarray, u: np.ndarray,
              y: np.ndarray, scratch: np.ndarray, pd: PlantData, n_sub: int, dt: float,
              n_ticks: int, trace: np.ndarray) -> None:
    """n_ticks ticks with constant inputs; if trace has rows, tick k's outputs go to
    trace[k]."""
    record = trace.shape[0] >= n_ticks
    for k in range(n_ticks):
        plant_tick(xe, xd, xt, u, y, scratch, pd, n_sub, dt)
        if record:
            _copy_row(y, trace[k])


@kernel
def plant_play(xe: np.ndarray, xd: np.ndarray, xt: np.ndarray, u: np.ndarray,
               y: np.ndarray, scratch: np.ndarray, pd: PlantData, n_sub: int, dt: float,
               schedule: np.ndarray, trace: np.ndarray) -> None:
    """One tick per row of schedule (inputs), outputs of each tick into trace."""
    for k in range(schedule.shape[0]):
        _copy_row(schedule[k], u)
        plant_tick(xe, xd, xt, u, y, scratch, pd, n_sub, dt)
        _copy_row(y, trace[k])


# ---------------------------------------------------------------------------
# The Plant object
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class OperatingPoint:
    """Where :meth:`Plant.initialize` starts: SI units."""

    gear: int = 1                 # engaged gear, 0 = neutral
    vehicle_speed: float = 0.0    # m/s
    engine_speed: float | None = None  # rad/s; None: from vehicle speed and gear (or idle)
    clutch_closed: bool = True
    throttle: float = 0.0         # 0..1, initial air path state
    line_pressure: float | None = None  # Pa; None: the setpoint at full line current


class Plant:
    """The powertrain plant. Construct, :meth:`initialize`, then :meth:`step`."""

    IDLE_SPEED = 800.0 * math.pi / 30.0

    def __init__(self, params: PlantParams | None = None, substeps: int | None = None) -> None:
        """substeps: override the parameter file's substeps per tick (offline runs that
        trade crank resolution for speed; see the convergence study)."""
        self.params = params if params is not None else load_params()
        self.data = pack_plant(self.params)
        if substeps is not None and not 1 <= substeps <= 1000:
            raise ParameterError("Plant()", "substeps", f"value {substeps} out of range "
                                 "[1, 1000]")
        self.n_sub = substeps or self.params.plant.substeps_per_tick
        self.tick = self.params.plant.tick
        self.dt = self.tick / self.n_sub
        self.xe = E.new_engine_state()
        self.xd = np.zeros(DRIVE_STATE.size)
        self.xt = np.zeros(TRANS_STATE.size)
        self.u = S.INPUT_DEFAULT.copy()
        self.y = np.zeros(len(S.OUTPUTS))
        self.scratch = np.zeros(SCRATCH.size)
        self._state = "instantiated"
        self._no_trace = np.zeros((0, len(S.OUTPUTS)))
        self._run = None        # plant_run's compiled entry for our own arrays (initialize)

    # --- lifecycle -----------------------------------------------------------
    def initialize(self, op: OperatingPoint | None = None) -> None:
        """Set the state to the operating point; all speeds consistent, no twist."""
        op = op or OperatingPoint()
        n_gears = len(self.params.driveline.gear_ratios)
        if not 0 <= op.gear <= n_gears:
            raise PlantStateError(f"initialize: gear {op.gear} not in 0..{n_gears}")
        veh, d = self.params.vehicle, self.params.driveline
        w_wheel = op.vehicle_speed / veh.wheel_radius
        w_out = w_wheel * d.final_drive_ratio
        w_in = w_out * d.gear_ratios[op.gear - 1] if op.gear > 0 else 0.0
        if op.engine_speed is not None:
            w_e = op.engine_speed
        elif op.gear > 0 and op.clutch_closed:
            w_e = w_in
        else:
            w_e = self.IDLE_SPEED
        if op.clutch_closed:
            if op.gear == 0:
                w_in = w_e
            elif abs(w_in - w_e) > 1e-9:
                raise PlantStateError("initialize: with the clutch closed and a gear in, the "
                                      "engine speed must match the vehicle speed")
        w_c = w_e if op.clutch_closed else w_in
        E.engine_initialize(self.xe, self.data.engine, w_e, op.throttle)
        self.xd[:] = 0.0
        self.xd[X_WCP] = w_e
        self.xd[X_WCS] = w_c
        self.xd[X_WIN] = w_in
        self.xd[X_WOUT] = w_out
        self.xd[X_WL] = self.xd[X_WR] = w_wheel
        self.xd[X_V] = op.vehicle_speed
        self.xd[X_CPOS] = 1.0 if op.clutch_closed else 0.0
        f_in = float(np.interp(self.xd[X_CPOS], self.data.clutch.clamp_x,
                               self.data.clutch.clamp_y))
        self.xd[X_F:X_F + self.params.clutch.faces] = f_in
        p_line = op.line_pressure
        if p_line is None:
            p_line = float(self.params.transmission.line_pressure_setpoint.y.max())
        transmission_initialize(self.xt, self.data.trans, op.gear, p_line)
        self.u[:] = S.INPUT_DEFAULT
        self.u[I_THROTTLE] = op.throttle
        self.u[I_CLUTCH] = 1.0 if op.clutch_closed else 0.0
        self.u[I_LINE] = float(self.params.transmission.line_pressure_setpoint.x[-1]) \
            if op.line_pressure is None else self.u[I_LINE]
        self._write_initial_outputs()
        self._bind_run()            # compiled code loaded now, not in the first (timed) tick
        self._state = "initialized"

    def _bind_run(self) -> None:
        """The per-tick path of the servers: plant_run's compiled entry for our own
        arrays, skipping numba's type dispatch (~5 us a call; only these arrays of
        fixed types ever go through it)."""
        self._run = entry_point(plant_run, self.xe, self.xd, self.xt, self.u, self.y,
                                self.scratch, self.data, self.n_sub, self.dt, 1, self._no_trace)

    def _write_initial_outputs(self) -> None:
        self.scratch[:] = 0.0
        eo = self.scratch[SC_EO:SC_EO + E.ENGINE_OUTPUTS.size]
        eo[E.O_WAVG] = self.xe[E.S_OMEGA]
        _write_outputs(self.xe, self.xd, self.xt, eo, self.y, self.data)

    def step(self, n_ticks: int = 1, trace: np.ndarray | None = None) -> np.ndarray:
        """Advance n_ticks ticks (of ``tick`` s each) with the current inputs.

        trace: optional (n_ticks, n_outputs) array receiving every tick's outputs.
        Returns the outputs after the last tick (a view that the next step updates).
        """
        if self._state != "initialized":
            raise PlantStateError(f"step: plant is {self._state}, call initialize() first")
        if trace is not None:
            plant_run(self.xe, self.xd, self.xt, self.u, self.y, self.scratch, self.data,
                      self.n_sub, self.dt, n_ticks, trace)
            return self.y
        self._run(self.xe, self.xd, self.xt, self.u, self.y, self.scratch, self.data,
                  self.n_sub, self.dt, int(n_ticks), self._no_trace)
        return self.y

    def play(self, schedule: np.ndarray, trace: np.ndarray) -> None:
        """One tick per row of ``schedule`` (n_ticks x n_inputs, SI), outputs into
        ``trace`` (n_ticks x n_outputs): an offline run without per-tick Python."""
        if self._state != "initialized":
            raise PlantStateError(f"play: plant is {self._state}, call initialize() first")
        if schedule.shape[1] != self.u.shape[0] or trace.shape != (schedule.shape[0],
                                                                    self.y.shape[0]):
            raise ValueError("play: schedule must be (n, n_inputs) and trace (n, n_outputs)")
        plant_play(self.xe, self.xd, self.xt, self.u, self.y, self.scratch, self.data,
                   self.n_sub, self.dt, np.ascontiguousarray(schedule, dtype=float), trace)

    def terminate(self) -> None:
        self._state = "terminated"

    # --- named access ----------------------------------------------------------
    def set_input(self, name: str, value: float) -> None:
        try:
            self.u[S.INPUT_INDEX[name]] = value
        except KeyError:
            raise KeyError(f"unknown plant input {name!r}; inputs: "
                           f"{', '.join(s.name for s in S.INPUTS)}") from None

    def set_inputs(self, **values: float) -> None:
        for k, v in values.items():
            self.set_input(k, v)

    def output(self, name: str) -> float:
        try:
            return float(self.y[S.OUTPUT_INDEX[name]])
        except KeyError:
            raise KeyError(f"unknown plant output {name!r}") from None

    def outputs(self) -> dict[str, float]:
        return {s.name: float(self.y[i]) for i, s in enumerate(S.OUTPUTS)}

    @property
    def time(self) -> float:
        return float(self.xd[X_TIME])

    # --- energy bookkeeping ------------------------------------------------------
    def stored_energy(self) -> float:
        """Kinetic energy of every inertia plus spring energy of every coupling, J."""
        pd, xe, xd = self.data, self.xe, self.xd
        ep, tb = pd.engine.p, pd.engine.tables
        j_e = ep[E.P_J]
        for i in range(int(ep[E.P_NCYL])):
            phi = (xe[E.S_THETA] - tb.delta[i]) % E.FOUR_PI
            j_e += ep[E.P_MOSC] * E.slider_crank(phi, ep[E.P_R], ep[E.P_LAM])[1] ** 2
        cp, tp, vp, k = pd.clutch.p, pd.trans.p, pd.vehicle.p, pd.couplings
        kinetic = 0.5 * (j_e * xe[E.S_OMEGA] ** 2 + cp[CP_JP] * xd[X_WCP] ** 2
                         + cp[CP_JS] * xd[X_WCS] ** 2 + tp[TP_JIN] * xd[X_WIN] ** 2
                         + tp[TP_JOUT] * xd[X_WOUT] ** 2
                         + vp[VP_JW] * (xd[X_WL] ** 2 + xd[X_WR] ** 2)
                         + vp[VP_MEQ] * xd[X_V] ** 2)
        springs = 0.5 * (k[CK1] * xd[X_TW1] ** 2 + k[CK2] * xd[X_TW2] ** 2
                         + 2.0 * vp[VP_KDS] * xd[X_TWDS] ** 2)
        return float(kinetic + springs)

    def energy_ledger(self) -> dict[str, float]:
        """Work put in by engine and motor, and every dissipation/potential sink, J."""
        xd = self.xd
        return {"work_in": float(xd[X_EIN]), "clutch": float(xd[X_ECL]),
                "synchronizers": float(xd[X_ESYNC]), "dog_engagement": float(xd[X_EDOG]),
                "coupling_dampers": float(xd[X_EDAMP]), "gearbox_drag": float(xd[X_EDRAG]),
                "tyre_slip": float(xd[X_ETYRE]), "aero": float(xd[X_EAERO]),
                "rolling": float(xd[X_EROLL]), "brakes": float(xd[X_EBRAKE]),
                "grade_potential": float(xd[X_EGRADE])}
