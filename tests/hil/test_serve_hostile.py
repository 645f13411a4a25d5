"""`amt-hil serve` as its own process against what can kill a server: malformed
udp_multicast datagrams (and a few thousand fuzzed ones), a forged channel string,
and a log that runs out of space. It keeps running, counts, and on SIGTERM exits
with a complete log (0), or with the log stopped and the summary written (1)."""

from __future__ import annotations

import json
import os
import random
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import msgpack
import pytest
from can.interfaces.udp_multicast.utils import pack_message

import udp_fuzz
from hil.mapping import load_contract
from hil.node import ContractClient

ROOT = Path(__file__).resolve().parents[2]
WALL = pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1",
                          reason="wall-clock test: runs once, in the JIT pass")
OWN_IDS = (0x180, 0x280, 0x281, 0x400)


def _serve(args, env, tmp_path, **kw):
    return subprocess.Popen([sys.executable, "-m", "hil.cli", "serve", *args,
                             "--summary-json", str(tmp_path / "summary.json")],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, **kw)


def _drain(client):
    """The client hears the fuzz too: python-can raises on each bad datagram."""
    while True:
        try:
            client.drain()
            return
        except can.CanError:
            pass


def _wait_for_plant(client, proc, timeout=60.0):
    deadline = time.monotonic() + timeout
    while "PLANT_Fast" not in client.received:
        assert time.monotonic() < deadline, "no PLANT_Fast frame within 60 s"
        assert proc.poll() is None, proc.stderr.read()
        client.drain()
        time.sleep(0.01)


@WALL
@pytest.mark.private_network
def test_malformed_and_fuzzed_datagrams_do_not_kill_the_server(tmp_path, udp_group):
    log = tmp_path / "run.log"
    proc = _serve(["--interface", "udp_multicast", "--channel", udp_group.channel,
                   "--gear", "2", "--speed", "40", "--log", str(log),
                   "--log-channel", "vcan0"], udp_group.env, tmp_path)
    contract = load_contract()
    bus = can.Bus(interface="udp_multicast", channel=udp_group.channel, fd=True,
                  port=udp_group.port)
    client = ContractClient(bus, contract)
    send = udp_fuzz.sender(udp_group.channel, udp_group.port)
    rng = random.Random(9)
    n_bad = 0
    try:
        _wait_for_plant(client, proc)
        classic12 = {"timestamp": 0.0, "arbitration_id": 0x101, "is_extended_id": False,
                     "is_remote_frame": False, "is_error_frame": False, "channel": None,
                     "dlc": 12, "data": bytes(12), "is_fd": False, "bitrate_switch": False,
                     "error_state_indicator": False}
        forged = client.frame("ECU_Control", ThrottleDemand=33.0)
        forged.channel = "x\n(0.000000) vcan0 7FF#DEADBEEF"
        for k in range(3000):
            if k % 3 == 0:
                client.send("TCU_Valves", LineValveCurrent=1000.0, ClutchPositionDemand=100.0)
                client.send("ECU_Control", ThrottleDemand=60.0)
            if k < 30:                            # the named cases, then the fuzz
                data = (b"not msgpack at all", msgpack.packb(classic12, use_bin_type=True),
                        os.urandom(64))[k % 3]
                n_bad += 1
            elif k == 30:
                data = pack_message(forged)
            else:
                kind, data = udp_fuzz.datagram(rng)
                n_bad += kind != "valid frame"
            send(data)
            if k % 3 == 2:
                _drain(client)
                time.sleep(0.001)
            assert proc.poll() is None, proc.stderr.read()
        t_end = time.monotonic() + 0.3
        assert proc.poll() is None, proc.stderr.read()
        stopping = False
        while proc.poll() is None:                # valid traffic only: all recover; it
            client.send("TCU_Valves", LineValveCurrent=1000.0,    # goes on until the
                        ClutchPositionDemand=100.0)               # server has stopped
            client.send("ECU_Control", ThrottleDemand=60.0)
            _drain(client)
            time.sleep(0.001)
            if not stopping and time.monotonic() > t_end:
                proc.send_signal(signal.SIGTERM)
                stopping = True
            assert time.monotonic() < t_end + 30, "the server did not stop on SIGTERM"
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        bus.shutdown()
        send.close()
    assert proc.returncode == 0, err
    s = json.loads((tmp_path / "summary.json").read_text())
    c = s["counts"]
    assert c["rx_errors"] >= n_bad // 3, (c, n_bad)     # lossy UDP, but most arrive
    assert s["bus"]["errors"]["recv CanOperationError"] > 0
    assert not s["messages"]["ECU_Control"]["timed_out"]
    # the log is complete, every line one frame, on the log channel, nothing forged
    text = log.read_text()
    frames = list(can.LogReader(str(log)))
    assert len(frames) == len(text.splitlines()) == s["log"]["frames_written"]
    assert {line.split()[1] for line in text.splitlines()} == {"vcan0"}
    assert {m.channel for m in frames if not m.is_error_frame} == {"vcan0"}
    assert "DEADBEEF" not in text
    sent = [m for m in frames if not m.is_rx]
    assert len(sent) == c["tx_frames"]
    assert all(m.arbitration_id in OWN_IDS for m in sent)
    assert "Traceback" not in err


def _limit_file_size(limit):
    def preexec():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return preexec


def test_a_full_disk_stops_the_log_not_the_plant(tmp_path):
    """RLIMIT_FSIZE in the server process: its log's writes fail with EFBIG (SIGXFSZ
    is ignored) after ~40 kB; the plant runs to the end, the summary is written, the
    status frame says so, the exit code is 1."""
    from plant.plant import OperatingPoint, Plant
    plant = Plant()       # the kernels compiled and cached here: the child only reads
    plant.initialize(OperatingPoint(gear=1, vehicle_speed=1.0))
    plant.step(1)
    log = tmp_path / "run.log"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = _serve(["--interface", "virtual", "--channel", "full-disk", "--lockstep",
                   "--duration", "1", "--log", str(log)], env, tmp_path,
                  preexec_fn=_limit_file_size(40_000))
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 1, err
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["ticks"] == 1000
    assert s["log"]["frames_lost"] > 0 and "File too large" in s["log"]["error"]
    assert err.count("ERROR hil.recorder: recording stopped after") == 1
    assert "the log is incomplete" in err and "Traceback" not in err
    assert log.stat().st_size <= 40_000
    json.loads(out)                       # the summary on stdout too


def _tiny_filesystem_prefix(mountpoint: Path) -> list[str] | None:
    """argv prefix running a command with a 32 KiB tmpfs on mountpoint (its own mount
    namespace: unshare -m as root, -rm as a user), or None where that cannot be made."""
    script = f'mount -t tmpfs -o size=32k tmpfs "{mountpoint}" && exec "$@"'
    for flavour in (["unshare", "-m"], ["unshare", "-rm"]):
        probe = subprocess.run([*flavour, "--", "sh", "-c", script, "sh", "true"],
                               capture_output=True)
        if probe.returncode == 0:
            return [*flavour, "--", "sh", "-c", script, "sh"]
    return None


def test_a_full_tiny_filesystem_stops_the_log_not_the_plant(tmp_path):
    """A real 'No space left on device' (ENOSPC): the log on a 32 KiB tmpfs."""
    disk = tmp_path / "disk"
    disk.mkdir()
    prefix = _tiny_filesystem_prefix(disk)
    if prefix is None:
        pytest.skip("no mount namespace for a tiny tmpfs here")
    proc = subprocess.run([*prefix, sys.executable, "-m", "hil.cli", "serve", "--interface",
                           "virtual", "--channel", "tiny-fs", "--lockstep", "--duration", "1",
                           "--log", str(disk / "run.asc"), "--summary-json",
                           str(tmp_path / "summary.json")],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["ticks"] == 1000
    assert "No space left on device" in s["log"]["error"] and s["log"]["frames_lost"] > 0
    assert "Traceback" not in proc.stderr


def _lockstep_log(tmp_path, name, *extra):
    log = tmp_path / name
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "serve", "--interface", "virtual",
                           "--lockstep", "--duration", "0.2", "--log", str(log), *extra],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return log


@pytest.mark.skipif(shutil.which("log2asc") is None, reason="can-utils not installed")
def test_log2asc_finds_the_frames_on_the_log_channel(tmp_path):
    log = _lockstep_log(tmp_path, "run.log", "--channel", "rig-239", "--log-channel", "vcan0")
    asc = tmp_path / "run.asc"
    subprocess.run(["log2asc", "-I", str(log), "-O", str(asc), "vcan0"], check=True,
                   capture_output=True, timeout=60)
    frames = list(can.LogReader(str(log)))
    converted = list(can.ASCReader(str(asc)))
    assert len(frames) > 200 and len(converted) == len(frames)
    assert {m.channel for m in converted} == {0}
    assert all(not m.is_rx for m in frames)          # nobody else on the bus: all sent


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_asc_and_blf_channel_numbers_follow_the_log_channel(tmp_path, suffix):
    log = _lockstep_log(tmp_path, "run" + suffix, "--channel", "239.74.1.9",
                        "--log-channel", "can1")
    assert {m.channel for m in can.LogReader(str(log))} == {1}
    default = _lockstep_log(tmp_path, "default" + suffix, "--channel", "239.74.1.9")
    assert {m.channel for m in can.LogReader(str(default))} == {0}   # can0, not 10


@pytest.mark.parametrize("args, expected", [
    ((None, "vcan0"), "vcan0"), ((None, "239.74.1.9"), "can0"), ((None, None), "can0"),
    (("vcan3", "239.74.1.9"), "vcan3"), ((None, "PCAN_USBBUS1"), "PCAN_USBBUS1")])
def test_the_default_log_channel(args, expected):
    from types import SimpleNamespace

    from hil.commands.serve import log_channel
    assert log_channel(SimpleNamespace(log_channel=args[0], channel=args[1])) == expected


@pytest.mark.parametrize("bad", ["two words", "a\nb", "", "x" * 65])
def test_a_log_channel_that_is_not_a_name_is_a_usage_error(bad):
    from types import SimpleNamespace

    from hil.commands.serve import log_channel
    from hil.errors import UsageError
    with pytest.raises(UsageError, match="--log-channel"):
        log_channel(SimpleNamespace(log_channel=bad, channel=None))
