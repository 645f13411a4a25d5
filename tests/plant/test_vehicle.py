"""Vehicle: steady top speed and coast-down against their closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant import plant as PL
from plant import vehicle as V


@pytest.fixture(scope="module")
def vd(params):
    return V.pack_vehicle(params.vehicle, params.driveline)


def _state(v):
    xd = np.zeros(PL.DRIVE_STATE.size)
    xd[PL.X_V] = v
    return xd


def test_steady_top_speed_matches_power_balance(params, vd):
    """Constant driveshaft torque T each: the car holds the speed where
    2 T / r = 1/2 rho CdA v^2 + f_r m g (rel 2e-3 after 3 s started there)."""
    p = vd.p
    t_ds = 1100.0
    b = p[V.VP_FR] * p[V.VP_M] * p[V.VP_G]
    v_top = math.sqrt((2 * t_ds / p[V.VP_RW] - b) / p[V.VP_AERO])
    xd = _state(v_top)
    u = np.zeros(len(PL.S.INPUTS))
    xd[PL.X_WL] = xd[PL.X_WR] = v_top / p[V.VP_RW]
    for _ in range(30000):
        PL._wheels_and_body(xd, u, t_ds, vd, 1e-4)
    assert xd[PL.X_V] == pytest.approx(v_top, rel=2e-3)
    # the closed form the KPI code uses agrees too
    assert V.steady_top_speed(p, 2 * t_ds / p[V.VP_RW] * v_top) == pytest.approx(v_top, rel=1e-9)


def test_coast_down_matches_closed_form(params, vd):
    """No drive, no brake, flat road: m dv/dt = -(a v^2 + b) has
    v(t) = sqrt(b/a) tan(atan(v0 sqrt(a/b)) - sqrt(a b) t / m) (rel 3e-3 over 10 s),
    with m including the front wheels and the rolling rear wheels."""
    p = vd.p
    a = p[V.VP_AERO]
    b = p[V.VP_FR] * p[V.VP_M] * p[V.VP_G]
    m = p[V.VP_MEQ] + 2 * p[V.VP_JW] / p[V.VP_RW] ** 2
    v0 = 40.0
    xd = _state(v0)
    xd[PL.X_WL] = xd[PL.X_WR] = v0 / p[V.VP_RW]
    u = np.zeros(len(PL.S.INPUTS))
    dt = 1e-4
    for k in range(1, 100001):
        PL._wheels_and_body(xd, u, 0.0, vd, dt)
        if k % 25000 == 0:
            t = k * dt
            closed = math.sqrt(b / a) * math.tan(math.atan(v0 * math.sqrt(a / b))
                                                 - math.sqrt(a * b) * t / m)
            assert xd[PL.X_V] == pytest.approx(closed, rel=3e-3)


def test_braked_car_stays_at_rest_on_a_grade(params, vd):
    """Karnopp brakes: on a 10 % grade with the brake applied the car does not creep."""
    xd = _state(0.0)
    u = np.zeros(len(PL.S.INPUTS))
    u[PL.I_BRAKE] = 0.5
    u[PL.I_GRADE] = 0.10
    for _ in range(20000):
        PL._wheels_and_body(xd, u, 0.0, vd, 1e-4)
    assert xd[PL.X_V] == 0.0
    assert xd[PL.X_WL] == 0.0


def test_tyre_force_saturates_at_mu_fz(params, vd):
    fz = 4000.0
    mu = params.vehicle.peak_friction
    assert V.tyre_force(1.0, fz, vd.p) == pytest.approx(mu * fz, rel=1e-6)
    small = 1e-4
    assert V.tyre_force(small, fz, vd.p) == pytest.approx(params.vehicle.slip_stiffness * small,
                                                          rel=1e-3)
