"""Vehicle: steady top speed and coast-down against their closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant import vehicle as V
from plant.layout import size_of
from plant.ledger import Ledger


@pytest.fixture(scope="module")
def vd(params):
    return V.pack_vehicle(params.vehicle)


def _state(v):
    """Vehicle state (VehicleState) at body speed v, wheels at rest, and a ledger."""
    xd = np.zeros(size_of(V.VehicleState))
    xd[V.VehicleState.speed] = v
    return xd, np.zeros(size_of(Ledger))


def test_steady_top_speed_matches_power_balance(params, vd):
    """Constant driveshaft torque T each: the car holds the speed where
    2 T / r = 1/2 rho CdA v^2 + f_r m g (rel 2e-3 after 3 s started there)."""
    p = vd.p
    t_ds = 1100.0
    b = p[V.VehicleParam.rolling_resistance] * p[V.VehicleParam.mass] * p[V.VehicleParam.gravity]
    v_top = math.sqrt((2 * t_ds / p[V.VehicleParam.wheel_radius] - b) / p[V.VehicleParam.aero_factor])
    xd, xl = _state(v_top)
    xd[V.VehicleState.wheel_speed_l] = xd[V.VehicleState.wheel_speed_r] = v_top / p[V.VehicleParam.wheel_radius]
    for _ in range(30000):
        V.wheels_and_body_step(xd, xl, 0.0, 0.0, t_ds, vd, 1e-4)
    assert xd[V.VehicleState.speed] == pytest.approx(v_top, rel=2e-3)
    # the closed form the KPI code uses agrees too
    assert V.steady_top_speed(p, 2 * t_ds / p[V.VehicleParam.wheel_radius] * v_top) == pytest.approx(v_top, rel=1e-9)


def test_coast_down_matches_closed_form(params, vd):
    """No drive, no brake, flat road: m dv/dt = -(a v^2 + b) has
    v(t) = sqrt(b/a) tan(atan(v0 sqrt(a/b)) - sqrt(a b) t / m) (rel 3e-3 over 10 s),
    with m including the front wheels and the rolling rear wheels."""
    p = vd.p
    a = p[V.VehicleParam.aero_factor]
    b = p[V.VehicleParam.rolling_resistance] * p[V.VehicleParam.mass] * p[V.VehicleParam.gravity]
    m = p[V.VehicleParam.equivalent_mass] + 2 * p[V.VehicleParam.rear_wheel_inertia] / p[V.VehicleParam.wheel_radius] ** 2
    v0 = 40.0
    xd, xl = _state(v0)
    xd[V.VehicleState.wheel_speed_l] = xd[V.VehicleState.wheel_speed_r] = v0 / p[V.VehicleParam.wheel_radius]
    dt = 1e-4
    for k in range(1, 100001):
        V.wheels_and_body_step(xd, xl, 0.0, 0.0, 0.0, vd, dt)
        if k % 25000 == 0:
            t = k * dt
            closed = math.sqrt(b / a) * math.tan(math.atan(v0 * math.sqrt(a / b))
                                                 - math.sqrt(a * b) * t / m)
            assert xd[V.VehicleState.speed] == pytest.approx(closed, rel=3e-3)


def test_braked_car_stays_at_rest_on_a_grade(params, vd):
    """Karnopp brakes: on a 10 % grade with the brake applied the car does not creep."""
    xd, xl = _state(0.0)
    for _ in range(20000):
        V.wheels_and_body_step(xd, xl, 0.10, 0.5, 0.0, vd, 1e-4)
    assert xd[V.VehicleState.speed] == 0.0
    assert xd[V.VehicleState.wheel_speed_l] == 0.0


def test_tyre_force_saturates_at_mu_fz(params, vd):
    fz = 4000.0
    mu = params.vehicle.peak_friction
    assert V.tyre_force(1.0, fz, vd.p) == pytest.approx(mu * fz, rel=1e-6)
    small = 1e-4
    assert V.tyre_force(small, fz, vd.p) == pytest.approx(params.vehicle.slip_stiffness * small,
                                                          rel=1e-3)
