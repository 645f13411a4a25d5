"""Run inside a host with vcan0 (or UML): `amt-hil serve` on real SocketCAN while
vcan0 is set down and up again, then deleted and created again. The server must
count the errors, reopen its bus and serve again afterwards, and exit 0 on SIGTERM. Prints
key=value lines; the last line is IFDOWN OK. Used by tests/hil/test_socketcan_uml.py."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import can

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from hil.mapping import load_contract  # noqa: E402
from hil.node import ContractClient  # noqa: E402


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True)


class Client:
    """The test's ECU/TCU stand-in; reopens its own bus when vcan0 came back."""

    def __init__(self) -> None:
        self.contract = load_contract()
        self.client: ContractClient | None = None
        self.fast_after: float | None = None      # count PLANT_Fast from this time on
        self.fast = 0
        self.open()

    def open(self) -> None:
        if self.client is not None:
            self.client.bus.shutdown()
        self.client = ContractClient(can.Bus(interface="socketcan", channel="vcan0", fd=True),
                                     self.contract)

    def step(self) -> None:
        try:
            self.client.send("TCU_Valves", LineValveCurrent=1000.0, ClutchPositionDemand=100.0)
            self.client.send("ECU_Control", ThrottleDemand=50.0)
        except (can.CanError, OSError):
            pass
        try:
            before = len(self.client.received.get("PLANT_Fast", []))
            self.client.drain()
            if self.fast_after is not None and time.monotonic() >= self.fast_after:
                self.fast += len(self.client.received.get("PLANT_Fast", [])) - before
        except (can.CanError, OSError):
            pass

    def run_for(self, seconds: float) -> None:
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            self.step()
            time.sleep(0.002)


def main() -> int:
    tmp = Path(tempfile.mkdtemp(prefix="amt-ifdown-"))
    srv_log, summary = tmp / "server.log", tmp / "summary.json"
    server = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "serve", "--interface", "socketcan", "--channel",
         "vcan0", "--gear", "2", "--speed", "40", "--log", str(srv_log),
         "--summary-json", str(summary)], cwd=ROOT, stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE, text=True)
    c = Client()
    deadline = time.monotonic() + 120
    while "PLANT_Fast" not in c.client.received and time.monotonic() < deadline:
        c.step()
        time.sleep(0.005)
    c.run_for(1.0)
    ip("link", "set", "vcan0", "down")           # the interface goes down ...
    c.run_for(1.0)
    ip("link", "set", "vcan0", "up")             # ... and comes back
    c.run_for(1.5)
    ip("link", "del", "vcan0")                   # the interface is gone ...
    c.run_for(1.0)
    ip("link", "add", "dev", "vcan0", "type", "vcan")
    ip("link", "set", "vcan0", "mtu", "72", "up")
    c.open()                                     # (the client's socket went with it)
    c.fast_after = time.monotonic() + 1.5        # the server's next reopen attempt
    t_heard = time.time() + 1.5
    c.run_for(4.0)
    server.send_signal(signal.SIGTERM)
    rc = server.wait(timeout=60)
    err = server.stderr.read()
    c.client.bus.shutdown()
    s = json.loads(summary.read_text())
    logged = list(can.LogReader(str(srv_log)))
    print(f"server_rc={rc}")
    print(f"bus_errors={s['counts'].get('bus_errors', 0)}")
    print(f"reopens={s['bus']['reopens']}")
    print(f"plant_fast_after_readd={c.fast}")
    heard = sum(1 for m in logged if m.is_rx and m.arbitration_id == 0x101
                and m.timestamp > t_heard)
    print(f"ecu_frames_heard_after_readd={heard}")
    print(f"server_log_frames={len(logged)}")
    print(f"tracebacks={err.count('Traceback')}")
    print("kinds=" + json.dumps(s["bus"]["errors"]))
    ok = (rc == 0 and s["bus"]["reopens"] >= 1 and c.fast > 20 and heard > 20
          and "Traceback" not in err)
    print("IFDOWN OK" if ok else "IFDOWN FAILED\n" + err[-3000:])
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
