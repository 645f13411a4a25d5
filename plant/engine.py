"""Turbocharged engine with cylinder-resolved torque (thesis 5.2, eqs. 30-53).

Each cylinder i runs at its own phase ``phi_i = theta - delta_i`` (0 = its
gas-exchange TDC, 360 deg = firing TDC, thesis 5.2.1), and contributes, through
the exact slider-crank kinematics ``s(phi)`` (eq. 30) and ``ds/dphi`` (eqs. 49-50):

* the oscillating-mass torque ``m s' s'' omega^2`` (eq. 31, exact, no series);
* the polytropic gas torque without combustion ``(p - p_amb) A s'`` (eqs. 34-36),
  with the start-of-compression pressure latched at BDC from throttle, speed and
  boost (the improvement thesis 5.2.1.5 names);
* the combustion torque pulse ``a phi'^2 exp(-b phi')`` on 360..540 deg (eqs. 37-44),
  normalised exactly on that window so its 720 deg mean is the indicated torque.

Mean-value parts: indicated torque maps for the naturally aspirated and the turbo
share (5.2.1.6, eq. 52), looked up with the speed averaged over the last 720 deg
(5.2.1.7); friction from the mechanical efficiency with the 2/3 speed + 1/3 load
split (eqs. 45-48); throttle actuator, intake filling and turbo PT1 (5.2.1.8,
eq. 53). Falling boost uses at most the wastegate's time constant: closing the
throttle opens the diverter valve, as on any turbo petrol engine. The dead time of half a crank revolution is physical here: a cylinder
latches its charge at BDC (start of compression) and fires 180 deg later. Spark
retard, ignition cut and the rev limiter act at the cylinder's firing TDC, i.e.
within one combustion. The crank is a lumped inertia plus the exact
angle-dependent inertia of the oscillating masses (Lagrange), with Karnopp
sticking at standstill; it never turns backwards.

All kernels are ``numba.njit`` (:data:`plant.jit.kernel`) on flat arrays indexed by the
layouts below.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from plant.emotor import emotor_advance, emotor_lag, pack_emotor, reflected_inertia
from plant.jit import inlined_kernel, kernel
from plant.layout import Layout
from plant.tables import bracket, interp1_clamped, interp2_clamped, lookup1, lookup2
from plant.params import EngineParams, PlantParams, firing_tdc_angles

FOUR_PI = 4.0 * math.pi
N_CYL_MAX = 12
N_AVG_BINS = 120          # 720 deg / 6 deg: resolution of the averaged speed
AVG_BIN = FOUR_PI / N_AVG_BINS
W_STICK = 0.5             # rad/s, Karnopp stick band of the crank at standstill

# --- scalar parameters ------------------------------------------------------
ENGINE_PARAMS = Layout("engine_params", (
    ("n_cyl", 1), ("r", 1), ("lam", 1), ("area", 1), ("v_c", 1), ("v_s", 1),
    ("m_osc", 1), ("j_crank", 1),
    ("poly_n", 1), ("p_amb", 1), ("p_man_closed", 1), ("p_man_wot", 1),
    ("p_boost_max", 1), ("tc_peak", 1), ("phi_max", 1), ("w_fire_min", 1),
    ("fr_ref", 1), ("w_rated", 1), ("fr_speed_share", 1), ("fr_static", 1),
    ("tau_throttle", 1), ("k_fill", 1), ("fill_load_factor", 1), ("tau_fill_max", 1),
    ("tau_tc", 1), ("w_tc_ref", 1), ("tc_exp", 1), ("tau_tc_min", 1),
    ("tau_tc_max", 1), ("tau_tc_wg", 1), ("tau_tc_e", 1),
    ("w_rev_limit", 1), ("w_rev_hyst", 1), ("retard_max", 1),
))
P = ENGINE_PARAMS
P_NCYL, P_R, P_LAM, P_AREA, P_VC, P_VS = P.n_cyl, P.r, P.lam, P.area, P.v_c, P.v_s
P_MOSC, P_J = P.m_osc, P.j_crank
P_POLY, P_PAMB, P_PMAN0, P_PMAN1 = P.poly_n, P.p_amb, P.p_man_closed, P.p_man_wot
P_PBOOST, P_TCPEAK, P_PHIMAX, P_WFIRE = P.p_boost_max, P.tc_peak, P.phi_max, P.w_fire_min
P_FRREF, P_WRATED, P_FRSHARE, P_FRSTATIC = P.fr_ref, P.w_rated, P.fr_speed_share, P.fr_static
P_TAUTH, P_KFILL, P_FILLLOAD, P_TAUFILLMAX = (P.tau_throttle, P.k_fill, P.fill_load_factor,
                                             P.tau_fill_max)
P_TAUTC, P_WTCREF, P_TCEXP, P_TAUTCMIN = P.tau_tc, P.w_tc_ref, P.tc_exp, P.tau_tc_min
P_TAUTCMAX, P_TAUTCWG, P_TAUTCE = P.tau_tc_max, P.tau_tc_wg, P.tau_tc_e
P_WREV, P_WREVHYST, P_RETMAX = P.w_rev_limit, P.w_rev_hyst, P.retard_max

# --- state -----------------------------------------------------------------
ENGINE_STATE = Layout("engine_state", (
    ("theta", 1),        # rad, crank angle in [0, 4 pi), 0 = cylinder 1 gas-exchange TDC
    ("omega", 1),        # rad/s, crank speed (instantaneous)
    ("time", 1),         # s, engine clock (for the 720 deg average)
    ("throttle", 1),     # 1, actual throttle position after the actuator PT1
    ("m_na", 1),         # N*m, NA indicated torque after the intake-filling PT1
    ("m_tc", 1),         # N*m, turbo indicated torque after the turbo PT1 (eq. 53)
    ("m_em", 1),         # N*m, e-motor torque at the crank
    ("cut_acc", 1),      # 1, ignition-cut accumulator (spreads cuts evenly)
    ("rev_cut", 1),      # 0/1, rev limiter fuel cut active
    ("avg_bin", 1),      # index of the 6 deg bin theta is in
    ("avg_t_prev", 1),   # s, time this bin was entered one cycle ago
    ("avg_times", N_AVG_BINS),  # s, time each bin boundary was last crossed
    ("charge", N_CYL_MAX),      # N*m, indicated torque share latched at BDC
    ("p0", N_CYL_MAX),          # Pa, start-of-compression pressure latched at BDC
    ("comb_mean", N_CYL_MAX),   # N*m, cycle-mean torque of the current combustion
    ("comb_a", N_CYL_MAX),      # N*m/rad^2, eq. 37 a of the current combustion
    ("comb_b", N_CYL_MAX),      # 1/rad, eq. 37 b of the current combustion
))
S = ENGINE_STATE
S_THETA, S_OMEGA, S_TIME, S_THROTTLE = S.theta, S.omega, S.time, S.throttle
S_MNA, S_MTC, S_MEM, S_CUTACC, S_REVCUT = S.m_na, S.m_tc, S.m_em, S.cut_acc, S.rev_cut
S_AVGBIN, S_AVGTPREV, S_AVGT = S.avg_bin, S.avg_t_prev, S.avg_times
S_CHARGE, S_P0, S_CMEAN, S_CA, S_CB = S.charge, S.p0, S.comb_mean, S.comb_a, S.comb_b

# --- inputs ----------------------------------------------------------------
ENGINE_INPUTS = Layout("engine_inputs", (
    ("throttle", 1),     # 1, throttle demand 0..1
    ("retard", 1),       # rad, ignition retard from base timing (>= 0)
    ("cut", 1),          # cylinders to cut per n_cyl firings (0..n_cyl, may be fractional)
    ("em_demand", 1),    # 1, e-motor demand -1..1 of available torque
    ("eturbo", 1),       # 1, electric turbo assist 0..1
    ("wastegate", 1),    # 1, wastegate opening 0..1
    ("load", 1),         # N*m, external load torque on the crank (opposing rotation)
))
U_THROTTLE, U_RETARD, U_CUT = ENGINE_INPUTS.throttle, ENGINE_INPUTS.retard, ENGINE_INPUTS.cut
U_EM, U_ETURBO, U_WG, U_LOAD = (ENGINE_INPUTS.em_demand, ENGINE_INPUTS.eturbo,
                                ENGINE_INPUTS.wastegate, ENGINE_INPUTS.load)

# --- outputs (written every substep) ----------------------------------------
ENGINE_OUTPUTS = Layout("engine_outputs", (
    ("theta", 1),        # rad, crank angle the torques below were evaluated at
    ("omega", 1),        # rad/s, crank speed at that angle
    ("m_mass", 1),       # N*m, oscillating-mass torque M_m (subtracted, eq. 51)
    ("m_gas", 1),        # N*m, gas torque without combustion M_g,tp
    ("m_comb", 1),       # N*m, combustion torque M_g,comb
    ("m_fric", 1),       # N*m, friction torque M_r (subtracted)
    ("m_eng", 1),        # N*m, engine crank torque eq. 51 (without e-motor)
    ("m_em", 1),         # N*m, e-motor torque at the crank
    ("m_ind", 1),        # N*m, cycle-mean indicated torque of the current combustions
    ("m_eff", 1),        # N*m, cycle-mean effective torque estimate m_ind - m_fric
    ("m_na", 1),         # N*m, NA indicated torque (after filling PT1)
    ("m_tc", 1),         # N*m, turbo indicated torque (after turbo PT1)
    ("omega_avg", 1),    # rad/s, speed averaged over the last 720 deg
    ("throttle", 1),     # 1, actual throttle position
    ("p_intake", 1),     # Pa, start-of-compression pressure a cylinder would latch now
    ("cyl_mass", N_CYL_MAX),
    ("cyl_gas", N_CYL_MAX),
    ("cyl_comb", N_CYL_MAX),
    ("cyl_p", N_CYL_MAX),       # Pa, cylinder pressure (motoring part)
))
O = ENGINE_OUTPUTS
O_THETA, O_OMEGA = O.theta, O.omega
O_MMASS, O_MGAS, O_MCOMB, O_MFRIC, O_MENG, O_MEM = (O.m_mass, O.m_gas, O.m_comb,
                                                   O.m_fric, O.m_eng, O.m_em)
O_MIND, O_MEFF, O_MNA, O_MTC, O_WAVG, O_THROTTLE, O_PINT = (
    O.m_ind, O.m_eff, O.m_na, O.m_tc, O.omega_avg, O.throttle, O.p_intake)
O_CMASS, O_CGAS, O_CCOMB, O_CP = O.cyl_mass, O.cyl_gas, O.cyl_comb, O.cyl_p


class EngineTables(NamedTuple):
    """Array data of the engine kernel (SI units)."""

    delta: np.ndarray       # rad, gas-exchange TDC angle of each cylinder
    sin_delta: np.ndarray   # sin(delta), cos(delta): cylinder phases by angle addition
    cos_delta: np.ndarray
    map_w: np.ndarray       # rad/s, map speed axis (increasing)
    map_th: np.ndarray      # 1, map throttle axis
    map_na: np.ndarray      # N*m, NA indicated torque [speed, throttle]
    map_tc: np.ndarray      # N*m, turbo indicated torque [speed, throttle]
    fl_na_ind: np.ndarray   # N*m, NA indicated full-load torque over map_w
    fl_eff: np.ndarray      # N*m, effective full-load torque over map_w
    retard_x: np.ndarray    # rad
    retard_y: np.ndarray    # 1, torque efficiency


class EngineData(NamedTuple):
    """Everything the engine kernel needs besides state and inputs."""

    p: np.ndarray           # ENGINE_PARAMS vector
    pe: np.ndarray          # EMOTOR_PARAMS vector
    tables: EngineTables


# ---------------------------------------------------------------------------
# Packing: parameters -> arrays
# ---------------------------------------------------------------------------


def friction_reference(e: EngineParams) -> float:
    """Friction at full load and rated speed, N*m (eqs. 45-47 with eta_m)."""
    t = e.torque
    return float(t.full_load_torque(t.rated_speed)) * (1.0 / t.mechanical_efficiency - 1.0)


def build_maps(e: EngineParams) -> tuple[np.ndarray, ...]:
    """Indicated torque maps over (speed, throttle) from the full-load curves.

    Thesis 5.2.1.6: the normalised torque at constant throttle over the speed band
    is y = k cos(pi s_i/s_tot) + d (eq. 52), s_i/s_tot the normalised speed sample;
    maps = y x full-load curve. The full-load curves are effective (brake) torque,
    the public figures; friction at full load (eq. 48 with load 1) is added to the
    NA share to make them indicated.
    """
    t = e.torque
    fl, na = t.full_load_torque, t.na_full_load_torque
    # uniform grid plus the curves' own points, so full load is reproduced exactly
    w = np.union1d(np.linspace(fl.x[0], fl.x[-1], t.map_speed_points), fl.x)
    th = t.norm_k.x.copy()
    s = (w - w[0]) / (w[-1] - w[0])
    y = t.norm_k.y[None, :] * np.cos(np.pi * s)[:, None] + t.norm_d.y[None, :]
    r = friction_reference(e)
    fr_full = r * (t.friction_speed_share * w / t.rated_speed + (1 - t.friction_speed_share))
    na_ind = na(w) + fr_full
    tc = fl(w) - na(w)
    return w, th, y * na_ind[:, None], y * tc[:, None], na_ind, fl(w)


def pack_engine(params: PlantParams) -> EngineData:
    """Pack validated parameters into the engine kernel's arrays."""
    e = params.engine
    g, c, t, d, iv = e.geometry, e.combustion, e.torque, e.delays, e.interventions
    p = np.zeros(ENGINE_PARAMS.size)
    r = 0.5 * g.stroke
    area = 0.25 * math.pi * g.bore ** 2
    v_s = area * g.stroke
    p[P_NCYL] = g.cylinders
    p[P_R] = r
    p[P_LAM] = r / g.conrod_length
    p[P_AREA] = area
    p[P_VS] = v_s
    p[P_VC] = v_s / (g.compression_ratio - 1.0)
    p[P_MOSC] = g.piston_mass + g.conrod_oscillating_mass
    p[P_J] = g.inertia + reflected_inertia(params.emotor)
    p[P_POLY] = c.polytropic_exponent
    p[P_PAMB] = c.ambient_pressure
    p[P_PMAN0] = c.manifold_pressure_closed
    p[P_PMAN1] = c.manifold_pressure_wot
    p[P_PBOOST] = c.boost_pressure_max
    p[P_PHIMAX] = c.phi_max
    p[P_WFIRE] = c.min_firing_speed
    p[P_FRREF] = friction_reference(e)
    p[P_WRATED] = t.rated_speed
    p[P_FRSHARE] = t.friction_speed_share
    p[P_FRSTATIC] = t.static_friction
    p[P_TAUTH] = d.throttle_time_constant
    # manifold filling: tau = V_m / (eta_v V_d omega / 4 pi)  (filling-emptying model)
    p[P_KFILL] = FOUR_PI * d.manifold_volume_ratio / d.volumetric_efficiency
    p[P_FILLLOAD] = d.filling_load_factor
    p[P_TAUFILLMAX] = d.filling_time_constant_max
    p[P_TAUTC] = d.turbo_time_constant
    p[P_WTCREF] = d.turbo_reference_speed
    p[P_TCEXP] = d.turbo_flow_exponent
    p[P_TAUTCMIN] = d.turbo_time_constant_min
    p[P_TAUTCMAX] = d.turbo_time_constant_max
    p[P_TAUTCWG] = d.turbo_time_constant_wastegate
    p[P_TAUTCE] = d.turbo_time_constant_eassist
    p[P_WREV] = iv.rev_limit
    p[P_WREVHYST] = iv.rev_limit_hysteresis
    p[P_RETMAX] = iv.retard_efficiency.x[-1]
    map_w, map_th, map_na, map_tc, fl_na_ind, fl_eff = build_maps(e)
    p[P_TCPEAK] = max(float(map_tc.max()), 1.0)
    delta = np.zeros(N_CYL_MAX)
    delta[:g.cylinders] = firing_tdc_angles(g)
    tables = EngineTables(
        delta=delta, sin_delta=np.sin(delta), cos_delta=np.cos(delta), map_w=map_w, map_th=map_th,
        map_na=np.ascontiguousarray(map_na), map_tc=np.ascontiguousarray(map_tc),
        fl_na_ind=fl_na_ind, fl_eff=fl_eff,
        retard_x=iv.retard_efficiency.x.copy(), retard_y=iv.retard_efficiency.y.copy())
    return EngineData(p=p, pe=pack_emotor(params.emotor), tables=tables)


# ---------------------------------------------------------------------------
# Small kernels
# ---------------------------------------------------------------------------


@kernel
def pt1(y: float, u: float, tau: float, dt: float) -> float:
    """First-order lag tau*dy/dt + y = u, exact for u constant over dt."""
    return pt1_advance(y, u, pt1_factor(tau, dt))


@kernel
def pt1_factor(tau: float, dt: float) -> float:
    """1 - exp(-dt/tau): the exact PT1 step factor; constant for a fixed tau and dt."""
    return 1.0 - math.exp(-dt / tau)


@kernel
def pt1_advance(y: float, u: float, k: float) -> float:
    """One PT1 step with the precomputed factor k = :func:`pt1_factor` (tau, dt)."""
    return y + (u - y) * k


@kernel
def step_factors(p: np.ndarray, pe: np.ndarray, dt: float) -> tuple[float, float]:
    """PT1 factors of the engine's fixed time constants for substep dt: (throttle
    actuator, e-motor). A caller running many substeps of one dt computes them once."""
    return pt1_factor(p[P_TAUTH], dt), emotor_lag(pe, dt)


@kernel
def slider_crank(phi: float, r: float, lam: float) -> tuple[float, float, float]:
    """Exact slider-crank kinematics at crank angle phi; see :func:`slider_crank_sc`."""
    return slider_crank_sc(math.sin(phi), math.cos(phi), r, lam)


@kernel
def slider_crank_sc(sn: float, cs: float, r: float, lam: float) -> tuple[float, float, float]:
    """Exact slider-crank kinematics: s, ds/dphi, d2s/dphi2 (m, m/rad, m/rad^2).

    s = r (1 + 1/lam - cos phi - sqrt(1 - lam^2 sin^2 phi)/lam)          (eq. 30)
    ds/dphi = r (sin phi + lam sin 2phi / (2 w))                         (eqs. 49, 50)
    d2s/dphi2 = r (cos phi + lam cos 2phi / w + lam^3 sin^2 2phi / (4 w^3))
    with w = sqrt(1 - lam^2 sin^2 phi); lam = crank radius / conrod length.
    Takes sin(phi), cos(phi) so a caller can get every cylinder's from one sin/cos of
    the crank angle by the angle-addition rule.
    """
    s2 = 2.0 * sn * cs
    c2 = cs * cs - sn * sn
    w = math.sqrt(1.0 - lam * lam * sn * sn)
    s = r * (1.0 + 1.0 / lam - cs - w / lam)
    ds = r * (sn + lam * s2 / (2.0 * w))
    dds = r * (cs + lam * c2 / w + lam ** 3 * s2 * s2 / (4.0 * w * w * w))
    return s, ds, dds


@kernel
def cylinder_pressure(phi: float, s: float, p0: float, p: np.ndarray) -> float:
    """Motoring cylinder pressure, Pa (eqs. 34, 35).

    Polytropic compression/expansion p0 (V0/V)^n on 180..540 deg with V0 the volume
    at BDC; p0 during the gas exchange strokes. phi in [0, 4 pi), s piston travel.
    """
    if phi <= math.pi or phi >= 3.0 * math.pi:
        return p0
    v = p[P_VC] + p[P_AREA] * s
    return p0 * ((p[P_VC] + p[P_VS]) / v) ** p[P_POLY]


@kernel
def pulse_integral(b: float) -> float:
    """Integral of phi'^2 exp(-b phi') over the combustion window 0..pi (rad^3).

    Closed form (2/b^3)(1 - e^{-b pi}(1 + b pi + (b pi)^2/2)). Thesis eq. 43 uses the
    integral to infinity; normalising on the real window makes eq. 40 exact.
    """
    x = b * math.pi
    return 2.0 / b ** 3 * (1.0 - math.exp(-x) * (1.0 + x + 0.5 * x * x))


@kernel
def combustion_torque(phi: float, a: float, b: float) -> float:
    """Combustion torque pulse a phi'^2 exp(-b phi'), phi' = phi - 360 deg (eqs. 37, 38)."""
    if phi <= 2.0 * math.pi or phi >= 3.0 * math.pi:
        return 0.0
    x = phi - 2.0 * math.pi
    return a * x * x * math.exp(-b * x)


@kernel
def friction_torque(m_ind: float, omega: float, fl_eff: float, p: np.ndarray) -> float:
    """Mean friction torque, N*m (eqs. 45-48).

    M_r = M_r,ref (s_n omega/omega_rated + (1 - s_n) M_e/M_e,full_load) with
    M_e = M_i - M_r solved in closed form; the load term is zero when M_e <= 0
    (motoring). M_r,ref is the friction at full load and rated speed.
    """
    r = p[P_FRREF]
    sn = p[P_FRSHARE]
    m_r0 = r * sn * omega / p[P_WRATED]
    if m_ind <= m_r0 or fl_eff <= 0.0:
        return m_r0
    k = r * (1.0 - sn) / fl_eff
    return (m_r0 + k * m_ind) / (1.0 + k)


@kernel
def turbo_time_constant(omega_avg: float, load: float, wastegate: float,
                        eturbo: float, p: np.ndarray) -> float:
    """Turbo PT1 time constant, s (eq. 53, thesis 5.2.2).

    Inversely proportional to the exhaust flow (speed x load) to the power tc_exp,
    T_tc at the reference speed and full load, clamped; an open wastegate blends to
    the faster dump constant, electric assist to the fastest one.
    """
    flow = max(omega_avg / p[P_WTCREF], 1e-3) * max(load, 0.05)
    tau = p[P_TAUTC] * flow ** (-p[P_TCEXP])
    tau = min(p[P_TAUTCMAX], max(p[P_TAUTCMIN], tau))
    tau = (1.0 - wastegate) * tau + wastegate * min(tau, p[P_TAUTCWG])
    return (1.0 - eturbo) * tau + eturbo * min(tau, p[P_TAUTCE])


@kernel
def filling_time_constant(omega_avg: float, load: float, p: np.ndarray) -> float:
    """Intake filling PT1 time constant, s: 4 pi V_m/(eta_v V_d omega), slower at low load."""
    tau = p[P_KFILL] / max(omega_avg, 1.0) * (1.0 + p[P_FILLLOAD] * (1.0 - load))
    return min(tau, p[P_TAUFILLMAX])


@kernel
def _clip01(x: float) -> float:
    if not (x == x):  # NaN never reaches the physics
        return 0.0
    return min(1.0, max(0.0, x))


# ---------------------------------------------------------------------------
# 720 deg averaged speed (thesis 5.2.1.7)
# ---------------------------------------------------------------------------


@kernel
def averaged_speed(x: np.ndarray) -> float:
    """Mean speed over the last 720 deg of crank rotation, rad/s.

    4 pi / (t_now - t(theta_now - 4 pi)); the time a cycle ago is interpolated
    between the two bin-boundary crossings recorded then. Exact for any speed
    trace that is periodic over the window, and falls smoothly to 0 at a stall.
    """
    k = int(x[S_AVGBIN])
    frac = (x[S_THETA] - k * AVG_BIN) / AVG_BIN
    t_next = x[S_AVGT + (k + 1) % N_AVG_BINS]
    t_ago = x[S_AVGTPREV] + frac * (t_next - x[S_AVGTPREV])
    span = x[S_TIME] - t_ago
    if span <= 1e-9:
        return x[S_OMEGA]
    return FOUR_PI / span


@kernel
def _record_crossings(x: np.ndarray, th_old: float, th_new: float, t_old: float,
                      dt: float) -> None:
    """Record the times theta crossed 6 deg bin boundaries in (th_old, th_new]."""
    k = int(x[S_AVGBIN])
    boundary = (k + 1) * AVG_BIN
    while th_new >= boundary:
        t_cross = t_old + dt * (boundary - th_old) / (th_new - th_old)
        k = (k + 1) % N_AVG_BINS
        x[S_AVGTPREV] = x[S_AVGT + k]
        x[S_AVGT + k] = t_cross
        boundary += AVG_BIN
    x[S_AVGBIN] = k


@kernel
def advance_crank_clock(x: np.ndarray, theta_new: float, dt: float) -> None:
    """Move crank angle and engine clock on by one substep (theta_new unwrapped).

    Records the 720 deg history for :func:`averaged_speed` and wraps theta to
    [0, 4 pi).
    """
    _record_crossings(x, x[S_THETA], theta_new, x[S_TIME], dt)
    if theta_new >= FOUR_PI:
        theta_new -= FOUR_PI
        x[S_AVGBIN] = int(theta_new / AVG_BIN) % N_AVG_BINS
    x[S_THETA] = theta_new
    x[S_TIME] += dt


# ---------------------------------------------------------------------------
# Combustion events
# ---------------------------------------------------------------------------


@kernel
def _crossed(phi_old: float, dphi: float, mark: float) -> bool:
    """True if phase phi_old -> phi_old + dphi passed `mark` (mod 4 pi)."""
    return (phi_old < mark <= phi_old + dphi) or (phi_old < mark + FOUR_PI <= phi_old + dphi)


@kernel
def _intake_pressure(x: np.ndarray, load_na: float, p: np.ndarray) -> float:
    """Start-of-compression pressure, Pa: manifold pressure from NA load plus boost."""
    boost = p[P_PBOOST] * min(1.0, max(0.0, x[S_MTC] / p[P_TCPEAK]))
    return p[P_PMAN0] + (p[P_PMAN1] - p[P_PMAN0]) * load_na + boost


@kernel
def _fire(x: np.ndarray, i: int, u: np.ndarray, omega: float, omega_avg: float,
          p: np.ndarray, tb: EngineTables) -> None:
    """Decide cylinder i's combustion at its firing TDC and latch the pulse shape."""
    n = p[P_NCYL]
    # rev limiter with hysteresis (fuel cut)
    if omega > p[P_WREV]:
        x[S_REVCUT] = 1.0
    elif omega < p[P_WREV] - p[P_WREVHYST]:
        x[S_REVCUT] = 0.0
    cut_req = u[U_CUT]
    if not (cut_req == cut_req):
        cut_req = 0.0
    x[S_CUTACC] += min(n, max(0.0, cut_req)) / n
    skip = False
    if x[S_CUTACC] >= 1.0 - 1e-9:
        x[S_CUTACC] -= 1.0
        skip = True
    retard = u[U_RETARD]
    if not (retard == retard):
        retard = 0.0
    retard = min(p[P_RETMAX], max(0.0, retard))
    eff = interp1_clamped(tb.retard_x, tb.retard_y, retard)
    b = 2.0 / (p[P_PHIMAX] + retard)            # eq. 44, peak moved by the retard
    if skip or x[S_REVCUT] > 0.5 or omega_avg < p[P_WFIRE]:
        mean = 0.0
    else:
        mean = x[S_CHARGE + i] * eff
    x[S_CMEAN + i] = mean
    x[S_CB + i] = b
    x[S_CA + i] = FOUR_PI * mean / pulse_integral(b)   # eq. 40 exact on 0..180 deg


# ---------------------------------------------------------------------------
# The substep
# ---------------------------------------------------------------------------


@kernel
def engine_substep(x: np.ndarray, u: np.ndarray, p: np.ndarray, pe: np.ndarray,
                   tb: EngineTables, dt: float, fixed_speed: bool,
                   out: np.ndarray) -> None:
    """Advance the engine by dt (s). Writes all torque components to ``out``.

    x: ENGINE_STATE, u: ENGINE_INPUTS, p: ENGINE_PARAMS, pe: EMOTOR_PARAMS.
    fixed_speed: a dynamometer holds omega (the load torque is then whatever it
    takes); otherwise J(theta) domega/dt = M_eng + M_em - M_load (Lagrange, with the
    angle-dependent oscillating inertia m s'^2).
    """
    k_throttle, k_em = step_factors(p, pe, dt)
    engine_advance(x, u, p, pe, tb, dt, k_throttle, k_em, fixed_speed, out)


@inlined_kernel
def engine_advance(x: np.ndarray, u: np.ndarray, p: np.ndarray, pe: np.ndarray,
                   tb: EngineTables, dt: float, k_throttle: float, k_em: float,
                   fixed_speed: bool, out: np.ndarray) -> None:
    """:func:`engine_substep` with the PT1 factors of :func:`step_factors` (dt) given."""
    n = int(p[P_NCYL])
    theta = x[S_THETA]
    omega = x[S_OMEGA]
    omega_avg = averaged_speed(x)

    # --- air path: throttle PT1 -> maps -> filling PT1 / turbo PT1 -------------
    x[S_THROTTLE] = pt1_advance(x[S_THROTTLE], _clip01(u[U_THROTTLE]), k_throttle)
    thr = x[S_THROTTLE]
    # every map and full-load curve is over map_w: one bracket search for all
    iw, fw = bracket(tb.map_w, omega_avg)
    jt, ft = bracket(tb.map_th, thr)
    m_na_map = lookup2(tb.map_na, iw, fw, jt, ft)
    m_tc_map = lookup2(tb.map_tc, iw, fw, jt, ft)
    fl_na = lookup1(tb.fl_na_ind, iw, fw)
    wastegate = _clip01(u[U_WG])
    eturbo = _clip01(u[U_ETURBO])
    load_na = min(1.0, max(0.0, x[S_MNA] / fl_na))
    x[S_MNA] = pt1(x[S_MNA], m_na_map, filling_time_constant(omega_avg, load_na, p), dt)
    m_tc_target = m_tc_map * (1.0 - wastegate)
    tau_tc = turbo_time_constant(omega_avg, load_na, wastegate, eturbo, p)
    if m_tc_target < x[S_MTC]:
        # boost falls: the diverter (blow-off) valve of a turbo petrol engine dumps it
        # as fast as an open wastegate when the throttle closes
        tau_tc = min(tau_tc, p[P_TAUTCWG])
    x[S_MTC] = pt1(x[S_MTC], m_tc_target, tau_tc, dt)
    x[S_MEM] = emotor_advance(x[S_MEM], u[U_EM], omega, pe, k_em)

    # --- cylinder-resolved torques at the current crank angle ------------------
    r, lam, m_osc = p[P_R], p[P_LAM], p[P_MOSC]
    m_mass = 0.0
    m_gas = 0.0
    m_comb = 0.0
    m_ind = 0.0
    j_osc = 0.0
    sin_t, cos_t = math.sin(theta), math.cos(theta)
    for i in range(n):
        phi = theta - tb.delta[i]
        if phi < 0.0:
            phi += FOUR_PI
        # sin/cos(theta - delta_i) by angle addition: one sin/cos for all cylinders
        sn = sin_t * tb.cos_delta[i] - cos_t * tb.sin_delta[i]
        cs = cos_t * tb.cos_delta[i] + sin_t * tb.sin_delta[i]
        s, ds, dds = slider_crank_sc(sn, cs, r, lam)
        tm = m_osc * ds * dds * omega * omega           # eq. 31 via eqs. 49-50
        pc = cylinder_pressure(phi, s, x[S_P0 + i], p)
        tg = (pc - p[P_PAMB]) * p[P_AREA] * ds         # eq. 36, crankcase at ambient
        tcb = combustion_torque(phi, x[S_CA + i], x[S_CB + i])
        out[O_CMASS + i] = tm
        out[O_CGAS + i] = tg
        out[O_CCOMB + i] = tcb
        out[O_CP + i] = pc
        m_mass += tm
        m_gas += tg
        m_comb += tcb
        m_ind += x[S_CMEAN + i]
        j_osc += m_osc * ds * ds
    fl_eff = lookup1(tb.fl_eff, iw, fw)
    m_fric = friction_torque(m_ind, omega_avg, fl_eff, p)
    m_eng = m_comb + m_gas - m_mass                     # eq. 51 before friction

    # --- crank dynamics ---------------------------------------------------------
    if fixed_speed:
        omega_new = omega
    else:
        drive = m_eng + x[S_MEM] - u[U_LOAD]
        if omega < W_STICK and abs(drive) <= p[P_FRSTATIC]:
            omega_new = 0.0                             # Karnopp: stuck
        else:
            fr = m_fric if omega > W_STICK else p[P_FRSTATIC]
            omega_new = omega + dt * (drive - fr) / (p[P_J] + j_osc)
            if omega_new < 0.0 or not (omega_new == omega_new):
                omega_new = 0.0                         # an engine does not run backwards
    theta_new = theta + omega_new * dt
    dphi = omega_new * dt

    # --- events: charge latched at BDC (dead time 180 deg), firing at TDC -------
    for i in range(n):
        phi = theta - tb.delta[i]
        if phi < 0.0:
            phi += FOUR_PI
        if _crossed(phi, dphi, math.pi):
            x[S_CHARGE + i] = (x[S_MNA] + x[S_MTC]) / n
            x[S_P0 + i] = _intake_pressure(x, load_na, p)
        if _crossed(phi, dphi, 2.0 * math.pi):
            _fire(x, i, u, omega_new, omega_avg, p, tb)

    advance_crank_clock(x, theta_new, dt)
    x[S_OMEGA] = omega_new

    out[O_THETA] = theta
    out[O_OMEGA] = omega
    out[O_MMASS] = m_mass
    out[O_MGAS] = m_gas
    out[O_MCOMB] = m_comb
    out[O_MFRIC] = m_fric if omega > 0.0 else 0.0
    out[O_MENG] = m_eng - out[O_MFRIC]
    out[O_MEM] = x[S_MEM]
    out[O_MIND] = m_ind
    out[O_MEFF] = m_ind - m_fric
    out[O_MNA] = x[S_MNA]
    out[O_MTC] = x[S_MTC]
    out[O_WAVG] = omega_avg
    out[O_THROTTLE] = thr
    out[O_PINT] = _intake_pressure(x, load_na, p)


@kernel
def engine_run(x: np.ndarray, u: np.ndarray, p: np.ndarray, pe: np.ndarray,
               tb: EngineTables, dt: float, n_sub: int, fixed_speed: bool,
               out: np.ndarray) -> None:
    """Run n_sub substeps of dt with constant inputs (out holds the last substep)."""
    k_throttle, k_em = step_factors(p, pe, dt)
    for _ in range(n_sub):
        engine_advance(x, u, p, pe, tb, dt, k_throttle, k_em, fixed_speed, out)


# ---------------------------------------------------------------------------
# Initialisation
# ---------------------------------------------------------------------------


def new_engine_state() -> np.ndarray:
    return np.zeros(ENGINE_STATE.size)


def engine_initialize(x: np.ndarray, data: EngineData, omega0: float,
                      throttle0: float = 0.0, theta0: float = 0.0) -> None:
    """Set x to the steady state at speed omega0 (rad/s) and throttle throttle0 (0..1).

    Air path, latched charges and running combustions are those of steady operation,
    and the 720 deg speed history is that of constant omega0, so a run starts
    without start-up transients.
    """
    p, tb = data.p, data.tables
    n = int(p[P_NCYL])
    x[:] = 0.0
    x[S_THETA] = theta0 % FOUR_PI
    x[S_OMEGA] = max(0.0, omega0)
    x[S_THROTTLE] = throttle0
    w_hist = max(omega0, 1e-3)
    m_na = interp2_clamped(tb.map_w, tb.map_th, tb.map_na, omega0, throttle0)
    m_tc = interp2_clamped(tb.map_w, tb.map_th, tb.map_tc, omega0, throttle0)
    x[S_MNA] = m_na
    x[S_MTC] = m_tc
    k = int(x[S_THETA] / AVG_BIN)
    for j in range(N_AVG_BINS):
        back = (x[S_THETA] - j * AVG_BIN) % FOUR_PI
        x[S_AVGT + j] = -back / w_hist
    x[S_AVGBIN] = k
    x[S_AVGTPREV] = x[S_AVGT + k] - FOUR_PI / w_hist
    fl_na = interp1_clamped(tb.map_w, tb.fl_na_ind, omega0)
    load_na = min(1.0, max(0.0, m_na / fl_na))
    firing = omega0 >= p[P_WFIRE]
    b = 2.0 / p[P_PHIMAX]
    for i in range(n):
        x[S_CHARGE + i] = (m_na + m_tc) / n if firing else 0.0
        x[S_P0 + i] = _intake_pressure(x, load_na, p)
        x[S_CMEAN + i] = x[S_CHARGE + i]
        x[S_CB + i] = b
        x[S_CA + i] = FOUR_PI * x[S_CMEAN + i] / pulse_integral(b)


@numba.njit(cache=True)
def engine_record(x: np.ndarray, u: np.ndarray, p: np.ndarray, pe: np.ndarray,
                  tb: EngineTables, dt: float, fixed_speed: bool, every: int,
                  hist: np.ndarray) -> None:
    """Run hist.shape[0] * every substeps; store the outputs of every `every`-th in hist."""
    out = np.zeros(hist.shape[1])
    k_throttle, k_em = step_factors(p, pe, dt)
    for k in range(hist.shape[0]):
        for _ in range(every):
            engine_advance(x, u, p, pe, tb, dt, k_throttle, k_em, fixed_speed, out)
        hist[k, :] = out
