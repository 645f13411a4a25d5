"""Driveshafts, open differential, rear wheels with tyre slip, longitudinal vehicle.

The final drive and open differential split the output torque equally over two
driveshafts of equal stiffness, so both twist alike: one twist state, torque
``T_ds`` each (thesis 5.7). Each rear wheel carries its driveshaft torque, its
brake (Karnopp against ground: a stopped, braked wheel stays stopped) and the tyre
force. Tyre: longitudinal slip with first-order relaxation,
``sigma dkappa/dt + max(|v|, v_low) kappa = omega r - v`` (Pacejka's transient
slip with a low-speed floor), and force ``mu Fz tanh(C_kappa kappa / (mu Fz))``:
slip stiffness at small slip, saturation at ``mu Fz``. Rear normal load includes
the longitudinal load transfer ``m a h / L``.

Body: ``m_eq dv/dt = 2 F_x - 1/2 rho CdA v|v| - m g sin(grade) - F_roll - F_brake,front``
with the front wheels' inertia in ``m_eq``; rolling resistance and front brakes
act as Karnopp friction against ground, so a car at rest stays at rest.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from plant.jit import kernel
from plant.layout import Layout
from plant.params import DrivelineParams, VehicleParams

V_STICK = 1e-3      # m/s, Karnopp band of the body
W_STICK = 1e-3      # rad/s, Karnopp band of a braked wheel

VEHICLE_PARAMS = Layout("vehicle_params", (
    ("mass", 1), ("m_eq", 1), ("g", 1), ("wheelbase", 1), ("h_cg", 1), ("rear_share", 1),
    ("r_w", 1), ("j_wr", 1), ("aero", 1), ("f_r", 1), ("c_kappa", 1), ("mu", 1),
    ("sigma", 1), ("v_low", 1), ("brake_max", 1), ("brake_front", 1),
    ("k_ds", 1), ("d_ds", 1), ("i_fd", 1),
))
V = VEHICLE_PARAMS
VP_M, VP_MEQ, VP_G, VP_L, VP_H, VP_SHARE = V.mass, V.m_eq, V.g, V.wheelbase, V.h_cg, V.rear_share
VP_RW, VP_JW, VP_AERO, VP_FR, VP_CK, VP_MU = V.r_w, V.j_wr, V.aero, V.f_r, V.c_kappa, V.mu
VP_SIGMA, VP_VLOW, VP_BMAX, VP_BFRONT = V.sigma, V.v_low, V.brake_max, V.brake_front
VP_KDS, VP_DDS, VP_IFD = V.k_ds, V.d_ds, V.i_fd


class VehicleData(NamedTuple):
    p: np.ndarray


def pack_vehicle(v: VehicleParams, d: DrivelineParams) -> VehicleData:
    p = np.zeros(VEHICLE_PARAMS.size)
    p[VP_M] = v.mass
    p[VP_MEQ] = v.mass + 2.0 * v.front_wheel_inertia / v.wheel_radius ** 2
    p[VP_G] = v.gravity
    p[VP_L] = v.wheelbase
    p[VP_H] = v.cg_height
    p[VP_SHARE] = v.rear_axle_share
    p[VP_RW] = v.wheel_radius
    p[VP_JW] = v.rear_wheel_inertia
    p[VP_AERO] = 0.5 * v.air_density * v.drag_area
    p[VP_FR] = v.rolling_resistance
    p[VP_CK] = v.slip_stiffness
    p[VP_MU] = v.peak_friction
    p[VP_SIGMA] = v.relaxation_length
    p[VP_VLOW] = v.low_speed_damping_speed
    p[VP_BMAX] = v.brake_torque_max
    p[VP_BFRONT] = v.brake_front_share
    p[VP_KDS] = d.driveshaft_stiffness
    p[VP_DDS] = d.driveshaft_damping
    p[VP_IFD] = d.final_drive_ratio
    return VehicleData(p=p)


@kernel
def tyre_force(kappa: float, fz: float, p: np.ndarray) -> float:
    """Longitudinal tyre force (N): mu Fz tanh(C_kappa kappa / (mu Fz))."""
    if fz <= 0.0:
        return 0.0
    f_max = p[VP_MU] * fz
    return f_max * math.tanh(p[VP_CK] * kappa / f_max)


@kernel
def slip_step(kappa: float, v_slip: float, v: float, p: np.ndarray, dt: float) -> float:
    """Transient slip after dt: sigma dk/dt + max(|v|, v_low) k = v_slip (exact PT1)."""
    return slip_advance(kappa, v_slip, v, p, slip_decay(v, p, dt))


@kernel
def slip_decay(v: float, p: np.ndarray, dt: float) -> float:
    """exp(-dt max(|v|, v_low) / sigma): the slip PT1's decay over dt at body speed v,
    the same for both wheels."""
    vr = max(abs(v), p[VP_VLOW])
    return math.exp(-dt * vr / p[VP_SIGMA])


@kernel
def slip_advance(kappa: float, v_slip: float, v: float, p: np.ndarray,
                 decay: float) -> float:
    """:func:`slip_step` with its decay = :func:`slip_decay` (v, dt) given."""
    vr = max(abs(v), p[VP_VLOW])
    target = v_slip / vr
    return target + (kappa - target) * decay


@kernel
def rear_wheel_load(a_x: float, grade: float, p: np.ndarray) -> float:
    """Normal load of one rear wheel (N), static share plus load transfer m a h / L."""
    cos_g = 1.0 / math.sqrt(1.0 + grade * grade)
    fz = p[VP_M] * (p[VP_G] * cos_g * p[VP_SHARE] + a_x * p[VP_H] / p[VP_L])
    return max(0.0, 0.5 * fz)


@kernel
def road_forces(v: float, grade: float, brake: float, p: np.ndarray) -> tuple[float, float]:
    """(aero + grade force opposing motion, Coulomb resistance magnitude), N.

    The Coulomb part (rolling resistance and front brakes) is applied by Karnopp.
    """
    sin_g = grade / math.sqrt(1.0 + grade * grade)
    cos_g = 1.0 / math.sqrt(1.0 + grade * grade)
    f_aero = p[VP_AERO] * v * abs(v)
    f_grade = p[VP_M] * p[VP_G] * sin_g
    f_coulomb = (p[VP_FR] * p[VP_M] * p[VP_G] * cos_g
                 + brake * p[VP_BMAX] * p[VP_BFRONT] / p[VP_RW])
    return f_aero + f_grade, f_coulomb


def steady_top_speed(p: np.ndarray, wheel_power: float) -> float:
    """Speed (m/s) where wheel power equals aero + rolling losses on the flat (closed form
    root of P = (1/2 rho CdA v^2 + f_r m g) v)."""
    a = p[VP_AERO]
    b = p[VP_FR] * p[VP_M] * p[VP_G]
    roots = np.roots([a, 0.0, b, -wheel_power])
    real = roots[np.abs(roots.imag) < 1e-9].real
    return float(real[real > 0][0])
