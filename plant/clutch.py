"""Dry multiplate clutch (thesis 5.4): actuator, axial force loss, Karnopp torque.

Axial model (5.4.1). The pressure plate is pushed with the actuator's clamp force
F_in; faces 1..n lie between alternating friction discs (on the hub splines, inner
guide radius) and steel plates (in the basket lugs, outer guide radius); the end
plate is fixed. Each sliding plate transmits the torque of its faces through its
guides, ``N = (|T_k| + |T_k+1|) / r_guide``, and the guide friction ``mu_g N``
opposes its axial motion. The plates are light and the pack is stiff, so the
axial chain is solved quasi-statically with Karnopp guide friction: force on face
k+1 stays where it is while it lies within ``F_k +- mu_g N_k`` (plates stuck in
their guides) and is dragged along at the band's edge otherwise (plates sliding).
Closing therefore gives ``F_k+1 = F_k - mu_g N_k`` (force falls plate to plate),
opening ``F_k+1 = F_k + mu_g N_k``: the release curve lies above the closing one
(hysteresis, thesis Fig. 35). With mu_g = 0 every face sees F_in and the
capacity is exactly faces x mu x F x r_m.

Rotational model (5.4.2): primary and secondary inertia, Karnopp friction
(eq. 25) with the static and dynamic capacities mu_s r_m sum(F_k) and
mu_d r_m sum(F_k); the torque is split over the faces by their share of the clamp
force (thesis 5.4.1).

Actuator (5.6): the TCU demands a position in % of the travel at full clamp
force; the actuator follows with a rate-limited first-order lag, and the
diaphragm-spring curve maps travel to clamp force (bite point included).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from plant.friction import karnopp, lock_speeds, stick_torque
from plant.jit import inlined_kernel, kernel
from plant.layout import N_FACES_MAX, pack, param_layout, state_layout
from plant.ledger import Ledger
from plant.signals import Output
from plant.params import ClutchParams
from plant.tables import interp1_clamped

ClutchParam = param_layout("ClutchParam", (ClutchParams,))

ClutchState = state_layout("ClutchState", (
    ("primary_speed", 1),       # rad/s, clutch primary (flywheel side)
    ("secondary_speed", 1),     # rad/s, clutch secondary (hub, towards the input shaft)
    ("position", 1),            # 1, actuator travel (1 = closed)
    ("torque", 1),              # N*m transmitted, last substep
    ("forces", N_FACES_MAX),    # N, clamp force of each face
    ("face_torque", N_FACES_MAX),  # N*m of each face
))


class ClutchData(NamedTuple):
    p: np.ndarray
    clamp_x: np.ndarray     # 1, actuator travel
    clamp_y: np.ndarray     # N, clamp force on the pressure plate


def pack_clutch(c: ClutchParams) -> ClutchData:
    return ClutchData(p=pack(ClutchParam, (c,)), clamp_x=c.clamp_force.x.copy(),
                      clamp_y=c.clamp_force.y.copy())


@kernel
def actuator_step(pos: float, demand: float, p: np.ndarray, dt: float) -> float:
    """Actuator travel (0..1) after dt: first-order lag towards demand, rate-limited."""
    if not (demand == demand):
        demand = 0.0
    demand = min(1.0, max(0.0, demand))
    rate = (demand - pos) / p[ClutchParam.actuator_time_constant]
    rate = min(p[ClutchParam.actuator_max_rate], max(-p[ClutchParam.actuator_max_rate], rate))
    step = rate * dt
    if abs(step) > abs(demand - pos):      # never overshoot the demand
        return demand
    return pos + step


@kernel
def clamp_force(pos: float, cd: ClutchData) -> float:
    """Clamp force on the pressure plate (N) from actuator travel: diaphragm curve."""
    return interp1_clamped(cd.clamp_x, cd.clamp_y, pos)


@kernel
def guide_radius(plate: int, p: np.ndarray) -> float:
    """Guide radius of sliding plate `plate` (0 = pressure plate, k = plate after face k-1).

    Plates alternate: pressure plate steel (basket lugs, outer), then friction disc
    (hub splines, inner), steel, disc, ...
    """
    if plate % 2 == 0:
        return p[ClutchParam.guide_radius_outer]
    return p[ClutchParam.guide_radius_inner]


@inlined_kernel
def axial_forces(f_in: float, face_torque: np.ndarray, forces: np.ndarray,
                 p: np.ndarray) -> None:
    """Update the clamp force of each face in place (Karnopp guide friction, see module).

    f_in: force on the pressure plate (N); face_torque: torque of each face at the
    previous substep (N*m), which loads the guides; forces: face clamp forces (N).
    """
    n = int(p[ClutchParam.faces])
    mu_g = p[ClutchParam.guide_friction]
    upstream = f_in
    for k in range(n):
        # plate k sits before face k: pressure plate (k = 0) or intermediate plate
        load = abs(face_torque[k])
        if k > 0:
            load += abs(face_torque[k - 1])
        band = mu_g * load / guide_radius(k, p)
        lo = upstream - band
        hi = upstream + band
        f = min(hi, max(lo, forces[k]))
        forces[k] = max(0.0, f)
        upstream = forces[k]


@kernel
def capacities(forces: np.ndarray, p: np.ndarray) -> tuple[float, float, float]:
    """(sum of face forces N, static capacity N*m, dynamic capacity N*m)."""
    total = 0.0
    for k in range(int(p[ClutchParam.faces])):
        total += forces[k]
    r_m = p[ClutchParam.mean_radius]
    return total, p[ClutchParam.mu_static] * r_m * total, p[ClutchParam.mu_dynamic] * r_m * total


@inlined_kernel
def split_torque(torque: float, forces: np.ndarray, total: float,
                 face_torque: np.ndarray, p: np.ndarray) -> None:
    """Distribute the clutch torque over the faces by their share of clamp force."""
    n = int(p[ClutchParam.faces])
    for k in range(n):
        face_torque[k] = torque * forces[k] / total if total > 0.0 else 0.0


def ideal_capacity(c: ClutchParams, f_in: float, dynamic: bool = True) -> float:
    """faces x mu x F x r_m: the capacity without guide friction (for tests, KPIs)."""
    mu = c.mu_dynamic if dynamic else c.mu_static
    return c.faces * mu * f_in * c.mean_radius


@inlined_kernel
def clutch_step(xc: np.ndarray, xl: np.ndarray, demand: float, t1: float, t2: float,
                cd: ClutchData, dt: float) -> None:
    """Actuator, axial chain, Karnopp torque (eq. 25) and the two clutch inertias over dt.

    demand: actuator position demand 0..1; t1: crank coupling torque on the primary,
    t2: input coupling torque on the secondary (N*m); losses into the ledger xl.
    """
    p = cd.p
    xc[ClutchState.position] = actuator_step(xc[ClutchState.position], demand, p, dt)
    f_in = clamp_force(xc[ClutchState.position], cd)
    forces = xc[ClutchState.forces:ClutchState.forces + N_FACES_MAX]
    face_t = xc[ClutchState.face_torque:ClutchState.face_torque + N_FACES_MAX]
    axial_forces(f_in, face_t, forces, p)
    total, t_s, t_d = capacities(forces, p)
    w_p, w_s = xc[ClutchState.primary_speed], xc[ClutchState.secondary_speed]
    slip = w_p - w_s
    j_p, j_s = p[ClutchParam.primary_inertia], p[ClutchParam.secondary_inertia]
    t_stick = stick_torque(t1, j_p, -t2, j_s, 1.0)
    tc, stuck = karnopp(slip, t_stick, t_s, t_d, p[ClutchParam.stick_band])
    if total <= 0.0:
        tc, stuck = 0.0, False
    w_p_new = w_p + dt * (t1 - tc) / j_p
    w_s_new = w_s + dt * (tc - t2) / j_s
    slip_new = w_p_new - w_s_new
    if stuck or (total > 0.0 and slip * slip_new < 0.0):
        w_p_new, w_s_new, loss = lock_speeds(w_p_new, j_p, w_s_new, j_s, 1.0)
        xl[Ledger.clutch] += loss
    if not stuck:
        xl[Ledger.clutch] += tc * 0.5 * (slip + slip_new) * dt
    xc[ClutchState.primary_speed] = w_p_new
    xc[ClutchState.secondary_speed] = w_s_new
    xc[ClutchState.torque] = tc
    split_torque(tc, forces, total, face_t, p)


@kernel
def clutch_outputs(x: np.ndarray, y: np.ndarray) -> None:
    """The clutch's entries of the plant output vector (plant.signals)."""
    y[Output.clutch_torque] = x[ClutchState.torque]
    y[Output.clutch_primary_speed] = x[ClutchState.primary_speed]
    y[Output.clutch_secondary_speed] = x[ClutchState.secondary_speed]
    y[Output.clutch_position] = x[ClutchState.position]
    y[Output.clutch_clamp_force] = x[ClutchState.forces]
    for k in range(N_FACES_MAX):
        y[Output.clamp_force_1 + k] = x[ClutchState.forces + k]
        y[Output.face_torque_1 + k] = x[ClutchState.face_torque + k]


def clutch_kinetic_energy(x: np.ndarray, p: np.ndarray) -> float:
    """Kinetic energy of primary and secondary, J."""
    return 0.5 * (p[ClutchParam.primary_inertia] * x[ClutchState.primary_speed] ** 2
                  + p[ClutchParam.secondary_inertia] * x[ClutchState.secondary_speed] ** 2)
