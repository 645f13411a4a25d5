"""``amt-hil vcan-setup`` against a fake ``ip`` on PATH (no vcan needed on this machine).

The fake records every call's arguments, keeps the interfaces it "created" as files
in a state folder, and fails like iproute2 does: ``Device "X" does not exist.`` for
``show`` of a missing interface, ``RTNETLINK answers: ...`` when ``add`` fails.
"""

from __future__ import annotations

import os
import time

import pytest

from hil.cli import main
from hil.commands import vcan_setup

FAKE_IP = r"""#!/bin/sh
printf '%s\n' "$*" >> "$FAKE_IP_LOG"
if [ -n "$FAKE_IP_HANG" ]; then exec sleep 30; fi
case "$1 $2" in
  "link show")
    if [ -e "$FAKE_IP_STATE/$4" ]; then echo "7: $4: <NOARP,UP> mtu 72 state UNKNOWN"; exit 0; fi
    echo "Device \"$4\" does not exist." >&2; exit 1 ;;
  "link add")
    if [ -n "$FAKE_IP_ADD_ERROR" ]; then echo "$FAKE_IP_ADD_ERROR" >&2; exit 2; fi
    if [ -e "$FAKE_IP_STATE/$4" ]; then echo "RTNETLINK answers: File exists" >&2; exit 2; fi
    : > "$FAKE_IP_STATE/$4"; exit 0 ;;
  "link set")
    if [ -e "$FAKE_IP_STATE/$3" ]; then exit 0; fi
    echo "Cannot find device \"$3\"" >&2; exit 1 ;;
esac
echo "fake ip: unexpected arguments: $*" >&2
exit 255
"""

MANUAL_FD = ("set up vcan0 by hand:\n"
             "  sudo modprobe vcan\n"
             "  sudo ip link add dev vcan0 type vcan\n"
             "  sudo ip link set vcan0 mtu 72 up\n")


@pytest.fixture
def fake_ip(tmp_path, monkeypatch):
    bin_dir = tmp_path / "bin"
    state = tmp_path / "state"
    bin_dir.mkdir()
    state.mkdir()
    script = bin_dir / "ip"
    script.write_text(FAKE_IP, encoding="utf-8")
    script.chmod(0o755)
    log = tmp_path / "ip.log"
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '/usr/bin:/bin')}")
    monkeypatch.setenv("FAKE_IP_LOG", str(log))
    monkeypatch.setenv("FAKE_IP_STATE", str(state))
    monkeypatch.delenv("FAKE_IP_ADD_ERROR", raising=False)
    monkeypatch.delenv("FAKE_IP_HANG", raising=False)

    def calls():
        return log.read_text(encoding="utf-8").splitlines() if log.exists() else []

    return calls


def _as_root(monkeypatch, euid=0):
    monkeypatch.setattr(vcan_setup.os, "geteuid", lambda: euid)


def test_not_root_prints_the_commands_and_changes_nothing(fake_ip, monkeypatch, capsys):
    _as_root(monkeypatch, 1000)
    assert main(["vcan-setup", "--fd"]) == 1
    cap = capsys.readouterr()
    assert cap.out == MANUAL_FD
    assert cap.err == "amt-hil vcan-setup: cannot set up vcan0: not running as root " \
        "(effective uid 1000)\n"
    assert fake_ip() == []


def test_root_creates_and_raises_an_fd_interface_idempotently(fake_ip, monkeypatch, capsys):
    _as_root(monkeypatch)
    assert main(["vcan-setup", "--fd"]) == 0
    assert capsys.readouterr().out == "vcan0: created and raised with mtu 72 (CAN FD)\n"
    assert fake_ip() == ["link show dev vcan0", "link add dev vcan0 type vcan",
                         "link set vcan0 mtu 72 up"]
    # second run: the interface exists, it is only raised again
    assert main(["vcan-setup", "--fd"]) == 0
    assert capsys.readouterr().out == "vcan0: already existed, raised with mtu 72 (CAN FD)\n"
    assert fake_ip()[3:] == ["link show dev vcan0", "link set vcan0 mtu 72 up"]


def test_root_classic_channel_name(fake_ip, monkeypatch, capsys):
    _as_root(monkeypatch)
    assert main(["vcan-setup", "vcan7"]) == 0
    assert capsys.readouterr().out == "vcan7: created and raised\n"
    assert fake_ip() == ["link show dev vcan7", "link add dev vcan7 type vcan",
                         "link set vcan7 up"]


def test_missing_module_shows_ip_stderr_and_the_commands(fake_ip, monkeypatch, capsys):
    _as_root(monkeypatch)
    monkeypatch.setenv("FAKE_IP_ADD_ERROR", "RTNETLINK answers: Operation not supported")
    assert main(["vcan-setup", "--fd"]) == 1
    cap = capsys.readouterr()
    assert cap.out == MANUAL_FD
    assert cap.err == ("amt-hil vcan-setup: cannot set up vcan0: `ip link add dev vcan0 type "
                       "vcan` failed (exit code 2): RTNETLINK answers: Operation not "
                       "supported -- the vcan kernel module is missing or not loaded\n")
    assert fake_ip() == ["link show dev vcan0", "link add dev vcan0 type vcan"]


def test_a_hanging_ip_is_killed_after_the_timeout(fake_ip, monkeypatch, capsys):
    """The fake sleeps 30 s; with a 0.3 s timeout the command returns in < 5 s."""
    _as_root(monkeypatch)
    monkeypatch.setenv("FAKE_IP_HANG", "1")
    monkeypatch.setattr(vcan_setup, "IP_TIMEOUT_S", 0.3)
    t0 = time.monotonic()
    assert main(["vcan-setup", "--fd"]) == 1
    assert time.monotonic() - t0 < 5.0
    cap = capsys.readouterr()
    assert cap.err == ("amt-hil vcan-setup: cannot set up vcan0: `ip link show dev vcan0` "
                       "timed out after 0.3 s and was killed\n")
    assert cap.out == MANUAL_FD


def test_without_ip_on_path(tmp_path, monkeypatch, capsys):
    _as_root(monkeypatch)
    monkeypatch.setenv("PATH", str(tmp_path))
    assert main(["vcan-setup"]) == 1
    cap = capsys.readouterr()
    assert cap.err == ("amt-hil vcan-setup: cannot set up vcan0: the ip command (iproute2) "
                       "is not on PATH\n")
    assert cap.out.splitlines()[-1] == "  sudo ip link set vcan0 up"


def test_bad_channel_name_is_a_parameter_error(capsys):
    assert main(["vcan-setup", "vcan0; reboot"]) == 2
    assert capsys.readouterr().err == (
        "amt-hil vcan-setup: error: command line: CHANNEL: 'vcan0; reboot' is not a network "
        "interface name (1-15 letters, digits, '_', '.', '-')\n")
