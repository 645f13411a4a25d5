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

from plant.jit import inlined_kernel, kernel
from plant.layout import Layout
from plant.tables import interp1_clamped
from plant.params import ClutchParams

CLUTCH_PARAMS = Layout("clutch_params", (
    ("faces", 1), ("r_m", 1), ("mu_s", 1), ("mu_d", 1), ("mu_g", 1),
    ("r_gi", 1), ("r_go", 1), ("j_p", 1), ("j_s", 1), ("band", 1),
    ("tau_act", 1), ("rate_act", 1),
))
CP_FACES, CP_RM, CP_MUS, CP_MUD, CP_MUG = (CLUTCH_PARAMS.faces, CLUTCH_PARAMS.r_m,
                                           CLUTCH_PARAMS.mu_s, CLUTCH_PARAMS.mu_d,
                                           CLUTCH_PARAMS.mu_g)
CP_RGI, CP_RGO, CP_JP, CP_JS, CP_BAND = (CLUTCH_PARAMS.r_gi, CLUTCH_PARAMS.r_go,
                                         CLUTCH_PARAMS.j_p, CLUTCH_PARAMS.j_s,
                                         CLUTCH_PARAMS.band)
CP_TAU, CP_RATE = CLUTCH_PARAMS.tau_act, CLUTCH_PARAMS.rate_act


class ClutchData(NamedTuple):
    p: np.ndarray
    clamp_x: np.ndarray     # 1, actuator travel
    clamp_y: np.ndarray     # N, clamp force on the pressure plate


def pack_clutch(c: ClutchParams) -> ClutchData:
    p = np.zeros(CLUTCH_PARAMS.size)
    p[CP_FACES] = c.faces
    p[CP_RM] = c.mean_radius
    p[CP_MUS] = c.mu_static
    p[CP_MUD] = c.mu_dynamic
    p[CP_MUG] = c.guide_friction
    p[CP_RGI] = c.guide_radius_inner
    p[CP_RGO] = c.guide_radius_outer
    p[CP_JP] = c.primary_inertia
    p[CP_JS] = c.secondary_inertia
    p[CP_BAND] = c.stick_band
    p[CP_TAU] = c.actuator_time_constant
    p[CP_RATE] = c.actuator_max_rate
    return ClutchData(p=p, clamp_x=c.clamp_force.x.copy(), clamp_y=c.clamp_force.y.copy())


@kernel
def actuator_step(pos: float, demand: float, p: np.ndarray, dt: float) -> float:
    """Actuator travel (0..1) after dt: first-order lag towards demand, rate-limited."""
    if not (demand == demand):
        demand = 0.0
    demand = min(1.0, max(0.0, demand))
    rate = (demand - pos) / p[CP_TAU]
    rate = min(p[CP_RATE], max(-p[CP_RATE], rate))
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
    return p[CP_RGO] if plate % 2 == 0 else p[CP_RGI]


@inlined_kernel
def axial_forces(f_in: float, face_torque: np.ndarray, forces: np.ndarray,
                 p: np.ndarray) -> None:
    """Update the clamp force of each face in place (Karnopp guide friction, see module).

    f_in: force on the pressure plate (N); face_torque: torque of each face at the
    previous substep (N*m), which loads the guides; forces: face clamp forces (N).
    """
    n = int(p[CP_FACES])
    mu_g = p[CP_MUG]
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
    for k in range(int(p[CP_FACES])):
        total += forces[k]
    return total, p[CP_MUS] * p[CP_RM] * total, p[CP_MUD] * p[CP_RM] * total


@inlined_kernel
def split_torque(torque: float, forces: np.ndarray, total: float,
                 face_torque: np.ndarray, p: np.ndarray) -> None:
    """Distribute the clutch torque over the faces by their share of clamp force."""
    n = int(p[CP_FACES])
    for k in range(n):
        face_torque[k] = torque * forces[k] / total if total > 0.0 else 0.0


def ideal_capacity(c: ClutchParams, f_in: float, dynamic: bool = True) -> float:
    """faces x mu x F x r_m: the capacity without guide friction (for tests, KPIs)."""
    mu = c.mu_dynamic if dynamic else c.mu_static
    return c.faces * mu * f_in * c.mean_radius
