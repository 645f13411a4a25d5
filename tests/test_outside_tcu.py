"""examples/outside_tcu.py, the outside TCU written from the contract alone, against
`amt-hil serve` in its own process on udp_multicast: it engages 1st from neutral and
shifts 1->2 over the bus, and the server counts no E2E error and no timeout."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "outside_tcu.py"
PROJECT = {"plant", "hil", "ecu_tcu"}


def test_the_example_uses_python_can_and_cantools_only():
    tree = ast.parse(EXAMPLE.read_text())
    roots = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
             for a in n.names}
    roots |= {n.module.split(".")[0] for n in ast.walk(tree)
              if isinstance(n, ast.ImportFrom) and n.module}
    third_party = roots - set(sys.stdlib_module_names) - {"__future__"}
    assert third_party == {"can", "cantools"}, third_party
    assert not roots & PROJECT


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1",
                    reason="wall-clock test: runs once, in the JIT pass")
@pytest.mark.private_network
def test_outside_tcu_shifts_against_the_server_process(tmp_path, udp_group):
    summary = tmp_path / "summary.json"
    report = tmp_path / "report.json"
    bus = ["--interface", "udp_multicast", "--channel", udp_group.channel]
    server = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "serve", *bus, "--gear", "0", "--speed", "30",
         "--duration", "8", "--summary-json", str(summary)],
        cwd=ROOT, env=udp_group.env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        text=True)
    # the example runs from its own directory: nothing of the project on its path
    tcu = subprocess.Popen(
        [sys.executable, str(EXAMPLE), *bus, "--hold", "60", "--json", str(report)],
        cwd=EXAMPLE.parent, env={**udp_group.env, "PYTHONPATH": ""},
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = tcu.communicate(timeout=120)
        server.wait(timeout=60)
    finally:
        for p in (server, tcu):
            if p.poll() is None:
                p.kill()
    assert server.returncode == 0, server.stderr.read()
    assert tcu.returncode == 0, out + err
    r = json.loads(report.read_text())
    assert r["gears_seen"][:1] == [0] and r["gears_seen"][-1] == 2, r
    assert 1 in r["gears_seen"] and r["gear_engaged"] == 2 and "error" not in r, r
    assert 0.0 < r["gear_change_s"] < 0.5, r
    s = json.loads(summary.read_text())
    counts = s["counts"]
    assert counts.get("e2e_errors", 0) == 0, counts
    # A timeout needs a gap of 3 cycles in the TCU's frames as the server's ticks see
    # them: this VM stalls a process for a few ms now and then (DESIGN.md, "Facts"),
    # the TCU (its own send gaps, in its report) or the server (a late tick catches up
    # on its nominal clock). On a quiet machine both are 0, and so are the timeouts.
    explained = r["loop"]["gaps_over_timeout"] + s["overruns"]
    assert counts.get("timeouts", 0) <= explained, (counts, r["loop"], s["overruns"])
    assert counts["rx_frames"] > 3000, counts          # TCU_Valves + ECU_Control at 1 kHz
    assert not s["messages"]["TCU_Valves"]["timed_out"], s["messages"]
    assert s["plant_faults"] == [], s["plant_faults"]
