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
from plant.layout import Layout
from plant.params import EMotorParams

EMOTOR_PARAMS = Layout("emotor_params", (
    ("t_max", 1),      # N*m at the crank, motoring
    ("p_max", 1),      # W, motoring
    ("t_gen", 1),      # N*m at the crank, generating (positive number)
    ("p_gen", 1),      # W, generating (positive number)
    ("w_max", 1),      # rad/s at the crank: motor speed limit / ratio
    ("tau", 1),        # s, torque response PT1
))
EP_T_MAX = EMOTOR_PARAMS.t_max
EP_P_MAX = EMOTOR_PARAMS.p_max
EP_T_GEN = EMOTOR_PARAMS.t_gen
EP_P_GEN = EMOTOR_PARAMS.p_gen
EP_W_MAX = EMOTOR_PARAMS.w_max
EP_TAU = EMOTOR_PARAMS.tau


def pack_emotor(m: EMotorParams) -> np.ndarray:
    """Motor parameters reflected to the crankshaft, as a float64 vector."""
    pe = np.zeros(EMOTOR_PARAMS.size)
    pe[EP_T_MAX] = m.max_torque * m.gear_ratio
    pe[EP_P_MAX] = m.max_power
    pe[EP_T_GEN] = m.max_generator_torque * m.gear_ratio
    pe[EP_P_GEN] = m.max_generator_power
    pe[EP_W_MAX] = m.max_speed / m.gear_ratio
    pe[EP_TAU] = m.time_constant
    return pe


def reflected_inertia(m: EMotorParams) -> float:
    """Rotor inertia seen at the crank, kg*m^2 (i^2 J)."""
    return m.gear_ratio ** 2 * m.inertia


@kernel
def emotor_available(omega: float, pe: np.ndarray, generating: bool) -> float:
    """Available crank torque magnitude, N*m: min(T_max, P_max/omega), 0 above w_max.

    omega: crank speed in rad/s (>= 0). Thesis Fig. 31 shape.
    """
    if omega >= pe[EP_W_MAX]:
        return 0.0
    if generating:
        t_lim, p_lim = pe[EP_T_GEN], pe[EP_P_GEN]
    else:
        t_lim, p_lim = pe[EP_T_MAX], pe[EP_P_MAX]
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
    return 1.0 - math.exp(-dt / pe[EP_TAU])


@kernel
def emotor_advance(torque: float, demand: float, omega: float, pe: np.ndarray,
                   lag: float) -> float:
    """:func:`emotor_step` with its PT1 factor ``lag`` = :func:`emotor_lag` (dt) given."""
    if not (demand == demand):  # NaN
        demand = 0.0
    d = min(1.0, max(-1.0, demand))
    target = d * emotor_available(omega, pe, d < 0.0)
    return torque + (target - torque) * lag
