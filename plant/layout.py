"""Named index layouts for the flat float64 arrays the numba kernels work on.

Kernels take plain arrays (fast, no Python objects inside the substep loop), but
nobody should write ``state[17]``. A :class:`Layout` is declared once from a list
of ``(name, size)`` pairs; its attributes are the integer offsets, and modules bind
them to module-level constants that numba freezes into the compiled code.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Layout:
    """Offsets of named slots (scalars or fixed-size vectors) in one float64 array."""

    name: str
    fields: tuple[tuple[str, int], ...]
    offsets: dict[str, int] = field(init=False, repr=False)
    size: int = field(init=False)

    def __post_init__(self) -> None:
        offsets: dict[str, int] = {}
        pos = 0
        for key, n in self.fields:
            if key in offsets:
                raise ValueError(f"layout {self.name}: duplicate slot {key!r}")
            if n < 1:
                raise ValueError(f"layout {self.name}: slot {key!r} has size {n}")
            offsets[key] = pos
            pos += n
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "size", pos)

    def __getattr__(self, key: str) -> int:
        try:
            return self.__dict__["offsets"][key]
        except KeyError:
            raise AttributeError(f"layout {self.name} has no slot {key!r}") from None

    def width(self, key: str) -> int:
        """Number of elements of slot ``key``."""
        return dict(self.fields)[key]

    def names(self) -> list[str]:
        """Slot names in order."""
        return [k for k, _ in self.fields]
