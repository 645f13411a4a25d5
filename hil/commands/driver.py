"""``amt-hil driver``: pedals, paddles, drive mode and grade from a scenario file.

The scenario is TOML: ``[driver]`` tables of piecewise-linear inputs over time,
like ``amt-hil simulate``'s: accelerator, brake (%), grade (%), drive_mode (0/1),
and ``upshifts = [t1, t2, ...]`` / ``downshifts = [...]`` paddle pulls in s.
"""

from __future__ import annotations

import argparse

import numpy as np

from ecu_tcu.nodes import DriverNode
from hil.commands.node_common import add_bus_options, run_node
from plant.errors import ParameterError
from plant.params import parse_toml, read_text_file

TABLES = ("accelerator", "brake", "grade", "drive_mode")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("driver", help="send driver inputs from a scenario file",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", help="driver scenario (TOML)")
    add_bus_options(p)
    p.set_defaults(func=run)


def load_driver_scenario(path: str):
    doc = parse_toml(read_text_file(path), path)
    d = doc.get("driver")
    if not isinstance(d, dict):
        raise ParameterError(path, "driver", "is missing")
    tables = {}
    for key, entry in d.items():
        if key in ("upshifts", "downshifts"):
            if not (isinstance(entry, list) and all(isinstance(x, (int, float)) for x in entry)):
                raise ParameterError(path, f"driver.{key}", "must be a list of times in s")
            continue
        if key not in TABLES:
            raise ParameterError(path, f"driver.{key}", "unknown key (allowed: "
                                 f"{', '.join(TABLES)}, upshifts, downshifts)")
        if not (isinstance(entry, dict) and isinstance(entry.get("t"), list)
                and isinstance(entry.get("values"), list)
                and len(entry["t"]) == len(entry["values"]) >= 1):
            raise ParameterError(path, f"driver.{key}", "must be { t = [...], values = [...] }"
                                 " of equal length")
        tables[key] = (np.asarray(entry["t"], float), np.asarray(entry["values"], float))
    ups, downs = d.get("upshifts", []), d.get("downshifts", [])

    def inputs(t: float) -> dict[str, float]:
        def at(key, default):
            if key not in tables:
                return default
            tt, vv = tables[key]
            return float(np.interp(t, tt, vv))
        req = 1 if any(u <= t < u + 0.05 for u in ups) else \
            2 if any(u <= t < u + 0.05 for u in downs) else 0
        return {"AcceleratorPedal": at("accelerator", 0.0) / 100.0,
                "BrakePedal": at("brake", 0.0) / 100.0, "ShiftRequest": req,
                "DriveMode": round(at("drive_mode", 1.0)), "RoadGrade": at("grade", 0.0) / 100.0}
    return inputs


def run(args: argparse.Namespace) -> int:
    inputs = load_driver_scenario(args.scenario)
    node, n = run_node(args, lambda bus, codec, e2e: DriverNode(bus, codec, e2e, inputs))
    print(f"driver: {n} ticks")
    return 0
