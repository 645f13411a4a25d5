"""Checks of command-line values, run before a command opens, starts or writes anything.

Bad input must stop a command at start-up with one line naming the option, the
value and what is allowed (a :class:`~hil.errors.UsageError`, exit code 2), never
with a traceback, and never after a run whose results then cannot be written: each
command checks its values and every output path first.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from pathlib import Path

from hil.errors import UsageError


def number(option: str, value: float | None, lo: float, hi: float, unit: str = "",
           *, lo_open: bool = False) -> float | None:
    """value if it is finite and in [lo, hi] (or (lo, hi] with lo_open); None passes."""
    if value is None:
        return None
    u = f" {unit}" if unit else ""
    if not math.isfinite(value):
        raise UsageError(option, f"value {value} is not a finite number")
    if value < lo or value > hi or (lo_open and value == lo):
        left = "(" if lo_open else "["
        raise UsageError(option, f"value {value:g}{u} out of range {left}{lo:g}, {hi:g}]{u}")
    return value


def integer(option: str, value: int | None, lo: int, hi: int) -> int | None:
    """value if it lies in [lo, hi]; None passes."""
    if value is not None and not lo <= value <= hi:
        raise UsageError(option, f"value {value} out of range [{lo}, {hi}]")
    return value


def output_file(option: str, path: str | None,
                suffixes: Iterable[str] | None = None) -> Path | None:
    """A file that can be created or overwritten: its directory exists and is
    writable, it is not a directory, its suffix is one of ``suffixes`` (if given)."""
    if path is None:
        return None
    p = Path(path)
    if suffixes is not None:
        allowed = sorted(suffixes)
        if p.suffix.lower() not in allowed:
            raise UsageError(option, f"{path}: suffix {p.suffix or '(none)'!r} not one of "
                             f"{', '.join(allowed)}")
    if p.is_dir():
        raise UsageError(option, f"{path} is a directory, not a file")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise UsageError(option, f"{path}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise UsageError(option, f"{path} cannot be written (permission denied)")
    return p


def output_dir(option: str, path: str) -> Path:
    """A directory that exists and is writable, or can be made: it is not a file and
    its nearest existing ancestor is a writable directory."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(option, f"{path} exists and is not a directory")
    ancestor = p
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise UsageError(option, f"{path}: {ancestor} is not a directory")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise UsageError(option, f"{path} cannot be written in {ancestor} (permission denied)")
    return p
