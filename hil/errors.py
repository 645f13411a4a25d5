"""Errors raised by the hil package.

Hierarchy (after python-can's ``can.exceptions``: a root, subclasses that also
inherit the matching built-in, ``raise ... from err``)::

    HilError                    root of everything hil raises
     +-- UsageError             (also ValueError) a bad command-line value
     +-- ConfigError            (also ValueError) DBC, mapping or sidecar problems;
     |                          carries every problem found, not just the first
     +-- BusOpenError           (also OSError) the CAN bus could not be opened
     +-- CommandLoadError       (also ImportError) a registered command cannot be loaded
     +-- ServerAbort            (also RuntimeError) the real-time loop gave up
     |                          (more overruns than --max-overruns)
     +-- HostStateError         (also RuntimeError) a hil.host.PlantHost call out of
     |                          order (tick while its thread runs, start after stop)
     +-- SyncError              (also RuntimeError) synchronised lockstep: a node
     |                          stopped answering or a data frame was lost
     +-- RecordingError         (also RuntimeError) the log could not be written to
                                the end (disk full, file removed); the run went on

Parameter-file problems stay :class:`plant.errors.ParameterError`. The command line
turns errors into exit codes by the built-in they inherit (:func:`hil.cli.exit_code`):
a RuntimeError means the run failed (1), anything else bad input (2).
"""

from __future__ import annotations


class HilError(Exception):
    """Root of all errors raised by :mod:`hil`."""


class UsageError(HilError, ValueError):
    """A command-line value is not allowed; names the option and the problem."""

    def __init__(self, option: str, problem: str) -> None:
        self.option = option
        self.problem = problem
        super().__init__(f"command line: {option}: {problem}")


class ConfigError(HilError, ValueError):
    """One or more configuration problems; ``problems`` lists them all."""

    def __init__(self, source: str, problems: list[str]) -> None:
        self.source = source
        self.problems = list(problems)
        lines = "\n  ".join(self.problems)
        super().__init__(f"{source}: {len(self.problems)} problem(s):\n  {lines}")


class BusOpenError(HilError, OSError):
    """The bus could not be opened (interface, channel or its options)."""


class CommandLoadError(HilError, ImportError):
    """A command registered in the ``amt_hil.commands`` entry-point group cannot be
    loaded (its module fails to import or has no working ``register``)."""


class ServerAbort(HilError, RuntimeError):
    """The server stopped itself, e.g. because real time could not be kept."""


class HostStateError(HilError, RuntimeError):
    """A :class:`hil.host.PlantHost` method called in the wrong state."""


class SyncError(HilError, RuntimeError):
    """Synchronised lockstep (:mod:`hil.sync_step`): a node did not answer its step,
    or its received-frame count shows a lost data frame; the run stops."""


class RecordingError(HilError, RuntimeError):
    """The log stopped recording during the run (disk full, file removed): the run
    itself went on, but its log is incomplete."""
