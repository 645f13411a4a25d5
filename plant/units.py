"""The one place where boundary units (rpm, %, degrees, bar, mm, ...) become SI.

Parameter files, the CLI and (later) the CAN codec use these factors; the kernels
never see anything but SI.
"""

from __future__ import annotations

import math

# unit text -> (SI unit it converts to, factor so that SI = factor * value)
UNITS: dict[str, tuple[str, float]] = {
    "1": ("1", 1.0),
    "%": ("1", 0.01),
    "m": ("m", 1.0),
    "mm": ("m", 1e-3),
    "m^2": ("m^2", 1.0),
    "m^3": ("m^3", 1.0),
    "L": ("m^3", 1e-3),
    "kg": ("kg", 1.0),
    "g": ("kg", 1e-3),
    "kg*m^2": ("kg*m^2", 1.0),
    "s": ("s", 1.0),
    "ms": ("s", 1e-3),
    "rad": ("rad", 1.0),
    "deg": ("rad", math.pi / 180.0),
    "rad/s": ("rad/s", 1.0),
    "rpm": ("rad/s", math.pi / 30.0),
    "N*m": ("N*m", 1.0),
    "W": ("W", 1.0),
    "kW": ("W", 1e3),
    "Pa": ("Pa", 1.0),
    "bar": ("Pa", 1e5),
}

RPM = math.pi / 30.0  # rad/s per rpm
DEG = math.pi / 180.0  # rad per degree


def to_si(value: float, unit: str) -> tuple[float, str]:
    """Return ``(value in SI, SI unit)``; raises KeyError for an unknown unit."""
    si_unit, factor = UNITS[unit]
    return value * factor, si_unit


def rpm_to_rad_s(n_rpm: float) -> float:
    return n_rpm * RPM


def rad_s_to_rpm(omega: float) -> float:
    return omega / RPM
