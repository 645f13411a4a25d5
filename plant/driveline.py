"""Rotary spring-damper couplings of the driveline (thesis 5.7, 5.8).

Three couplings join the inertias: crank -> clutch primary (crankshaft and
flywheel), clutch secondary -> input shaft (hub and shaft), and final drive ->
rear wheels (two driveshafts of equal stiffness, so they twist alike: one twist,
torque ``T_ds`` each). Each twist is a state; its torque ``k twist + d dw`` acts on
the downstream inertia and, as reaction, on the upstream one. The plant computes
the torques from the state at the start of a substep (explicit), lets the
components move, then advances the twists with the new speeds (semi-implicit) and
books the dampers' losses with the substep's mean speed differences.
"""

from __future__ import annotations

import numpy as np

from plant.jit import inlined_kernel, kernel
from plant.layout import param_layout, pack, state_layout
from plant.ledger import Ledger
from plant.params import DrivelineParams

DrivelineParam = param_layout("DrivelineParam", (DrivelineParams,))

DrivelineState = state_layout("DrivelineState", (
    ("crank_twist", 1),        # rad, crank -> clutch primary
    ("input_twist", 1),        # rad, clutch secondary -> input shaft
    ("driveshaft_twist", 1),   # rad, each driveshaft
    ("driveshaft_torque", 1),  # N*m, each driveshaft, last substep
))


def pack_driveline(d: DrivelineParams) -> np.ndarray:
    return pack(DrivelineParam, (d,))


@kernel
def coupling_torque(twist: float, dw: float, k: float, d: float) -> float:
    """Torque of a rotary spring-damper, N*m: k*twist + d*dw (twist rad, dw rad/s)."""
    return k * twist + d * dw


@kernel
def driveshaft_speed_difference(w_out: float, w_l: float, w_r: float,
                                p: np.ndarray) -> float:
    """Differential cage speed minus the mean rear wheel speed, rad/s (open diff)."""
    return w_out / p[DrivelineParam.final_drive_ratio] - 0.5 * (w_l + w_r)


@inlined_kernel
def coupling_torques(xk: np.ndarray, dw_crank: float, dw_input: float, dw_ds: float,
                     p: np.ndarray) -> tuple[float, float, float]:
    """(crank, input, each driveshaft) coupling torque, N*m, from the twists and the
    speed differences across each coupling (upstream minus downstream, rad/s)."""
    t1 = coupling_torque(xk[DrivelineState.crank_twist], dw_crank,
                         p[DrivelineParam.crank_clutch_stiffness],
                         p[DrivelineParam.crank_clutch_damping])
    t2 = coupling_torque(xk[DrivelineState.input_twist], dw_input,
                         p[DrivelineParam.clutch_input_stiffness],
                         p[DrivelineParam.clutch_input_damping])
    t_ds = coupling_torque(xk[DrivelineState.driveshaft_twist], dw_ds,
                           p[DrivelineParam.driveshaft_stiffness],
                           p[DrivelineParam.driveshaft_damping])
    return t1, t2, t_ds


@inlined_kernel
def twist_step(xk: np.ndarray, xl: np.ndarray, dw_crank: float, dw_input: float,
               dw_ds: float, dw_crank_old: float, dw_input_old: float, dw_ds_old: float,
               p: np.ndarray, dt: float) -> None:
    """Advance the twists with the new speed differences; damper losses d dw_mean^2 dt
    (both driveshafts) into the ledger xl."""
    xk[DrivelineState.crank_twist] += dw_crank * dt
    xk[DrivelineState.input_twist] += dw_input * dt
    xk[DrivelineState.driveshaft_twist] += dw_ds * dt
    m1 = 0.5 * (dw_crank + dw_crank_old)
    m2 = 0.5 * (dw_input + dw_input_old)
    m3 = 0.5 * (dw_ds + dw_ds_old)
    xl[Ledger.coupling_dampers] += (p[DrivelineParam.crank_clutch_damping] * m1 * m1
                                    + p[DrivelineParam.clutch_input_damping] * m2 * m2
                                    + 2.0 * p[DrivelineParam.driveshaft_damping] * m3 * m3) * dt


def spring_energy(xk: np.ndarray, p: np.ndarray) -> float:
    """Energy stored in the three couplings' springs (both driveshafts), J."""
    return 0.5 * (p[DrivelineParam.crank_clutch_stiffness] * xk[DrivelineState.crank_twist] ** 2
                  + p[DrivelineParam.clutch_input_stiffness] * xk[DrivelineState.input_twist] ** 2
                  + 2.0 * p[DrivelineParam.driveshaft_stiffness]
                  * xk[DrivelineState.driveshaft_twist] ** 2)
