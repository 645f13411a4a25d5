"""Substep convergence study: the default substep is fine enough.

The whole 1->2 upshift runs at the default substep (parameter file
plant.substeps_per_tick) and at half of it. Speeds, torques, dissipated energies
and shift times must agree within 1 %. Measured when the default was chosen
(20 substeps per 1 ms tick, i.e. 50 us): differences below 0.1 % at 10, 20, 40, 80
substeps; 20 keeps the combustion pulse resolved to 2.4 deg crank at 8000 rpm.
"""

from __future__ import annotations

import numpy as np
import pytest

from openloop import column, run_upshift
from plant.params import load_params


def _figures(substeps):
    pl, tr = run_upshift(substeps)
    gear = column(tr, "engaged_gear")
    last = slice(-100, None)
    return {
        "engine_speed": pl.output("engine_speed"),
        "input_shaft_speed": pl.output("input_shaft_speed"),
        "vehicle_speed": pl.output("vehicle_speed"),
        "clutch_torque_mean": column(tr, "clutch_torque")[last].mean(),
        "driveshaft_torque_mean": column(tr, "driveshaft_torque")[last].mean(),
        "engine_torque_mean": column(tr, "engine_torque_mean")[last].mean(),
        "clutch_energy": pl.output("energy_clutch"),
        "sync_energy": pl.output("energy_sync"),
        "time_gear_out": float(np.argmax(gear == 0)),
        "time_gear_in": float(np.argmax(gear == 2)),
    }


def test_halving_the_substep_changes_results_by_less_than_one_percent():
    n = load_params().plant.substeps_per_tick
    base, fine = _figures(n), _figures(2 * n)
    for key in base:
        assert fine[key] == pytest.approx(base[key], rel=0.01), key
