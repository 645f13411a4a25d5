"""Energy balance over a full 1->2 upshift: work in = stored energy change + sinks."""

from __future__ import annotations

import pytest

from openloop import column, run_upshift
from plant.plant import OperatingPoint, Plant
from plant.units import KMH


def test_energy_balance_over_a_full_shift_closes_within_one_percent():
    """Engine + motor work = change of kinetic and spring energy + clutch, synchronizer,
    dog, damper, drag, tyre, aero, rolling, brake and grade terms (within 1 %)."""
    start = Plant()
    start.initialize(OperatingPoint(gear=1, vehicle_speed=50 * KMH, throttle=0.5))
    e0 = start.stored_energy()
    pl, trace = run_upshift()
    assert column(trace, "engaged_gear")[-1] == 2
    assert pl.output("fault_flags") == 0
    ledger = pl.energy_ledger()
    sinks = sum(v for k, v in ledger.items() if k != "work_in")
    balance = pl.stored_energy() - e0 + sinks
    assert ledger["clutch"] > 0 and ledger["synchronizers"] > 0
    assert balance == pytest.approx(ledger["work_in"], rel=0.01)
