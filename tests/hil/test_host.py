"""hil.host.PlantHost: the plant server hosted in-process on a bus the caller owns,
in a thread (wall clock) or in the caller's loop (lockstep)."""

from __future__ import annotations

import itertools
import os
import time

import can
import pytest

from hil.errors import HostStateError
from hil.host import PlantHost
from hil.mapping import load_contract
from hil.node import ContractClient
from plant.plant import OperatingPoint
from plant.units import KMH

_channels = itertools.count()


def _channel() -> str:
    return f"host-test-{os.getpid()}-{next(_channels)}"


@pytest.fixture(scope="module")
def contract():
    return load_contract()


def test_host_in_the_callers_loop_answers_a_client(contract, tmp_path):
    """Lockstep: the caller ticks the host; the client's E2E-sealed frames are applied
    and every plant frame comes back on the same virtual channel."""
    ch = _channel()
    log = tmp_path / "bus.log"
    with can.Bus(interface="virtual", channel=ch) as plant_bus, \
            can.Bus(interface="virtual", channel=ch) as client_bus:
        client = ContractClient(client_bus, contract)
        host = PlantHost(plant_bus, operating_point=OperatingPoint(gear=2, vehicle_speed=40 * KMH),
                         realtime=False, log=log, contract=contract)
        try:
            for _ in range(200):
                client.send("TCU_Valves", LineValveCurrent=1000.0, ClutchPositionDemand=100.0)
                client.send("ECU_Control", ThrottleDemand=40.0)
                host.tick()
                client.drain()
        finally:
            s = host.stop()
    assert s["ticks"] == 200
    assert s["counts"]["rx_frames"] == 400
    assert s["counts"].get("e2e_errors", 0) == 0 and s["counts"].get("timeouts", 0) == 0
    assert s["messages"]["TCU_Valves"] == {"timed_out": False, "e2e_invalid": False,
                                           "superseded": 0, "over_budget": 0}
    assert {"PLANT_Fast", "PLANT_Hydraulics", "PLANT_Driveline",
            "PLANT_Status"} <= set(client.received)
    assert len(client.received["PLANT_Fast"]) == 200
    assert client.last("PLANT_Hydraulics")["EngagedGear"] == 2
    assert host.plant.output("engine_speed") > 0.0
    assert log.stat().st_size > 0 and host.summary() == s
    with pytest.raises(HostStateError):
        host.tick()                     # stopped


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1",
                    reason="wall-clock test: runs once, in the JIT pass")
def test_host_thread_in_real_time_with_a_context_manager(contract):
    ch = _channel()
    with can.Bus(interface="virtual", channel=ch) as plant_bus, \
            can.Bus(interface="virtual", channel=ch) as client_bus:
        client = ContractClient(client_bus, contract)
        with PlantHost(plant_bus, operating_point=OperatingPoint(gear=2, vehicle_speed=40 * KMH),
                       contract=contract) as host:
            assert host.running
            t_end = time.monotonic() + 0.5
            while time.monotonic() < t_end:
                client.send("TCU_Valves", LineValveCurrent=1000.0, ClutchPositionDemand=100.0)
                client.send("ECU_Control", ThrottleDemand=40.0)
                client.drain()
                time.sleep(0.001)
        assert not host.running
        with pytest.raises(HostStateError, match="lockstep only"):
            host.tick()
        s = host.summary()
        client.drain()
    assert 300 < s["ticks"] < 1500
    assert s["counts"]["rx_frames"] > 300
    assert s["counts"].get("e2e_errors", 0) == 0
    assert len(client.received["PLANT_Fast"]) > 300
    assert "lateness_us" in s
    with pytest.raises(HostStateError):
        host.start()                    # a stopped host is not restarted


def test_host_thread_runs_its_duration(contract):
    """realtime=False in a thread: as fast as possible, for the duration."""
    with can.Bus(interface="virtual", channel=_channel()) as bus:
        host = PlantHost(bus, realtime=False, contract=contract).start(duration=0.05)
        assert host.join(timeout=60)
        assert host.stop()["ticks"] == 50


def test_what_ends_the_loop_comes_back_from_stop(contract, monkeypatch):
    """An error in the server thread (here the bus's send) is raised by stop() in the
    caller's thread, after cleaning up; the summary stays available."""
    with can.Bus(interface="virtual", channel=_channel()) as bus:
        host = PlantHost(bus, realtime=False, contract=contract)

        def broken(msg, timeout=None):
            raise ZeroDivisionError("broken bus")
        monkeypatch.setattr(bus, "send", broken)
        host.start()
        assert host.join(timeout=60)
        with pytest.raises(ZeroDivisionError, match="broken bus"):
            host.stop()
        assert host.summary()["ticks"] == 0
        assert host.stop()["ticks"] == 0        # reported once; stopping again is quiet
