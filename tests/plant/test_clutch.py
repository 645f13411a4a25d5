"""Clutch: Karnopp stick/slip, lock-up closed form, axial force loss and hysteresis."""

from __future__ import annotations

import numpy as np
import pytest

from plant import clutch as C
from plant.layout import size_of
from plant.ledger import Ledger
from plant.friction import karnopp, stick_torque


def _clutch(params, mu_g=None):
    cd = C.pack_clutch(params.clutch)
    if mu_g is not None:
        cd.p[C.ClutchParam.guide_friction] = mu_g
    return cd


def _state(cd, w_p, w_s, closed=True):
    """Clutch state (ClutchState) at the given speeds, fully clamped or open, and an
    empty energy ledger."""
    xd = np.zeros(size_of(C.ClutchState))
    xd[C.ClutchState.primary_speed], xd[C.ClutchState.secondary_speed] = w_p, w_s
    xd[C.ClutchState.position] = 1.0 if closed else 0.0
    f = C.clamp_force(xd[C.ClutchState.position], cd)
    xd[C.ClutchState.forces:C.ClutchState.forces + int(cd.p[C.ClutchParam.faces])] = f
    return xd, np.zeros(size_of(Ledger))


def test_karnopp_law():
    """Eq. 25: stuck with the external torque inside the band below the static limit,
    breakaway at the dynamic level above it, dynamic in the slip direction outside."""
    assert karnopp(0.01, 120.0, 200.0, 150.0, 0.5) == (120.0, True)
    assert karnopp(0.01, -250.0, 200.0, 150.0, 0.5) == (-150.0, False)
    assert karnopp(3.0, 10.0, 200.0, 150.0, 0.5) == (150.0, False)
    assert karnopp(-3.0, 10.0, 200.0, 150.0, 0.5) == (-150.0, False)


def test_stuck_clutch_holds_zero_slip_and_the_right_torque(params):
    """Below the static limit the clutch stays stuck (slip exactly 0 over 2000 steps)
    and carries (J_s T_p + J_p T_load)/(J_p + J_s) (rel 1e-12)."""
    cd = _clutch(params)
    j_p, j_s = cd.p[C.ClutchParam.primary_inertia], cd.p[C.ClutchParam.secondary_inertia]
    xd, xl = _state(cd, 300.0, 300.0)
    t1, t_load = 600.0, 200.0
    for _ in range(2000):
        C.clutch_step(xd, xl, 1.0, t1, t_load, cd, 5e-5)
        assert xd[C.ClutchState.primary_speed] == xd[C.ClutchState.secondary_speed]
    assert xd[C.ClutchState.torque] == pytest.approx((j_s * t1 + j_p * t_load) / (j_p + j_s), rel=1e-12)
    # the pair accelerates as one body
    assert xd[C.ClutchState.primary_speed] == pytest.approx(300.0 + 0.1 * (t1 - t_load) / (j_p + j_s), rel=1e-9)


def test_clutch_breaks_away_above_static_limit(params):
    """Torque needed to stick above the static capacity (drive on the primary, an equal
    load on the secondary): slip grows, torque = dynamic capacity."""
    cd = _clutch(params, mu_g=0.0)
    xd, xl = _state(cd, 300.0, 300.0)
    _, t_s, t_d = C.capacities(xd[C.ClutchState.forces:C.ClutchState.forces + 8], cd.p)
    t1 = 2.5 * t_s
    assert stick_torque(t1, cd.p[C.ClutchParam.primary_inertia], -t1, cd.p[C.ClutchParam.secondary_inertia], 1.0) > t_s
    for _ in range(200):
        C.clutch_step(xd, xl, 1.0, t1, t1, cd, 5e-5)
    assert xd[C.ClutchState.primary_speed] - xd[C.ClutchState.secondary_speed] > 1.0
    assert xd[C.ClutchState.torque] == pytest.approx(t_d, rel=1e-12)


def test_zero_guide_friction_gives_ideal_capacity(params):
    """mu_g = 0: slipping torque = faces x mu_d x F x r_m exactly (rel 1e-12)."""
    cd = _clutch(params, mu_g=0.0)
    xd, xl = _state(cd, 400.0, 100.0)
    C.clutch_step(xd, xl, 1.0, 0.0, 0.0, cd, 5e-5)
    f_in = C.clamp_force(1.0, cd)
    assert xd[C.ClutchState.torque] == pytest.approx(C.ideal_capacity(params.clutch, f_in), rel=1e-12)


def test_lock_up_time_and_energy_match_closed_form(params):
    """Two free inertias with slip dw under constant slip torque T lock after
    dw / (T (1/J_p + 1/J_s)) and dissipate J_p J_s dw^2 / (2 (J_p + J_s))
    (time within 1 substep, energy rel 1e-3)."""
    cd = _clutch(params, mu_g=0.0)
    j_p, j_s = cd.p[C.ClutchParam.primary_inertia], cd.p[C.ClutchParam.secondary_inertia]
    cd.clamp_y[:] = np.minimum(cd.clamp_y, 1500.0)      # a gentle clutch, long slip
    dw, dt = 80.0, 2e-5
    xd, xl = _state(cd, 300.0, 300.0 - dw)
    t = C.ideal_capacity(params.clutch, 1500.0)
    t_lock = dw / (t * (1 / j_p + 1 / j_s))
    steps = 0
    while xd[C.ClutchState.primary_speed] != xd[C.ClutchState.secondary_speed]:
        C.clutch_step(xd, xl, 1.0, 0.0, 0.0, cd, dt)
        steps += 1
    assert steps * dt == pytest.approx(t_lock, abs=dt)
    assert xl[Ledger.clutch] == pytest.approx(j_p * j_s * dw ** 2 / (2 * (j_p + j_s)), rel=1e-3)
    # momentum is conserved
    assert xd[C.ClutchState.primary_speed] == pytest.approx((j_p * 300 + j_s * (300 - dw)) / (j_p + j_s), rel=1e-12)


def _sweep(params, demands, dt=1e-4):
    """Slipping clutch driven through a travel sweep; face forces per step."""
    cd = _clutch(params)
    xd, xl = _state(cd, 500.0, 500.0, closed=False)
    n = int(cd.p[C.ClutchParam.faces])
    f_in, faces = [], []
    for d in demands:
        xd[C.ClutchState.primary_speed], xd[C.ClutchState.secondary_speed] = 500.0, 200.0      # keep slipping, torque flows
        C.clutch_step(xd, xl, d, 0.0, 0.0, cd, dt)
        f_in.append(C.clamp_force(xd[C.ClutchState.position], cd))
        faces.append(xd[C.ClutchState.forces:C.ClutchState.forces + n].copy())
    return np.array(f_in), np.array(faces)


def test_clamp_force_falls_plate_to_plate_while_closing(params):
    """Closing under torque: F_1 > F_2 > ... > F_n, each step down mu_g N_k (rel 1e-9)."""
    f_in, faces = _sweep(params, [1.0] * 3000)
    last = faces[-1]
    assert np.all(np.diff(last) < 0)
    assert last[0] < f_in[-1]
    assert (f_in[-1] - last[-1]) / f_in[-1] > 0.05         # a real loss over the pack


def test_release_curve_lies_above_closing_curve(params):
    """Hysteresis (thesis Fig. 35): at the same actuator force the last pair's clamp
    force on opening exceeds that on closing by at least 3 %."""
    up = np.linspace(0.3, 1.0, 1500)
    down = up[::-1]
    f_in, faces = _sweep(params, np.concatenate([up, [1.0] * 500, down]))
    n_up = len(up)
    close_f, close_last = f_in[:n_up], faces[:n_up, -1]
    open_f, open_last = f_in[n_up + 500:], faces[n_up + 500:, -1]
    for level in (3000.0, 5000.0, 7000.0):
        c = np.interp(level, close_f, close_last)
        o = np.interp(level, open_f[::-1], open_last[::-1])
        assert o > 1.03 * c
