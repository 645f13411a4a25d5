"""``amt-hil compare``: conventional vs partial-clutch upshift, and the clutch-opening
sweep of the partial-clutch shift (thesis Figs. 36-39, the discussion in numbers).

Every run is a lockstep shift of plant + ECU + TCU over CAN (as ``amt-hil shift``).
DIR receives ``comparison.png`` (speeds, driveshaft torque, acceleration overlaid,
and the main KPIs over the opening), ``comparison.json`` and ``comparison.csv``; the
KPI table is printed.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

from ecu_tcu.errors import ControllerError
from ecu_tcu.report import KPI_ROWS, MS, kpi_table, kpis_of
from ecu_tcu.strategies import ShiftCalibration
from ecu_tcu.system import run_shift
from hil import cli_values as V
from hil.errors import UsageError
from plant.params import load_params
from plant.units import PERCENT, RPM

ERRORS = (ControllerError,)     # reported by hil.cli like its own errors


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("compare", help="conventional vs partial-clutch upshift, opening sweep",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--from", dest="gear_from", type=int, default=1)
    p.add_argument("--to", dest="gear_to", type=int, default=2)
    p.add_argument("--pedal", type=float, default=100.0, help="accelerator pedal, %% [100]")
    p.add_argument("--openings", default="20,40,60,80,100",
                   help="partial-clutch openings to sweep, %% of travel [20,40,60,80,100]")
    p.add_argument("--params", default=None)
    p.add_argument("--out", default="out/compare")
    p.set_defaults(func=run)


def _openings(text: str) -> list[float]:
    try:
        vals = [float(x) for x in text.split(",") if x.strip()]
    except ValueError as err:
        raise UsageError("--openings", f"{text!r} is not a list of "
                         "percentages") from err
    if not vals or any(not 0 <= v <= 100 for v in vals):
        raise UsageError("--openings", "values must lie in [0, 100]")
    return vals


def run(args: argparse.Namespace) -> int:
    V.number("--pedal", args.pedal, 0.0, 100.0, "%")
    out = V.output_dir("--out", args.out)
    params = load_params(args.params)
    openings = _openings(args.openings)
    out.mkdir(parents=True, exist_ok=True)
    runs = {"conventional": run_shift(args.gear_from, args.gear_to, "conventional",
                                      args.pedal * PERCENT, params)}
    for o in openings:
        cal = ShiftCalibration()
        cal.clutch_opening = o * PERCENT
        runs[f"partial {o:g} %"] = run_shift(args.gear_from, args.gear_to, "partial-clutch",
                                             args.pedal * PERCENT, params, cal)
    kpis = {name: kpis_of(r, args.gear_from, args.gear_to) for name, r in runs.items()}
    print(kpi_table(kpis))
    (out / "comparison.json").write_text(json.dumps(kpis, indent=2, default=float))
    with open(out / "comparison.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["run"] + [k for k, *_ in KPI_ROWS])
        for name, k in kpis.items():
            w.writerow([name] + [k.get(key, float("nan")) for key, *_ in KPI_ROWS])
    plot(out / "comparison.png", runs, kpis, openings, args)
    print(f"-> {out / 'comparison.png'}, {out / 'comparison.json'}, {out / 'comparison.csv'}")
    return 0


def plot(path: Path, runs: dict, kpis: dict, openings: list[float],
         args: argparse.Namespace) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(14, 9))
    for name, r in runs.items():
        t = r.t - r.t_request
        ls = "-" if name == "conventional" else "--"
        ax[0, 0].plot(t, r.out("engine_speed") / RPM, ls, lw=1, label=name)
        ax[0, 1].plot(t, r.out("driveshaft_torque"), ls, lw=1, label=name)
        ax[1, 0].plot(t, r.out("vehicle_accel"), ls, lw=1, label=name)
    ax[0, 0].set_title("engine speed, rpm")
    ax[0, 1].set_title("driveshaft torque, N*m")
    ax[1, 0].set_title("longitudinal acceleration, m/s^2")
    partial = [kpis[f"partial {o:g} %"] for o in openings]
    a2 = ax[1, 1]
    a2.plot(openings, [k["shift_time_s"] / MS for k in partial], "o-", label="shift time, ms")
    a2.plot(openings, [k["driveshaft_torque_peak_Nm"] / 10 for k in partial], "s-",
            label="peak driveshaft torque / 10, N*m")
    a2.plot(openings, [k["energy_clutch_J"] / 10 for k in partial], "^-",
            label="clutch energy / 10, J")
    conv = kpis["conventional"]
    a2.axhline(conv["shift_time_s"] / MS, color="grey", ls=":", label="conventional shift time")
    a2.set_xlabel("partial-clutch opening, % of travel")
    a2.set_title("partial-clutch opening sweep (Fig. 39)")
    for a in ax.flat:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    for a in (ax[0, 0], ax[0, 1], ax[1, 0]):
        a.set_xlabel("time after the shift request, s")
        a.set_xlim(-0.1, 0.8)
    fig.suptitle(f"upshift {args.gear_from}->{args.gear_to} at {args.pedal:g} % pedal: "
                 "conventional vs partial-clutch")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
