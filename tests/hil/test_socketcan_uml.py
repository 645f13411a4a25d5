"""Real SocketCAN on vcan0 (CAN FD): python-can, candump, can.LogReader, log2asc.

Where the host can create vcan0 itself (vcan module, root) and has can-utils, the
round trip runs directly. Otherwise (as on the project's machines, which have no vcan
module) it runs inside User-Mode Linux through ``tools/uml_vcan.sh``, whose first
``prepare`` downloads Debian sid's UML, libc6, busybox-static and, if the host lacks
them, can-utils into ``$AMT_UML_CACHE`` (default ``~/.cache/amt-hil-uml``, ~10 s,
~40 MB download, 23 MB kept).

The test is skipped only when neither works here (no network for the first download,
no apt-get, a UML that does not boot on this CPU); ``AMT_REQUIRE_SOCKETCAN=1`` turns
that skip into a failure. It does not use numba, so it is skipped in the suite's
``NUMBA_DISABLE_JIT=1`` pass.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TOOL = ROOT / "tools" / "uml_vcan.sh"
SCRIPT = ROOT / "tests" / "hil" / "socketcan_roundtrip.py"
CAN_UTILS = ("candump", "cansend", "log2asc")
RUN_TIMEOUT = int(os.environ.get("AMT_UML_TIMEOUT", "300")) + 60

pytestmark = pytest.mark.skipif(
    os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0"),
    reason="runs once, in the JIT pass",
)

Runner = Callable[[list[str]], subprocess.CompletedProcess]


def _unavailable(reason: str) -> None:
    if os.environ.get("AMT_REQUIRE_SOCKETCAN") == "1":
        pytest.fail(f"SocketCAN required (AMT_REQUIRE_SOCKETCAN=1) but unavailable: {reason}")
    pytest.skip(reason)


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True)


def _direct_vcan0() -> bool | None:
    """Set up vcan0 (FD mtu) on this host. None: not possible; else whether we created it."""
    if not sys.platform.startswith("linux") or shutil.which("ip") is None:
        return None
    if any(shutil.which(t) is None for t in CAN_UTILS):
        return None
    created = False
    if _ip("link", "show", "vcan0").returncode != 0:
        if _ip("link", "add", "dev", "vcan0", "type", "vcan").returncode != 0:
            return None
        created = True
    mtu = Path("/sys/class/net/vcan0/mtu")
    if mtu.read_text().strip() != "72":
        _ip("link", "set", "vcan0", "down")
        _ip("link", "set", "vcan0", "mtu", "72")
    _ip("link", "set", "vcan0", "up")
    if mtu.read_text().strip() != "72":
        if created:
            _ip("link", "del", "vcan0")
        return None
    return created


@pytest.fixture(scope="session")
def vcan_run() -> Runner:
    """Run a command where vcan0 exists: directly on this host, or inside UML."""
    created = _direct_vcan0()
    if created is not None:
        def run_direct(argv: list[str]) -> subprocess.CompletedProcess:
            return subprocess.run(argv, cwd=ROOT, capture_output=True, text=True,
                                  timeout=RUN_TIMEOUT)
        yield run_direct
        if created:
            _ip("link", "del", "vcan0")
        return

    if not sys.platform.startswith("linux"):
        _unavailable("SocketCAN needs Linux")
    try:
        prep = subprocess.run(["bash", str(TOOL), "prepare"], cwd=ROOT, capture_output=True,
                              text=True, timeout=900)
    except subprocess.TimeoutExpired:
        _unavailable("tools/uml_vcan.sh prepare did not finish within 900 s")
    if prep.returncode != 0:
        msg = prep.stderr.strip().splitlines()
        why = next((ln for ln in reversed(msg) if "error:" in ln), msg[-1] if msg else "")
        _unavailable(f"no vcan module here and User-Mode Linux could not be prepared: {why}")

    def run_uml(argv: list[str]) -> subprocess.CompletedProcess:
        return subprocess.run(["bash", str(TOOL), "run", "--", *argv], cwd=ROOT, capture_output=True,
                              text=True, timeout=RUN_TIMEOUT)
    yield run_uml


def test_socketcan_roundtrip_classic_and_fd(vcan_run: Runner) -> None:
    proc = vcan_run([sys.executable, str(SCRIPT)])
    out = f"--- stdout ---\n{proc.stdout}\n--- stderr ---\n{proc.stderr}"
    assert proc.returncode == 0, out
    values = dict(ln.split("=", 1) for ln in proc.stdout.splitlines() if "=" in ln)
    expected = {"classic_sent": "100", "fd_sent": "100", "received": "200",
                "logged": "200", "logged_fd": "100", "asc_frames": "200", "asc_fd_frames": "100"}
    assert {k: values.get(k) for k in expected} == expected, out
    assert proc.stdout.splitlines()[-1] == "ROUNDTRIP OK", out


SERVER_SCRIPT = ROOT / "tests" / "hil" / "socketcan_server_check.py"


def test_server_on_real_socketcan_with_candump(vcan_run: Runner) -> None:
    """`amt-hil serve --interface socketcan --channel vcan0` answers an external client;
    candump records the plant's FD frames; the server's own candump-format log converts
    with can-utils' log2asc and decodes with `cantools decode` against the DBC."""
    proc = vcan_run([sys.executable, str(SERVER_SCRIPT)])
    out = f"--- stdout ---\n{proc.stdout}\n--- stderr ---\n{proc.stderr}"
    assert proc.returncode == 0, out
    v = {k: int(x) for k, x in (ln.split("=", 1) for ln in proc.stdout.splitlines()
                                if "=" in ln)}
    assert v["server_rc"] == 0 and v["log2asc_rc"] == 0, out
    assert v["server_rx"] > 100, out
    assert v["candump_plant_fast"] > 100 and v["decoded_plant_fast"] > 100, out
    assert v["server_log_frames"] >= v["server_tx"], out
    assert proc.stdout.splitlines()[-1] == "SERVER OK", out


IFDOWN_SCRIPT = ROOT / "tests" / "hil" / "socketcan_ifdown_check.py"


def test_server_survives_vcan0_going_down_and_away(vcan_run: Runner) -> None:
    """vcan0 set down and up, then deleted and created again under a running
    `amt-hil serve`: the errors are counted by kind, the bus is reopened, the plant
    serves and hears the client again, and SIGTERM ends it with exit 0."""
    proc = vcan_run([sys.executable, str(IFDOWN_SCRIPT)])
    out = f"--- stdout ---\n{proc.stdout}\n--- stderr ---\n{proc.stderr}"
    assert proc.returncode == 0, out
    v = dict(ln.split("=", 1) for ln in proc.stdout.splitlines() if "=" in ln)
    assert v["server_rc"] == "0" and v["tracebacks"] == "0", out
    assert int(v["reopens"]) >= 1 and int(v["bus_errors"]) > 0, out
    kinds = json.loads(v["kinds"])
    assert any("ENETDOWN" in k for k in kinds) and any(k.startswith("send") for k in kinds), out
    assert int(v["plant_fast_after_readd"]) > 20, out       # UML: ~1 ms a frame
    assert int(v["ecu_frames_heard_after_readd"]) > 20, out
    assert proc.stdout.splitlines()[-1] == "IFDOWN OK", out
