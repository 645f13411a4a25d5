"""Every tick of the plant, as the server saw it: the truth behind a wall-clock run.

``amt-hil serve --trace run.npz`` keeps, per tick, the plant time, the wall time at
the tick's start (the clock of the log's timestamps), every plant output and every
applied plant input (after supervision: what the physics used), and writes them as
one ``.npz`` when the server stops (SIGINT/SIGTERM included). ``amt-hil shift
--realtime`` reads it for the KPIs a bus log alone cannot give (energies, sync
slip at 1 kHz).

Rows go into preallocated blocks (no per-tick allocation, off the rx -> tx path).
Memory is bounded: after ``max_ticks`` (default 10 minutes, ~450 MB) recording stops
with a warning; the candump log goes on.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from plant import signals as S

BLOCK_TICKS = 10_000     # rows per block: 10 s of a 1 kHz run, ~7 MB
MAX_TICKS = 600_000      # 10 minutes at 1 kHz

log = logging.getLogger(__name__)


class PlantTrace:
    """Append-only per-tick record of a :class:`plant.plant.Plant`'s outputs and inputs."""

    def __init__(self, max_ticks: int = MAX_TICKS) -> None:
        self.n_out = len(S.OUTPUTS)
        self.n_in = len(S.INPUTS)
        self.max_ticks = max_ticks
        self.ticks = 0
        self._blocks: list[np.ndarray] = []
        self._row = BLOCK_TICKS            # no block yet

    def record(self, wall: float, y: np.ndarray, u: np.ndarray) -> None:
        if self.ticks >= self.max_ticks:
            if self.ticks == self.max_ticks:
                log.warning("plant trace full after %d ticks: no more rows recorded",
                            self.max_ticks)
                self.ticks += 1
            return
        self.ticks += 1
        if self._row == BLOCK_TICKS:
            self._blocks.append(np.empty((BLOCK_TICKS, 1 + self.n_out + self.n_in)))
            self._row = 0
        row = self._blocks[-1][self._row]
        row[0] = wall
        row[1:1 + self.n_out] = y
        row[1 + self.n_out:] = u
        self._row += 1

    def rows(self) -> np.ndarray:
        if not self._blocks:
            return np.empty((0, 1 + self.n_out + self.n_in))
        return np.concatenate(self._blocks[:-1] + [self._blocks[-1][:self._row]])

    def save(self, path: str | Path) -> None:
        """Write ``wall`` (s, time.time() at each tick's start), ``outputs`` and
        ``inputs`` (SI, columns named by ``output_names`` / ``input_names``)."""
        r = self.rows()
        np.savez(path, wall=r[:, 0], outputs=r[:, 1:1 + self.n_out],
                 inputs=r[:, 1 + self.n_out:],
                 output_names=np.array([s.name for s in S.OUTPUTS]),
                 input_names=np.array([s.name for s in S.INPUTS]))


def load_trace(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays :meth:`PlantTrace.save` wrote."""
    with np.load(path) as z:
        return {k: z[k] for k in z.files}
