"""SocketCAN round trip on vcan0 (CAN FD mtu): python-can, candump, can.LogReader, log2asc.

Run where vcan0 exists (inside User-Mode Linux via ``tools/uml_vcan.sh run --``, or on a
host with the vcan module). Sends 100 classic frames and 100 CAN FD frames (64 bytes,
BRS) from one python-can bus, receives each on a second bus and compares it byte for
byte, logs the bus with ``candump -L`` and reads that log back with ``can.LogReader``,
then converts it with ``log2asc``. Prints one ``key=value`` line per result and a final
``ROUNDTRIP OK``; exits non-zero with a message on the first mismatch.

Not a pytest module (no ``test_`` prefix); ``tests/hil/test_socketcan_uml.py`` runs it.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import can

CHANNEL = os.environ.get("AMT_VCAN_CHANNEL", "vcan0")
N_CLASSIC = 100
N_FD = 100
PROBE_ID = 0x7FF          # candump readiness probe, filtered out of the checks
RECV_TIMEOUT = 5.0


def fail(msg: str) -> None:
    print(f"FAIL: {msg}", file=sys.stderr, flush=True)
    sys.exit(1)


def frames() -> list[can.Message]:
    rng = random.Random(20240601)
    out = []
    for i in range(N_CLASSIC):
        n = i % 9                                   # all classic lengths 0..8
        out.append(can.Message(arbitration_id=0x100 + i, is_extended_id=False, is_fd=False,
                               data=bytes(rng.randrange(256) for _ in range(n))))
    for i in range(N_FD):
        out.append(can.Message(arbitration_id=0x300 + i, is_extended_id=False, is_fd=True,
                               bitrate_switch=True,
                               data=bytes(rng.randrange(256) for _ in range(64))))
    return out


def same(a: can.Message, b: can.Message) -> str | None:
    """None if b carries exactly a's id, flags and data; else what differs."""
    for field in ("arbitration_id", "is_extended_id", "is_fd", "bitrate_switch",
                  "is_remote_frame", "is_error_frame", "error_state_indicator", "dlc"):
        if getattr(a, field) != getattr(b, field):
            return f"{field}: sent {getattr(a, field)!r}, got {getattr(b, field)!r}"
    if bytes(a.data) != bytes(b.data):
        return f"data: sent {bytes(a.data).hex()}, got {bytes(b.data).hex()}"
    return None


def wait_lines(path: Path, n: int, timeout: float) -> list[str]:
    deadline = time.monotonic() + timeout
    while True:
        lines = path.read_text().splitlines()
        if len(lines) >= n or time.monotonic() > deadline:
            return lines
        time.sleep(0.02)


def main() -> int:
    sent = frames()
    with tempfile.TemporaryDirectory(prefix="amt-socketcan-") as tmp:
        log = Path(tmp) / "candump.log"
        asc = Path(tmp) / "candump.asc"
        tx = can.Bus(interface="socketcan", channel=CHANNEL, fd=True)
        rx = can.Bus(interface="socketcan", channel=CHANNEL, fd=True)
        with tx, rx, open(log, "w") as logf:
            dump = subprocess.Popen(["candump", "-L", CHANNEL], stdout=logf,
                                    stderr=subprocess.PIPE, text=True)
            try:
                # candump is listening once a probe frame shows up in its log
                probe = can.Message(arbitration_id=PROBE_ID, is_extended_id=False, data=b"\x01")
                deadline = time.monotonic() + 10.0
                while not log.read_text():
                    if dump.poll() is not None:
                        fail(f"candump exited early ({dump.returncode}): {dump.stderr.read()}")
                    if time.monotonic() > deadline:
                        fail("candump did not log the probe frame within 10 s")
                    tx.send(probe)
                    time.sleep(0.05)
                n_probes = len(log.read_text().splitlines())
                while (m := rx.recv(timeout=0.2)) is not None:   # drain the probes
                    if m.arbitration_id != PROBE_ID:
                        fail(f"unexpected frame before the test: {m}")

                t0 = time.perf_counter()
                for i, msg in enumerate(sent):
                    tx.send(msg, timeout=1.0)
                    got = rx.recv(timeout=RECV_TIMEOUT)
                    if got is None:
                        fail(f"frame {i} (id 0x{msg.arbitration_id:03X}) not received within {RECV_TIMEOUT} s")
                    if (diff := same(msg, got)) is not None:
                        fail(f"frame {i} (id 0x{msg.arbitration_id:03X}) differs: {diff}")
                dt = time.perf_counter() - t0
                if (extra := rx.recv(timeout=0.2)) is not None:
                    fail(f"unexpected extra frame: {extra}")

                lines = wait_lines(log, n_probes + len(sent), timeout=10.0)
            finally:
                dump.send_signal(signal.SIGTERM)
                try:
                    dump.wait(timeout=5.0)
                except subprocess.TimeoutExpired:
                    dump.kill()
                    dump.wait()
        print(f"classic_sent={N_CLASSIC}", flush=True)
        print(f"fd_sent={N_FD}", flush=True)
        print(f"received={len(sent)}", flush=True)
        print(f"roundtrip_ms_per_frame={1000.0 * dt / len(sent):.3f}", flush=True)
        print(f"candump_lines={len(lines)}", flush=True)

        logged = [m for m in can.LogReader(str(log)) if m.arbitration_id != PROBE_ID]
        if len(logged) != len(sent):
            fail(f"candump log holds {len(logged)} test frames, expected {len(sent)}")
        for i, (a, b) in enumerate(zip(sent, logged)):
            if b.channel != CHANNEL:
                fail(f"log frame {i}: channel {b.channel!r}, expected {CHANNEL!r}")
            if (diff := same(a, b)) is not None:
                fail(f"log frame {i} (id 0x{a.arbitration_id:03X}) differs: {diff}")
        print(f"logged={len(logged)}", flush=True)
        print(f"logged_fd={sum(m.is_fd for m in logged)}", flush=True)

        conv = subprocess.run(["log2asc", "-I", str(log), "-O", str(asc), CHANNEL],
                              capture_output=True, text=True)
        if conv.returncode != 0:
            fail(f"log2asc exited {conv.returncode}: {conv.stderr.strip()}")
        asc_lines = asc.read_text().splitlines()
        # frame lines: "<time> CANFD <ch> Rx <id> ..." for FD, "<time> <ch> <id> Rx d <dlc> ..." classic
        n_asc_fd = sum(1 for ln in asc_lines if " CANFD " in ln)
        n_asc_frames = sum(1 for ln in asc_lines if " Rx " in ln)
        n_probes_asc = sum(1 for ln in asc_lines if " Rx " in ln and f" {PROBE_ID:x} ".upper() in ln.upper())
        print(f"asc_frames={n_asc_frames - n_probes_asc}", flush=True)
        print(f"asc_fd_frames={n_asc_fd}", flush=True)
        if n_asc_frames - n_probes_asc != len(sent) or n_asc_fd != N_FD:
            print("\n".join(asc_lines[:12]), file=sys.stderr)
            fail(f"log2asc output has {n_asc_frames - n_probes_asc} test frames ({n_asc_fd} CANFD), "
                 f"expected {len(sent)} ({N_FD})")
    print("ROUNDTRIP OK", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
