"""Fuzz a running `amt-hil serve` over udp_multicast: a million hostile datagrams.

The script runs itself in a private network namespace (tools/private_network.py),
starts the server in real time on udp_multicast with a candump log, and sends
``--datagrams`` datagrams from tools/udp_fuzz.py (random bytes, not msgpack, cut and
bit-flipped packs, msgpack that is not a frame or has wrongly typed fields, classic
frames with 12 bytes, forged channel strings, valid random frames) at ``--rate``
per second, with valid TCU_Valves/ECU_Control frames every millisecond besides. A
server that dies is counted as a crash and restarted. At the end: SIGTERM, then the
figures: crashes (expected 0), exit code, datagrams sent and handled by the server,
its error counts by kind, the log's frames (every line must parse) and the tick
timing under the fuzz.

    .venv/bin/python benchmarks/fuzz_serve.py [--datagrams 1000000] [--rate 20000]
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

import private_network  # noqa: E402

SCREEN = ("rx_frames", "bad_length", "unknown_id", "other_rejected", "not_for_plant",
          "own_id", "own_echo")


def _start(channel: str, port: int, tmp: Path, run: int) -> tuple[subprocess.Popen, Path, Path]:
    log, summary = tmp / f"fuzz{run}.log", tmp / f"summary{run}.json"
    env = {**os.environ, "CAN_CONFIG": json.dumps({"port": port})}
    # stderr to a file: a pipe nobody reads would fill and block the server's logging
    stderr = open(tmp / f"stderr{run}.txt", "w+")  # noqa: SIM115 (closed with the dir)
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "serve", "--interface", "udp_multicast",
         "--channel", channel, "--gear", "2", "--speed", "40", "--log", str(log),
         "--log-channel", "vcan0", "--summary-json", str(summary)],
        cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=stderr, text=True)
    proc.stderr_file = stderr
    return proc, log, summary


def _stderr(proc: subprocess.Popen) -> str:
    proc.stderr_file.seek(0)
    return proc.stderr_file.read()


def _wait_up(channel: str, port: int, proc: subprocess.Popen) -> None:
    import can
    bus = can.Bus(interface="udp_multicast", channel=channel, fd=True, port=port)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                raise SystemExit(f"server did not start: {_stderr(proc)}")
            try:
                m = bus.recv(timeout=0.05)
            except can.CanError:
                continue
            if m is not None and m.arbitration_id == 0x180:
                return
        raise SystemExit("server did not send PLANT_Fast within 120 s")
    finally:
        bus.shutdown()


def main() -> None:
    private_network.reexec_inside()   # udp_multicast stays on this machine
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datagrams", type=int, default=1_000_000)
    ap.add_argument("--rate", type=float, default=20000.0, help="fuzz datagrams per second")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()

    from can.interfaces.udp_multicast.utils import pack_message

    import udp_fuzz
    from hil.mapping import load_contract
    from hil.node import ContractClient

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        port = s.getsockname()[1]
    channel = "239.74.200.1"
    contract = load_contract()
    client = ContractClient(None, contract)          # frames only; sent raw below
    send = udp_fuzz.sender(channel, port)
    rng = random.Random(args.seed)
    kinds: dict[str, int] = {}
    crashes: list[str] = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        run = 0
        proc, log, summary = _start(channel, port, tmp, run)
        _wait_up(channel, port, proc)
        per_ms = args.rate / 1000.0
        t0 = time.perf_counter()
        sent = 0
        k = 0
        owed = 0.0
        next_check = t0 + 1.0
        while sent < args.datagrams:
            due = t0 + k * 1e-3
            while (now := time.perf_counter()) < due:
                time.sleep(0.0002)
            send(pack_message(client.frame("TCU_Valves", LineValveCurrent=1000.0,
                                           ClutchPositionDemand=100.0)))
            send(pack_message(client.frame("ECU_Control", ThrottleDemand=50.0)))
            owed += per_ms
            while owed >= 1.0 and sent < args.datagrams:
                kind, data = udp_fuzz.datagram(rng)
                kinds[kind] = kinds.get(kind, 0) + 1
                send(data)
                sent += 1
                owed -= 1.0
            k += 1
            if now >= next_check:
                next_check = now + 1.0
                if proc.poll() is not None:         # a crash: count, keep its words, restart
                    crashes.append(f"exit {proc.returncode}: {_stderr(proc)[-2000:]}")
                    run += 1
                    proc, log, summary = _start(channel, port, tmp, run)
                    _wait_up(channel, port, proc)
        t_send = time.perf_counter() - t0
        for _ in range(300):                  # valid traffic only at the end: all recover
            send(pack_message(client.frame("TCU_Valves", LineValveCurrent=1000.0,
                                           ClutchPositionDemand=100.0)))
            send(pack_message(client.frame("ECU_Control", ThrottleDemand=50.0)))
            k += 1
            time.sleep(0.001)
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=120)
        err = _stderr(proc)
        send.close()
        s = json.loads(summary.read_text())
        import can
        lines = sum(1 for _ in log.open())
        frames = sum(1 for _ in can.LogReader(str(log)))
    c = s["counts"]
    handled = c.get("rx_errors", 0) + sum(c.get(x, 0) for x in SCREEN if x != "own_echo")
    valid = 2 * k
    print(f"fuzz datagrams sent        {sent} in {t_send:.1f} s ({sent / t_send:.0f}/s), "
          f"plus {valid} valid control frames")
    print("by kind                    " + ", ".join(f"{n} {kk}" for kk, n in sorted(kinds.items())))
    print(f"server crashes             {len(crashes)}")
    for c_ in crashes:
        print("  " + c_.replace("\n", "\n  "))
    print(f"exit code on SIGTERM       {proc.returncode}"
          + ("" if proc.returncode == 0 else f": {err[-1000:]}"))
    print(f"datagrams handled          {handled} of {sent + valid} sent (the rest lost in the "
          "kernel's receive buffer: UDP)")
    print(f"receive errors             {c.get('rx_errors', 0)}  by kind: {s['bus']['errors']}")
    print("frames screened            " + ", ".join(f"{x} {c.get(x, 0)}" for x in SCREEN))
    print(f"log                        {frames} frames read back by can.LogReader, {lines} "
          f"lines, frames_written {s['log']['frames_written']}, error {s['log']['error']}")
    print(f"server log lines           {len(err.splitlines())} on stderr (rate-limited), "
          f"tracebacks {err.count('Traceback')}")
    print(f"server ticks               {s['ticks']}, overruns {s['overruns']}, "
          f"tick compute p99 {s['tick_compute_us']['p99']:.0f} us, "
          f"lateness p99 {s['lateness_us']['p99']:.0f} us, max {s['lateness_us']['max']:.0f} us")
    print(f"ECU_Control at the end     timed out {s['messages']['ECU_Control']['timed_out']}, "
          f"superseded {s['messages']['ECU_Control']['superseded']}")
    ok = not crashes and proc.returncode == 0 and frames == lines and "Traceback" not in err
    print("result                     " + ("OK: no crash, complete log" if ok else "FAILED"))
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
