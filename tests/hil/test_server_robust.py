"""The server against a hostile or failing bus, in lockstep on virtual buses: bus
errors counted and survived, a lost bus reopened, the newest frames applied after a
stall and a flood, every frame in the log with its direction, and a failing log."""

from __future__ import annotations

import errno
import itertools
import logging

import can
from can.interfaces.virtual import VirtualBus
import pytest

from hil.buslink import RateLimitedLog, error_kind
from hil.clock import VirtualClock
from hil.mapping import load_contract
from hil.node import ContractClient as Client
from hil.recorder import Recorder
from hil.server import PlantServer, ServerConfig
from plant import signals as S
from plant.plant import OperatingPoint, Plant

_channels = itertools.count()


@pytest.fixture(scope="module")
def contract():
    return load_contract()


class FlakyBus(VirtualBus):
    """A virtual bus that raises what real buses raise: on chosen receive calls, on
    every send while ``enobufs``, on everything while ``dead``."""

    def __init__(self, *args, fail_recv=(), **kwargs):
        super().__init__(*args, **kwargs)
        self.fail_recv = set(fail_recv)
        self.recv_calls = 0
        self.enobufs = False
        self.dead = False

    def recv(self, timeout=None):
        self.recv_calls += 1
        if self.dead:
            raise can.CanOperationError("Error receiving: [Errno 100] Network is down")
        if self.recv_calls in self.fail_recv:
            raise can.CanOperationError("could not unpack received message")
        return super().recv(timeout)

    def send(self, msg, timeout=None):
        if self.dead:
            raise OSError(errno.ENETDOWN, "Network is down")
        if self.enobufs:
            raise can.CanOperationError("Failed to transmit: No buffer space available",
                                        error_code=errno.ENOBUFS)
        super().send(msg, timeout)


def _rig(contract, bus_cls=VirtualBus, recorder=None, config=None,
         factory=None, **bus_kw):
    channel = f"robust-{next(_channels)}"
    sbus = bus_cls(channel=channel, rx_queue_size=20000, **bus_kw)
    cbus = can.Bus(interface="virtual", channel=channel)
    plant = Plant()
    plant.initialize(OperatingPoint(gear=1, vehicle_speed=10.0))
    server = PlantServer(plant, sbus, contract, VirtualClock(), recorder, config,
                         bus_factory=factory)
    return server, Client(cbus, contract), channel


def _close(server, client):
    server.link.close()
    client.bus.shutdown()


def _tick(server, client, ecu=True, tcu=True, **ecu_values):
    if tcu:
        client.send("TCU_Valves", LineValveCurrent=1000.0, ClutchPositionDemand=100.0)
    if ecu:
        client.send("ECU_Control", **({"ThrottleDemand": 30.0} | ecu_values))
    server.tick(server.ticks * 1e-3)
    client.drain()


def _sup(server, name):
    return next(s for s in server.supervisors.values() if s.binding.codec.name == name)


# --- bus errors --------------------------------------------------------------------------


def test_receive_errors_are_counted_by_kind_and_the_frames_behind_them_still_read(contract):
    server, client, _ = _rig(contract, FlakyBus, fail_recv=range(10, 200, 3))
    try:
        for _ in range(100):
            _tick(server, client)
        c = server.counts
        assert c["rx_errors"] > 30 and c["bus_errors"] == c["rx_errors"]
        assert server.link.kinds == {"recv CanOperationError": c["rx_errors"]}
        assert not _sup(server, "ECU_Control").timed_out
        assert server.plant.u[S.INPUT_INDEX["throttle"]] == pytest.approx(0.30, abs=1e-12)
        assert server.ticks == 100
        assert 0 < client.last("PLANT_Status")["CountBusErrors"] <= c["bus_errors"]
    finally:
        _close(server, client)


def test_send_errors_never_stop_the_plant_and_the_frames_are_not_logged(contract, tmp_path):
    rec = Recorder(tmp_path / "run.log")
    server, client, _ = _rig(contract, FlakyBus, recorder=rec)
    try:
        for _ in range(10):
            _tick(server, client)
        server.link.bus.enobufs = True
        for _ in range(20):
            _tick(server, client)
        server.link.bus.enobufs = False
        for _ in range(10):
            _tick(server, client)
        rec.close()
        c = server.counts
        assert c["tx_dropped"] == c["tx_errors"] == 20 + 2 + 2     # PLANT_Fast + 10 ms ones
        assert server.link.kinds == {"send CanOperationError ENOBUFS": 24}
        sent = [m for m in can.LogReader(str(tmp_path / "run.log")) if not m.is_rx]
        assert len(sent) == c["tx_frames"]
        assert server.plant.time == pytest.approx(40e-3, abs=1e-12)
    finally:
        _close(server, client)


def test_a_dead_bus_times_the_inputs_out_is_reopened_with_backoff_and_works_again(contract):
    made = []

    def factory():
        if len(made) < 2:
            made.append(None)
            raise can.CanInitializationError("No such device")
        bus = can.Bus(interface="virtual", channel=channel, rx_queue_size=20000)
        made.append(bus)
        return bus

    server, client, channel = _rig(contract, FlakyBus, factory=factory)
    try:
        for _ in range(20):
            _tick(server, client, ThrottleDemand=40.0)
        old = server.link.bus
        old.dead = True
        # 0.2 s of nothing but errors: down; reopen after 0.1 s, failing twice
        # (waits 0.2 s, 0.4 s), then the third attempt works
        ticks_down = None
        for k in range(1200):
            _tick(server, client, ThrottleDemand=40.0)
            if server.link.down and ticks_down is None:
                ticks_down = k
            if server.link.reopens:
                break
        assert ticks_down == pytest.approx(200, abs=2)
        assert len(made) == 3 and server.link.bus is made[2]
        assert k - ticks_down == pytest.approx(100 + 200 + 400, abs=3)
        assert _sup(server, "ECU_Control").timed_out
        assert server.plant.u[S.INPUT_INDEX["throttle"]] == 0.0       # substitute
        assert server.counts["bus_reopens"] == 1
        for _ in range(5):
            _tick(server, client, ThrottleDemand=40.0)
        assert server.plant.u[S.INPUT_INDEX["throttle"]] == pytest.approx(0.40, abs=1e-12)
        assert server.ticks == k + 1 + 20 + 5
        for _ in range(100):
            _tick(server, client, ThrottleDemand=40.0)
        assert client.last("PLANT_Status")["CountBusReopens"] == 1
        assert server.summary()["bus"]["reopens"] == 1
        server.link.close()
        assert server.summary()["bus"]["down"] is False       # closed, not lost
    finally:
        _close(server, client)
        old.shutdown()


def test_without_a_factory_a_dead_bus_is_kept_and_the_drain_stops_early(contract):
    server, client, _ = _rig(contract, FlakyBus)
    try:
        _tick(server, client)
        server.link.bus.dead = True
        calls = server.link.bus.recv_calls
        for _ in range(500):
            _tick(server, client)
        assert not server.link.down
        assert server.link.bus.recv_calls - calls == 500 * ServerConfig().rx_errors_per_tick
        assert server.ticks == 501
    finally:
        server.link.bus.dead = False
        _close(server, client)


def test_error_reports_are_rate_limited_per_kind_with_the_count(caplog):
    t = [0.0]
    rl = RateLimitedLog(logging.getLogger("test.rl"), clock=lambda: t[0])
    caplog.set_level(logging.WARNING, logger="test.rl")
    for i in range(2500):
        t[0] = i * 1e-3
        rl.report("bus recv CanOperationError", "could not unpack")
        rl.report("bus send OSError ENOBUFS", "no buffer space")
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 6
    assert lines[0] == "bus recv CanOperationError: could not unpack"
    assert lines[2] == "bus recv CanOperationError: could not unpack (999 more since the " \
                       "last report)"


def test_error_kind_names_the_errno_of_the_cause():
    try:
        try:
            raise OSError(errno.ENOBUFS, "No buffer space available")
        except OSError as e:
            raise can.CanOperationError("failed to send via socket") from e
    except can.CanError as err:
        assert error_kind("send", err) == "send CanOperationError ENOBUFS"
    assert error_kind("recv", OSError(errno.ENETDOWN, "down")) == "recv OSError ENETDOWN"
    assert error_kind("recv", can.CanOperationError("x")) == "recv CanOperationError"


def test_a_frame_with_fields_of_the_wrong_type_is_a_receive_error(contract, tmp_path):
    """udp_multicast passes any msgpack map through can.Message: a float ID, say."""
    rec = Recorder(tmp_path / "run.log")
    server, client, _ = _rig(contract, recorder=rec)
    try:
        _tick(server, client)
        bad = can.Message(arbitration_id=0x101, data=bytes(12), is_fd=True)
        bad.arbitration_id = 257.0
        server.link.bus.queue.put(bad)
        _tick(server, client)
        rec.close()
        assert server.counts["rx_errors"] == 1
        assert server.link.kinds == {"recv malformed frame": 1}
        assert len(list(can.LogReader(str(tmp_path / "run.log")))) == \
            server.counts["tx_frames"] + 4
    finally:
        _close(server, client)


# --- freshness ---------------------------------------------------------------------------


def test_after_a_60_ms_stall_in_a_flood_the_newest_value_is_applied(contract):
    """63 junk frames a millisecond on one ID and on another input message's ID do not
    starve ECU_Control: after a 60 ms stall its newest frame is the one applied, and
    the older ones are counted superseded or over budget."""
    server, client, _ = _rig(contract)
    try:
        for _ in range(20):
            _tick(server, client, ThrottleDemand=10.0)
        junk = can.Message(arbitration_id=0x7F0, data=bytes(8), is_fd=True,
                           is_extended_id=False)
        t0 = server.ticks
        for ms in range(60):                     # the server stalls; the bus does not
            for _ in range(40):
                client.bus.send(junk)
            for _ in range(23):
                client.send("TCU_Valves", corrupt_crc=True, LineValveCurrent=0.0)
            client.send("ECU_Control", ThrottleDemand=20.0 + ms)
        server.tick(t0 * 1e-3 + 0.06)
        assert server.plant.u[S.INPUT_INDEX["throttle"]] == pytest.approx(0.79, abs=1e-12)
        s = server.summary()["messages"]["ECU_Control"]
        assert s["over_budget"] == 60 - 16 and s["superseded"] == 15
        assert server.counts["rx_dropped"] == sum(
            m["superseded"] + m["over_budget"] for m in server.summary()["messages"].values())
        assert _sup(server, "TCU_Valves").e2e_invalid          # the junk on its ID
        assert not _sup(server, "ECU_Control").e2e_invalid
        assert server.counts["e2e_wrong_sequence"] == 0        # skipped frames are not a jump
        assert server.counts["unknown_id"] == 2400
    finally:
        _close(server, client)


def test_only_the_newest_frame_of_a_tick_is_applied_and_e2e_sees_each_in_order(contract):
    server, client, _ = _rig(contract)
    try:
        for _ in range(5):
            _tick(server, client)
        for v in (41.0, 42.0, 43.0):
            client.send("ECU_Control", ThrottleDemand=v)
        _tick(server, client, ecu=False)
        assert server.plant.u[S.INPUT_INDEX["throttle"]] == pytest.approx(0.43, abs=1e-12)
        assert server.counts["e2e_errors"] == 0
        assert server.summary()["messages"]["ECU_Control"]["superseded"] == 2
        # the newest frame fails its CRC: the newest valid one before it is applied
        client.send("ECU_Control", ThrottleDemand=50.0)
        client.send("ECU_Control", ThrottleDemand=51.0, corrupt_crc=True)
        _tick(server, client, ecu=False)
        assert server.plant.u[S.INPUT_INDEX["throttle"]] == pytest.approx(0.50, abs=1e-12)
        assert server.counts["e2e_crc_error"] == 1
    finally:
        _close(server, client)


def test_a_backlog_bigger_than_the_drain_is_read_over_the_next_ticks(contract):
    server, client, _ = _rig(contract, config=ServerConfig(rx_per_tick=100))
    try:
        _tick(server, client)
        for v in range(250):
            client.send("ECU_Control", ThrottleDemand=v / 10)
        server.tick(server.ticks * 1e-3)
        assert server.counts["rx_overflow"] == 1
        assert server.plant.u[S.INPUT_INDEX["throttle"]] == pytest.approx(0.099, abs=1e-12)
        server.tick(server.ticks * 1e-3)
        server.tick(server.ticks * 1e-3)
        assert server.plant.u[S.INPUT_INDEX["throttle"]] == pytest.approx(0.249, abs=1e-12)
        assert server.counts["e2e_errors"] == 0
    finally:
        _close(server, client)


# --- the log is the bus ------------------------------------------------------------------


def test_the_log_holds_every_frame_with_its_direction_and_no_echo(contract, tmp_path):
    """Dropped (superseded, rejected) frames and another node's frames with the plant's
    IDs are in the log as received, the plant's frames as sent, echoes of the plant's
    own frames (receive_own_messages) are not logged twice."""
    path = tmp_path / "run.log"
    rec = Recorder(path, channel="vcan0")
    server, client, _ = _rig(contract, recorder=rec, receive_own_messages=True)
    try:
        for _ in range(5):
            _tick(server, client)
        client.send("ECU_Control", ThrottleDemand=1.0)           # superseded
        client.send("TCU_Valves", LineValveCurrent=5.0, corrupt_crc=True)
        impostor = contract.codec.by_name["PLANT_Fast"].frame(bytes(24))
        client.bus.send(impostor)
        _tick(server, client)
        for _ in range(5):
            _tick(server, client)
        rec.close()
        frames = list(can.LogReader(str(path)))
        rx = [m for m in frames if m.is_rx]
        tx = [m for m in frames if not m.is_rx]
        c = server.counts
        assert len(tx) == c["tx_frames"] >= 11
        assert len(rx) == 11 * 2 + 2 + 1
        assert c["own_echo"] == c["tx_frames"] - 1      # the last tick's echo is still queued
        assert c["own_id"] == 1
        assert sum(1 for m in rx if m.arbitration_id == 0x180) == 1
        assert {m.channel for m in frames} == {"vcan0"}
        assert server.summary()["messages"]["ECU_Control"]["superseded"] == 1
    finally:
        _close(server, client)


def test_a_channel_string_cannot_forge_log_lines(contract, tmp_path):
    """The sender's channel string (udp_multicast passes it verbatim) never reaches the
    log: a newline in it would forge a candump line, a space stops can.LogReader."""
    path = tmp_path / "run.log"
    rec = Recorder(path, channel="vcan0")
    server, client, _ = _rig(contract, recorder=rec)
    try:
        _tick(server, client)
        forged = client.frame("ECU_Control", ThrottleDemand=12.0)
        server.link.bus.queue.put(forged)
        forged.channel = "x\n(0.000000) vcan0 7FF#DEADBEEF\n(0.0) bad chan"
        _tick(server, client, ecu=False)
        rec.close()
        text = path.read_text()
        frames = list(can.LogReader(str(path)))
        assert len(text.splitlines()) == len(frames) == server.counts["tx_frames"] + 4
        assert "DEADBEEF" not in text and {m.channel for m in frames} == {"vcan0"}
        assert forged.channel.startswith("x\n")        # the frame itself is left alone
    finally:
        _close(server, client)


@pytest.mark.parametrize("channel", ["x\ny", "two words", "", "tab\t"])
def test_the_recorder_writes_an_unsafe_frame_channel_as_its_own(tmp_path, channel):
    path = tmp_path / "run.log"
    with Recorder(path, channel="vcan0") as rec:
        msg = can.Message(arbitration_id=0x100, data=bytes(8), channel=channel)
        rec.log(msg)
        assert msg.channel == channel
    assert [m.channel for m in can.LogReader(str(path))] == ["vcan0"]
    assert rec.channels_replaced == 1


# --- a failing log -----------------------------------------------------------------------


def test_a_removed_log_file_stops_recording_and_the_plant_runs_on(contract, tmp_path, caplog):
    path = tmp_path / "run.log"
    rec = Recorder(path)
    server, client, _ = _rig(contract, recorder=rec)
    try:
        for _ in range(10):
            _tick(server, client)
        path.unlink()
        with caplog.at_level(logging.ERROR, logger="hil.recorder"):
            rec.maybe_flush(1e9)
            for _ in range(200):
                _tick(server, client)
        assert rec.failed and "removed" in rec.error
        assert [r.levelname for r in caplog.records] == ["ERROR"]
        assert client.last("PLANT_Status")["LogFailed"] == 1
        s = server.summary()
        assert s["log"]["frames_lost"] > 0 and s["log"]["error"] == rec.error
        assert server.ticks == 210
        rec.close()
    finally:
        _close(server, client)
