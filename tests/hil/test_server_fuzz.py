"""Random frames against the server: it never crashes, never feeds NaN to the plant,
and accounts for every frame it receives."""

from __future__ import annotations

import os

import can
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil.clock import VirtualClock
from hil.mapping import load_contract
from hil.server import PlantServer
from plant.plant import OperatingPoint, Plant

CONTRACT = load_contract()
KNOWN = [c.frame_id for c in CONTRACT.codec.codecs]
FD_LENGTHS = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64]

frames = st.builds(
    dict,
    arbitration_id=st.one_of(st.sampled_from(KNOWN), st.integers(0, 0x7FF)),
    is_extended_id=st.booleans(),
    is_fd=st.booleans(),
    is_remote_frame=st.booleans(),
    is_error_frame=st.booleans(),
    length=st.sampled_from(FD_LENGTHS),
    seed=st.integers(0, 2**32 - 1),
)

PLANT = Plant()


@settings(max_examples=40 if os.environ.get("NUMBA_DISABLE_JIT") != "1" else 8,
          deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(batch=st.lists(st.lists(frames, max_size=20), min_size=1, max_size=8))
def test_random_frames_are_survived_and_counted(batch):
    PLANT.initialize(OperatingPoint(gear=2, vehicle_speed=15.0))
    channel = f"fuzz-{os.getpid()}-{id(batch)}"
    sbus = can.Bus(interface="virtual", channel=channel, rx_queue_size=10000)
    cbus = can.Bus(interface="virtual", channel=channel)
    try:
        server = PlantServer(PLANT, sbus, CONTRACT, VirtualClock())
        sent = 0
        for tick_frames in batch:
            for f in tick_frames:
                rng = np.random.default_rng(f["seed"])
                n = f["length"] if f["is_fd"] or f["length"] <= 8 else 8
                data = bytes(rng.integers(0, 256, n, dtype=np.uint8))
                msg = can.Message(arbitration_id=f["arbitration_id"] & (
                    0x1FFFFFFF if f["is_extended_id"] else 0x7FF),
                    is_extended_id=f["is_extended_id"], is_fd=f["is_fd"] and not
                    f["is_remote_frame"], is_remote_frame=f["is_remote_frame"],
                    is_error_frame=f["is_error_frame"],
                    data=None if f["is_remote_frame"] else data,
                    dlc=n if f["is_remote_frame"] else None)
                cbus.send(msg)
                sent += 1
            server.tick(server.ticks * 1e-3)
            assert np.all(np.isfinite(PLANT.u)) and np.all(np.isfinite(PLANT.y))
        c = server.counts
        accounted = (c["rx_frames"] + c["bad_length"] + c["unknown_id"] + c["other_rejected"]
                     + c["not_for_plant"] + c["own_id"] + c["own_echo"])
        assert accounted == sent
    finally:
        sbus.shutdown()
        cbus.shutdown()
