"""Karnopp friction (thesis eq. 25) for couplings of two inertias and against ground.

Used by the clutch (primary/secondary), the synchronizer cones and dog teeth
(input side/output side through a gear ratio), the fork rails and the brakes.

Discrete-time Karnopp: inside the stick band the coupling carries exactly the
torque that keeps both sides together, if the static limit allows; the caller then
projects the speeds onto zero slip conserving momentum (the model outputs zero
slip, as Karnopp's dead zone does). When a slipping coupling's slip changes sign
within one step, it is stuck from there on: this catches the sticking instant even
when one step changes the slip by more than the band.
"""

from __future__ import annotations

import math

from plant.jit import kernel


@kernel
def stick_torque(t_a: float, j_a: float, t_b: float, j_b: float, r: float) -> float:
    """Coupling torque on B (reaction -T/r on A) that keeps w_a/r - w_b constant.

    t_a, t_b: all other torques on A and B (N*m); j_a, j_b: inertias (kg*m^2);
    r: ratio w_a/w_b when locked (1 for a clutch, the gear ratio for a synchronizer).
    From (t_a - T/r)/(r j_a) = (t_b + T)/j_b.
    """
    return (t_a / (r * j_a) - t_b / j_b) / (1.0 / (r * r * j_a) + 1.0 / j_b)


@kernel
def karnopp(slip: float, t_stick: float, t_static: float, t_dynamic: float,
            band: float) -> tuple[float, bool]:
    """Karnopp friction torque (eq. 25) and whether the coupling sticks.

    |slip| <= band and |t_stick| <= t_static: stuck, torque t_stick;
    |slip| <= band otherwise: breaks away with t_dynamic in the direction of t_stick;
    else: sliding, t_dynamic in the direction of slip.
    """
    if abs(slip) <= band:
        if abs(t_stick) <= t_static:
            return t_stick, True
        return math.copysign(t_dynamic, t_stick), False
    return math.copysign(t_dynamic, slip), False


@kernel
def lock_speeds(w_a: float, j_a: float, w_b: float, j_b: float,
                r: float) -> tuple[float, float, float]:
    """Project (w_a, w_b) onto w_a = r w_b conserving r j_a w_a + j_b w_b.

    Returns (w_a', w_b', kinetic energy lost >= 0, J).
    """
    w_b_new = (r * j_a * w_a + j_b * w_b) / (r * r * j_a + j_b)
    w_a_new = r * w_b_new
    e_before = 0.5 * (j_a * w_a * w_a + j_b * w_b * w_b)
    e_after = 0.5 * (j_a * w_a_new * w_a_new + j_b * w_b_new * w_b_new)
    return w_a_new, w_b_new, max(0.0, e_before - e_after)


@kernel
def ground_friction(v: float, f_other: float, f_static: float, f_dynamic: float,
                    band: float) -> tuple[float, bool]:
    """Karnopp friction force of a body against ground (fork rail, brake, tyre roll).

    Returns (friction force, stuck). f_other: all other forces on the body.
    Stuck means the caller sets the velocity to zero.
    """
    if abs(v) <= band:
        if abs(f_other) <= f_static:
            return -f_other, True
        return -math.copysign(f_dynamic, f_other), False
    return -math.copysign(f_dynamic, v), False
