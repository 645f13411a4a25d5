"""Rotary spring-damper couplings between components (thesis 5.7, 5.8).

The coupling's twist angle is a state; its torque goes to the downstream
component and back, as reaction, to the upstream one.
"""

from __future__ import annotations

from plant.jit import kernel


@kernel
def coupling_torque(twist: float, dw: float, k: float, d: float) -> float:
    """Torque of a rotary spring-damper, N*m: k*twist + d*dw (twist rad, dw rad/s)."""
    return k * twist + d * dw


COUPLING_PARAMS_FIELDS = ("k_crank", "d_crank", "k_input", "d_input")
