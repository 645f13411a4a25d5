"""Named index layouts of the flat float64 arrays the numba kernels work on.

Kernels take plain arrays (fast, no Python objects inside the substep loop), but
nobody writes ``state[17]``. Every layout is an ``IntEnum`` whose members are the
slot names; numba folds a member such as ``ClutchParam.mu_static`` into a constant,
so the kernels index with the name itself.

* :func:`state_layout` declares a state, input, output or scratch vector from
  ``(name, size)`` pairs (a vector slot spans ``size`` entries from its member).
* :func:`param_layout` generates a parameter vector's layout from the parameter
  dataclasses: one member per scalar field, named as the field (and so as the TOML
  key), then the values a component derives from them. :func:`pack` fills it in one
  generic loop. One name from the TOML key to the kernel.

The component sizes the shared layouts depend on live here too, below every
component, so no component imports another just for a size.
"""

from __future__ import annotations

from dataclasses import fields
from enum import IntEnum
from typing import Any, Iterable

import numpy as np

N_RAILS = 4              # shift rails of the gearbox (inputs valve_a..d, outputs fork_a..d)
N_FACES_MAX = 8          # clutch friction faces the state and signal registry have slots for
N_CYL_MAX = 12           # cylinders the engine state has slots for

_SIZES: dict[type, int] = {}


def state_layout(name: str, slots: Iterable[tuple[str, int]]) -> type[IntEnum]:
    """An IntEnum of slot offsets; ``size_of(layout)`` is the array length."""
    members, pos = [], 0
    for key, n in slots:
        if n < 1:
            raise ValueError(f"layout {name}: slot {key!r} has size {n}")
        members.append((key, pos))
        pos += n
    if len({k for k, _ in members}) != len(members):
        raise ValueError(f"layout {name}: duplicate slot names")
    layout = IntEnum(name, members, module=__name__)
    _SIZES[layout] = pos
    return layout


def size_of(layout: type[IntEnum]) -> int:
    """Number of float64 entries of an array with this layout."""
    return _SIZES[layout]


def scalar_fields(cls: type) -> list[str]:
    """Names of the scalar and integer fields of a parameter dataclass."""
    return [f.name for f in fields(cls) if f.metadata.get("kind") in ("scalar", "integer")]


def param_layout(name: str, sources: Iterable[type],
                 derived: Iterable[str] = ()) -> type[IntEnum]:
    """Layout of a parameter vector: every scalar field of the dataclasses ``sources``
    under its own name, then the ``derived`` values (computed by the component)."""
    names = [n for cls in sources for n in scalar_fields(cls)] + list(derived)
    return state_layout(name, ((n, 1) for n in names))


def pack(layout: type[IntEnum], sources: Iterable[Any],
         derived: dict[str, float] | None = None) -> np.ndarray:
    """The parameter vector of ``layout``: each member's value is the field of that
    name of the first object in ``sources`` that has it, else ``derived[name]``."""
    derived = derived or {}
    objs = list(sources)
    p = np.zeros(size_of(layout))
    for member in layout:
        owner = next((o for o in objs if member.name in scalar_fields(type(o))), None)
        if owner is not None:
            p[member] = getattr(owner, member.name)
        elif member.name in derived:
            p[member] = derived[member.name]
        else:
            raise KeyError(f"{layout.__name__}.{member.name}: no field or derived value")
    extra = set(derived) - {m.name for m in layout}
    if extra:
        raise KeyError(f"{layout.__name__}: derived values without a slot: {sorted(extra)}")
    return p
