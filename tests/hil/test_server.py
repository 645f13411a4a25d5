"""The plant server in lockstep on python-can's virtual bus, driven by a test client."""

from __future__ import annotations

import itertools

import can
import pytest

from hil.clock import VirtualClock
from hil.mapping import load_contract
from hil.node import ContractClient as Client
from hil.server import PlantServer
from plant import signals as S
from plant.plant import OperatingPoint, Plant
from plant.units import RPM

_channels = itertools.count()


@pytest.fixture(scope="module")
def contract():
    return load_contract()


@pytest.fixture
def rig(contract):
    """(server, client) on a fresh virtual channel; both buses shut down afterwards."""
    channel = f"test-server-{next(_channels)}"
    sbus = can.Bus(interface="virtual", channel=channel, rx_queue_size=10000)
    cbus = can.Bus(interface="virtual", channel=channel)
    plant = Plant()
    plant.initialize(OperatingPoint(gear=1, vehicle_speed=10.0))
    server = PlantServer(plant, sbus, contract, VirtualClock())
    yield server, Client(cbus, contract)
    sbus.shutdown()
    cbus.shutdown()


def _drive(server, client, ticks, throttle=30.0, skip_ecu=False, **ecu):
    for _ in range(ticks):
        client.send("TCU_Valves", LineValveCurrent=1000.0, ClutchPositionDemand=100.0)
        if not skip_ecu:
            client.send("ECU_Control", ThrottleDemand=throttle, **ecu)
        server.tick(server.ticks * 1e-3)
        client.drain()


def test_control_frames_reach_the_plant_and_sensor_frames_come_back(rig):
    """Throttle 30 % arrives as 0.30 exactly; PLANT_Fast reports the plant's engine
    speed within its 0.25 rpm resolution; line valve 1000 mA arrives as 1.0 A."""
    server, client = rig
    _drive(server, client, 300)
    u = server.plant.u
    assert u[S.INPUT_INDEX["throttle"]] == pytest.approx(0.30, abs=1e-12)
    assert u[S.INPUT_INDEX["line_valve"]] == pytest.approx(1.0, abs=1e-12)
    fast = client.last("PLANT_Fast")
    rpm = server.plant.output("engine_speed") / RPM
    assert fast["EngineSpeed"] == pytest.approx(rpm, abs=0.125 + 1e-9)


def test_frames_follow_their_cycle_times(rig):
    """Over 1000 ticks: 1 ms frames 1000 times, 10 ms frames 100, 100 ms frames 10."""
    server, client = rig
    _drive(server, client, 1000)
    n = {k: len(v) for k, v in client.received.items()}
    assert n == {"PLANT_Fast": 1000, "PLANT_Hydraulics": 100, "PLANT_Driveline": 100,
                 "PLANT_Status": 10}


def test_timeout_substitutes_and_recovers_after_two_good_frames(rig):
    """ECU silent for more than 3 cycles: timed out, throttle -> start value 0, status
    flag set, one timeout counted; two good frames later it is applied again."""
    server, client = rig
    _drive(server, client, 50, throttle=40.0)
    _drive(server, client, 4, skip_ecu=True)
    sup = next(s for s in server.supervisors.values() if s.binding.codec.name == "ECU_Control")
    assert sup.timed_out
    assert server.plant.u[S.INPUT_INDEX["throttle"]] == 0.0
    assert server.counts["timeouts"] == 1
    _drive(server, client, 100, skip_ecu=True)
    status = client.last("PLANT_Status")
    assert status["RxTimeout_ECU_Control"] == 1 and status["CountTimeouts"] == 1
    _drive(server, client, 1, throttle=40.0)
    assert server.plant.u[S.INPUT_INDEX["throttle"]] == 0.0      # one good frame: not yet
    _drive(server, client, 1, throttle=40.0)
    assert server.plant.u[S.INPUT_INDEX["throttle"]] == pytest.approx(0.40, abs=1e-12)


def test_e2e_failures_are_not_applied_and_invalidate_after_five(rig):
    """Bad CRCs are counted and not applied; the fifth in a row makes the message
    invalid (substitute value); two good frames make it valid again. (Bursts within
    one tick, so the 3-cycle timeout does not interfere.)"""
    server, client = rig
    _drive(server, client, 20, throttle=20.0)
    for _ in range(4):
        client.send("ECU_Control", ThrottleDemand=90.0, corrupt_crc=True)
    server.tick(server.ticks * 1e-3)
    sup = next(s for s in server.supervisors.values() if s.binding.codec.name == "ECU_Control")
    assert server.plant.u[S.INPUT_INDEX["throttle"]] == pytest.approx(0.20, abs=1e-12)
    assert not sup.e2e_invalid and server.counts["e2e_errors"] == 4
    client.send("ECU_Control", ThrottleDemand=90.0, corrupt_crc=True)
    server.tick(server.ticks * 1e-3)
    assert sup.e2e_invalid
    assert server.plant.u[S.INPUT_INDEX["throttle"]] == 0.0       # substitute
    client.send("ECU_Control", ThrottleDemand=25.0)
    client.send("ECU_Control", ThrottleDemand=25.0)
    server.tick(server.ticks * 1e-3)
    assert not sup.e2e_invalid
    assert server.plant.u[S.INPUT_INDEX["throttle"]] == pytest.approx(0.25, abs=1e-12)


def test_repeated_counter_is_an_e2e_error(rig):
    server, client = rig
    _drive(server, client, 5)
    before = server.counts["e2e_errors"]
    c = client.senders["ECU_Control"].counter
    client.send("ECU_Control", ThrottleDemand=10.0, counter=(c - 1) % 16)
    server.tick(server.ticks * 1e-3)
    assert server.counts["e2e_errors"] == before + 1
    assert server.counts["e2e_repeated"] == 1


def test_garbage_frames_are_counted_and_ignored(rig):
    """Wrong length, unknown id, extended copy, remote and error frames: each counted
    once in its counter, none applied, the plant keeps running."""
    server, client = rig
    _drive(server, client, 10)
    good = client.frame("TCU_Valves", LineValveCurrent=0.0)
    client.bus.send(can.Message(arbitration_id=0x100, data=bytes(good.data[:20]), is_fd=True,
                                is_extended_id=False))
    client.bus.send(can.Message(arbitration_id=0x7FF, data=bytes(8), is_fd=True,
                                is_extended_id=False))
    client.bus.send(can.Message(arbitration_id=0x100, data=bytes(good.data), is_fd=True,
                                is_extended_id=True))
    client.bus.send(can.Message(arbitration_id=0x101, is_remote_frame=True, dlc=8,
                                is_extended_id=False))
    client.bus.send(can.Message(arbitration_id=0, is_error_frame=True, is_extended_id=False))
    t0 = server.plant.time
    server.tick(server.ticks * 1e-3)
    c = server.counts
    assert (c["bad_length"], c["unknown_id"], c["other_rejected"]) == (1, 1, 3)
    assert server.plant.u[S.INPUT_INDEX["line_valve"]] == pytest.approx(1.0, abs=1e-12)
    assert server.plant.time == pytest.approx(t0 + 1e-3, abs=1e-12)


def test_out_of_range_values_are_clamped_and_counted(rig, contract):
    """ThrottleDemand raw 60000 (= 120 %) is clamped to 100 % and flagged."""
    server, client = rig
    _drive(server, client, 5)
    mc = contract.codec.by_name["ECU_Control"]
    sender = client.senders["ECU_Control"]
    raw = mc.message.encode({**dict(zip(mc.names, mc.initial)),
                             "ECU_Control_Counter": sender.next_counter()},
                            scaling=True, strict=False)
    word = int.from_bytes(raw, "little") | (60000 << 16)
    data = sender.seal(word.to_bytes(mc.length, "little"))
    client.bus.send(can.Message(arbitration_id=mc.frame_id, data=data, is_fd=True,
                                is_extended_id=False))
    server.tick(server.ticks * 1e-3)
    assert server.plant.u[S.INPUT_INDEX["throttle"]] == 1.0
    assert server.counts["clamped"] == 1
    assert server.flags["clamped.ECU_Control.ThrottleDemand"] == 1


def test_status_frame_carries_the_counters(rig):
    server, client = rig
    _drive(server, client, 10)
    client.bus.send(can.Message(arbitration_id=0x7FF, data=bytes(8), is_fd=True,
                                is_extended_id=False))
    _drive(server, client, 200)
    st = client.last("PLANT_Status")
    assert st["CountUnknownId"] == 1
    assert st["SimTime"] == pytest.approx(server.plant.time, abs=0.1)


def _run_once(contract, channel):
    sbus = can.Bus(interface="virtual", channel=channel, rx_queue_size=10000)
    cbus = can.Bus(interface="virtual", channel=channel)
    plant = Plant()
    plant.initialize(OperatingPoint(gear=2, vehicle_speed=20.0))
    server = PlantServer(plant, sbus, contract, VirtualClock())
    client = Client(cbus, contract)
    _drive(server, client, 300, throttle=70.0)
    frames = [(n, bytes(m.data)) for n, ms in sorted(client.received.items()) for m in ms]
    sbus.shutdown()
    cbus.shutdown()
    return frames


def test_lockstep_is_bit_identical(contract):
    """Same input frames, same plant frames, byte for byte."""
    a = _run_once(contract, "test-det-a")
    b = _run_once(contract, "test-det-b")
    assert len(a) > 300 and a == b
