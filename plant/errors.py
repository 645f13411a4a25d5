"""Errors raised by the plant package.

Hierarchy (modelled on python-can's ``can.exceptions``)::

    PlantError                  root of everything the plant raises
     +-- ParameterError         (also ValueError) a bad parameter file or value
     +-- PlantStateError        (also RuntimeError) a lifecycle call in the wrong state
     +-- SyncCalibrationError   (also ValueError) the parameter set's reference shift
                                does not synchronise, or a sync-time target cannot
                                be met within the cone-friction range
"""

from __future__ import annotations


class PlantError(Exception):
    """Root of all errors raised by :mod:`plant`."""


class ParameterError(PlantError, ValueError):
    """A parameter file or value is missing, unknown, non-finite or out of range.

    The message always names the file, the key, the offending value and what is
    allowed, so the user can fix the file without reading code.
    """

    def __init__(self, source: str, key: str, problem: str) -> None:
        self.source = source
        self.key = key
        self.problem = problem
        super().__init__(f"{source}: {key}: {problem}")


class PlantStateError(PlantError, RuntimeError):
    """A lifecycle method was called in a state that does not allow it."""


class SyncCalibrationError(PlantError, ValueError):
    """A reference shift does not synchronise, or a sync-time target cannot be met."""
