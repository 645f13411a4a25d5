"""P1 electric motor on the crankshaft (thesis 5.2.3).

The motor drives the crank through a fixed gear stage of ratio ``i`` (motor:crank).
Its available torque at the crank is the constant-torque region followed by the
constant-power hyperbola, ``min(i*T_max, P_max/omega_crank)`` (power is the same on
both sides of the gear), and zero above the motor's speed limit. The demand is a
fraction of what is available: positive motoring, negative generating. The torque
follows its demand with a first-order lag (current control plus inverter). The
rotor inertia is reflected to the crank as ``i^2 * J_rotor`` and added to the
crank inertia by :func:`plant.engine.pack_engine`.
"""

from __future__ import annotations

import math

import numpy as np

from plant.jit import kernel
from plant.layout import pack, param_layout
from plant.params import EMotorParams

# every scalar of the motor's parameter section by its TOML name, then the values
# reflected to the crankshaft through the gear stage
MotorParam = param_layout("MotorParam", (EMotorParams,), derived=(
    "crank_max_torque",            # N*m at the crank, motoring
    "crank_max_generator_torque",  # N*m at the crank, generating (positive number)
    "crank_max_speed",             # rad/s at the crank: motor speed limit / ratio
))


def pack_emotor(m: EMotorParams) -> np.ndarray:
    """Motor parameters, the limits reflected to the crankshaft, as a float64 vector."""
    return pack(MotorParam, (m,), {
        "crank_max_torque": m.max_torque * m.gear_ratio,
        "crank_max_generator_torque": m.max_generator_torque * m.gear_ratio,
        "crank_max_speed": m.max_speed / m.gear_ratio,
    })


def reflected_inertia(m: EMotorParams) -> float:
    """Rotor inertia seen at the crank, kg*m^2 (i^2 J)."""
    return m.gear_ratio ** 2 * m.inertia


@kernel
def emotor_available(omega: float, pe: np.ndarray, generating: bool) -> float:
    """Available crank torque magnitude, N*m: min(T_max, P_max/omega), 0 above w_max.

    omega: crank speed in rad/s (>= 0). Thesis Fig. 31 shape.
    """
    if omega >= pe[MotorParam.crank_max_speed]:
        return 0.0
    if generating:
        t_lim, p_lim = pe[MotorParam.crank_max_generator_torque], pe[MotorParam.max_generator_power]
    else:
        t_lim, p_lim = pe[MotorParam.crank_max_torque], pe[MotorParam.max_power]
    if omega * t_lim > p_lim:
        return p_lim / omega
    return t_lim


@kernel
def emotor_step(torque: float, demand: float, omega: float, pe: np.ndarray,
                dt: float) -> float:
    """Advance the motor torque (N*m at the crank) by dt through its PT1.

    demand: fraction of available torque in [-1, 1] (clipped; NaN counts as 0).
    Exact PT1 discretisation y += (u - y)(1 - exp(-dt/tau)).
    """
    return emotor_advance(torque, demand, omega, pe, emotor_lag(pe, dt))


@kernel
def emotor_lag(pe: np.ndarray, dt: float) -> float:
    """PT1 factor 1 - exp(-dt/tau) of the motor's torque response for step dt."""
    return 1.0 - math.exp(-dt / pe[MotorParam.time_constant])


@kernel
def emotor_advance(torque: float, demand: float, omega: float, pe: np.ndarray,
                   lag: float) -> float:
    """:func:`emotor_step` with its PT1 factor ``lag`` = :func:`emotor_lag` (dt) given."""
    if not (demand == demand):  # NaN
        demand = 0.0
    d = min(1.0, max(-1.0, demand))
    target = d * emotor_available(omega, pe, d < 0.0)
    return torque + (target - torque) * lag
