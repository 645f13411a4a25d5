"""Errors raised by the ecu_tcu package.

Hierarchy (after python-can's ``can.exceptions``: a root, subclasses that also
inherit the matching built-in, ``raise ... from err``)::

    ControllerError             root of everything ecu_tcu raises
     +-- CalibrationError       (also ValueError) a controller calibration or
     |                          construction value out of range
     +-- TraceError             (also ValueError) a shift trace the KPIs cannot judge
     |                          (wrong shape, sampling, missing signals)
     +-- WallClockRunError      (also RuntimeError) a node process of a wall-clock run
     |                          failed or did not come up
     +-- SyncRunError           (also RuntimeError) a node process of a synchronised
                                lockstep run (shift --sync) failed or did not come up

Errors of the bus side (opening a bus, the contract) stay :mod:`hil.errors`.
"""

from __future__ import annotations


class ControllerError(Exception):
    """Root of all errors raised by :mod:`ecu_tcu`."""


class CalibrationError(ControllerError, ValueError):
    """A calibration or construction value of a controller is out of range."""


class TraceError(ControllerError, ValueError):
    """A trace handed to the shift KPIs cannot be judged; the message says why."""


class WallClockRunError(ControllerError, RuntimeError):
    """A node process of a wall-clock run failed or did not come up."""


class SyncRunError(ControllerError, RuntimeError):
    """A node process of a synchronised lockstep run failed or did not come up."""
