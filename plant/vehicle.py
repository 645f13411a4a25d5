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

from plant.friction import ground_friction
from plant.jit import inlined_kernel, kernel
from plant.layout import pack, param_layout, state_layout
from plant.ledger import Ledger
from plant.signals import Output
from plant.params import VehicleParams

V_STICK = 1e-3      # m/s, Karnopp band of the body
W_STICK = 1e-3      # rad/s, Karnopp band of a braked wheel

# every scalar of the vehicle's parameter section by its TOML name, then derived values
VehicleParam = param_layout("VehicleParam", (VehicleParams,), derived=(
    "equivalent_mass",   # kg, body mass + front wheels' inertia / r^2
    "aero_factor",       # kg/m, 1/2 rho CdA
))

VehicleState = state_layout("VehicleState", (
    ("wheel_speed_l", 1), ("wheel_speed_r", 1),   # rad/s, rear wheels
    ("slip_l", 1), ("slip_r", 1),                 # 1, longitudinal tyre slip
    ("speed", 1),                                 # m/s, body
    ("distance", 1),                              # m travelled
    ("accel", 1),                                 # m/s^2, body, last substep
))


class VehicleData(NamedTuple):
    p: np.ndarray


def pack_vehicle(v: VehicleParams) -> VehicleData:
    return VehicleData(p=pack(VehicleParam, (v,), {
        "equivalent_mass": v.mass + 2.0 * v.front_wheel_inertia / v.wheel_radius ** 2,
        "aero_factor": 0.5 * v.air_density * v.drag_area,
    }))


@kernel
def tyre_force(kappa: float, fz: float, p: np.ndarray) -> float:
    """Longitudinal tyre force (N): mu Fz tanh(C_kappa kappa / (mu Fz))."""
    if fz <= 0.0:
        return 0.0
    f_max = p[VehicleParam.peak_friction] * fz
    return f_max * math.tanh(p[VehicleParam.slip_stiffness] * kappa / f_max)


@kernel
def slip_decay(v: float, p: np.ndarray, dt: float) -> float:
    """exp(-dt max(|v|, v_low) / sigma): the slip PT1's decay over dt at body speed v,
    the same for both wheels."""
    vr = max(abs(v), p[VehicleParam.low_speed_damping_speed])
    return math.exp(-dt * vr / p[VehicleParam.relaxation_length])


@kernel
def slip_advance(kappa: float, v_slip: float, v: float, p: np.ndarray,
                 decay: float) -> float:
    """The transient slip after dt, sigma dk/dt + max(|v|, v_low) k = v_slip (exact PT1),
    with its decay = :func:`slip_decay` (v, dt) given."""
    vr = max(abs(v), p[VehicleParam.low_speed_damping_speed])
    target = v_slip / vr
    return target + (kappa - target) * decay


@kernel
def rear_wheel_load(a_x: float, grade: float, p: np.ndarray) -> float:
    """Normal load of one rear wheel (N), static share plus load transfer m a h / L."""
    cos_g = 1.0 / math.sqrt(1.0 + grade * grade)
    fz = p[VehicleParam.mass] * (p[VehicleParam.gravity] * cos_g * p[VehicleParam.rear_axle_share]
                                 + a_x * p[VehicleParam.cg_height] / p[VehicleParam.wheelbase])
    return max(0.0, 0.5 * fz)


@kernel
def road_forces(v: float, grade: float, brake: float, p: np.ndarray) -> tuple[float, float]:
    """(aero + grade force opposing motion, Coulomb resistance magnitude), N.

    The Coulomb part (rolling resistance and front brakes) is applied by Karnopp.
    """
    sin_g = grade / math.sqrt(1.0 + grade * grade)
    cos_g = 1.0 / math.sqrt(1.0 + grade * grade)
    f_aero = p[VehicleParam.aero_factor] * v * abs(v)
    f_grade = p[VehicleParam.mass] * p[VehicleParam.gravity] * sin_g
    f_coulomb = (p[VehicleParam.rolling_resistance] * p[VehicleParam.mass]
                 * p[VehicleParam.gravity] * cos_g
                 + brake * p[VehicleParam.brake_torque_max] * p[VehicleParam.brake_front_share]
                 / p[VehicleParam.wheel_radius])
    return f_aero + f_grade, f_coulomb


def steady_top_speed(p: np.ndarray, wheel_power: float) -> float:
    """Speed (m/s) where wheel power equals aero + rolling losses on the flat (closed form
    root of P = (1/2 rho CdA v^2 + f_r m g) v)."""
    a = p[VehicleParam.aero_factor]
    b = p[VehicleParam.rolling_resistance] * p[VehicleParam.mass] * p[VehicleParam.gravity]
    roots = np.roots([a, 0.0, b, -wheel_power])
    real = roots[np.abs(roots.imag) < 1e-9].real
    return float(real[real > 0][0])


@inlined_kernel
def rear_wheel_step(w: float, kappa: float, v: float, fz: float, t_ds: float, t_brake: float,
                    decay: float, p: np.ndarray,
                    dt: float) -> tuple[float, float, float, float, float]:
    """One rear wheel over dt: tyre slip and force, brake (Karnopp against ground), speed.

    decay: :func:`plant.vehicle.slip_decay` (v, dt). Returns (kappa, tyre force N,
    wheel speed rad/s, brake energy J, tyre slip energy J).
    """
    kappa = slip_advance(kappa, w * p[VehicleParam.wheel_radius] - v, v, p, decay)
    f_x = tyre_force(kappa, fz, p)
    t_other = t_ds - f_x * p[VehicleParam.wheel_radius]
    fr, stuck = ground_friction(w, t_other, t_brake, t_brake, W_STICK)
    w_new = 0.0 if stuck else w + dt * (t_other + fr) / p[VehicleParam.rear_wheel_inertia]
    if not stuck and w != 0.0 and w * w_new < 0.0 and abs(t_other) <= t_brake:
        w_new = 0.0
    e_brake = abs(fr) * abs(0.5 * (w + w_new)) * dt
    e_tyre = f_x * (0.5 * (w + w_new) * p[VehicleParam.wheel_radius] - v) * dt
    return kappa, f_x, w_new, e_brake, e_tyre


@inlined_kernel
def wheels_and_body_step(xv: np.ndarray, xl: np.ndarray, grade: float, brake: float,
                         t_ds: float, vd: VehicleData, dt: float) -> None:
    """Both rear wheels and the body over dt; brake and road losses into the ledger xl.

    grade: road grade (rise/run); brake: pedal 0..1; t_ds: torque of each driveshaft.
    """
    p = vd.p
    v = xv[VehicleState.speed]
    fz = rear_wheel_load(xv[VehicleState.accel], grade, p)
    t_brake = (brake * p[VehicleParam.brake_torque_max]
               * (1.0 - p[VehicleParam.brake_front_share]) * 0.5)
    decay = slip_decay(v, p, dt)
    w_l, k_l = xv[VehicleState.wheel_speed_l], xv[VehicleState.slip_l]
    w_r, k_r = xv[VehicleState.wheel_speed_r], xv[VehicleState.slip_r]
    same = w_r == w_l and k_r == k_l
    k_l, f_l, w_l, eb_l, et_l = rear_wheel_step(w_l, k_l, v, fz, t_ds, t_brake, decay, p, dt)
    if same:
        # same state, same driveshaft torque, load and brake: the right wheel's step is
        # the left one's (the driveline is symmetric, so this is the usual case)
        k_r, f_r, w_r, eb_r, et_r = k_l, f_l, w_l, eb_l, et_l
    else:
        k_r, f_r, w_r, eb_r, et_r = rear_wheel_step(w_r, k_r, v, fz, t_ds, t_brake, decay, p, dt)
    xv[VehicleState.slip_l], xv[VehicleState.wheel_speed_l] = k_l, w_l
    xv[VehicleState.slip_r], xv[VehicleState.wheel_speed_r] = k_r, w_r
    xl[Ledger.brakes] += eb_l
    xl[Ledger.tyre_slip] += et_l
    xl[Ledger.brakes] += eb_r
    xl[Ledger.tyre_slip] += et_r
    f_x_total = 0.0 + f_l + f_r
    f_road, f_coulomb = road_forces(v, grade, brake, p)
    f_other = f_x_total - f_road
    fr, stuck = ground_friction(v, f_other, f_coulomb, f_coulomb, V_STICK)
    v_new = 0.0 if stuck else v + dt * (f_other + fr) / p[VehicleParam.equivalent_mass]
    if not stuck and v != 0.0 and v * v_new < 0.0 and abs(f_other) <= f_coulomb:
        v_new = 0.0
    v_mid = 0.5 * (v + v_new)
    f_aero_grade = f_road
    xl[Ledger.aero] += p[VehicleParam.aero_factor] * v_mid * abs(v_mid) * v_mid * dt
    xl[Ledger.grade_potential] += ((f_aero_grade - p[VehicleParam.aero_factor] * v_mid * abs(v_mid))
                                   * v_mid * dt)
    xl[Ledger.rolling] += abs(fr) * abs(v_mid) * dt
    xv[VehicleState.accel] = (v_new - v) / dt
    xv[VehicleState.speed] = v_new
    xv[VehicleState.distance] += v_mid * dt


@kernel
def vehicle_outputs(x: np.ndarray, y: np.ndarray) -> None:
    """The vehicle's entries of the plant output vector (plant.signals)."""
    y[Output.wheel_speed_rl] = x[VehicleState.wheel_speed_l]
    y[Output.wheel_speed_rr] = x[VehicleState.wheel_speed_r]
    y[Output.vehicle_speed] = x[VehicleState.speed]
    y[Output.vehicle_accel] = x[VehicleState.accel]


def vehicle_kinetic_energy(x: np.ndarray, p: np.ndarray) -> float:
    """Kinetic energy of the rear wheels and the body (front wheels in its mass), J."""
    return 0.5 * (p[VehicleParam.rear_wheel_inertia]
                  * (x[VehicleState.wheel_speed_l] ** 2 + x[VehicleState.wheel_speed_r] ** 2)
                  + p[VehicleParam.equivalent_mass] * x[VehicleState.speed] ** 2)
