"""Synchronisation-time calibration (thesis task 4): the reference shift measures what
the cone physics predicts, and calibration meets the targets."""

from __future__ import annotations

import math
import os
from dataclasses import replace

import numpy as np
import pytest

from plant.clutch import ClutchParam
from plant.errors import PlantError
from plant.plant import Plant
from plant.errors import SyncCalibrationError
from plant.sync_calibration import (MU_RANGE, calibrate,
                                    calibrate_shift, reference_sync_time,
                                    round_significant, simulate_reference_shift)
from plant.transmission import TransParam

TOL = 0.002     # s, the thesis task's 2 ms

# A reference shift is ~0.1 s of plant time: a few ms compiled, ~0.3 s interpreted. The
# single shifts run in both modes; whole calibrations (~20 shifts) only compiled.
jit_only = pytest.mark.skipif(
    os.environ.get("NUMBA_DISABLE_JIT") == "1",
    reason="long simulation (a calibration's ~20 reference shifts, or 1 s to a timeout): "
           "~10 s interpreted")


def _with_transmission(params, **changes):
    return replace(params, transmission=replace(params.transmission, **changes))


def _upshifts(params):
    return range(1, len(params.driveline.gear_ratios))


# --- argument checks ---------------------------------------------------------------


def test_reference_shift_rejects_a_gear_without_upshift(params):
    with pytest.raises(SyncCalibrationError) as err:
        reference_sync_time(params, 7)
    assert str(err.value) == "reference shift: no upshift from gear 7 (upshifts 1-2 .. 6-7)"
    assert isinstance(err.value, PlantError)


def test_calibrate_rejects_a_non_positive_tolerance(params):
    with pytest.raises(SyncCalibrationError, match=r"^calibrate: tolerance 0\.0 s must be > 0$"):
        calibrate(params, tolerance=0.0)


def test_candidates_are_rounded_and_kept_in_the_parameter_range():
    assert MU_RANGE == (0.02, 0.5)
    assert round_significant(0.0123456789) == 0.012346
    assert round_significant(0.5000004) == 0.5


# --- simulation ---------------------------------------------------------------------


def test_shipped_default_meets_every_sync_time_target(params):
    targets = params.transmission.sync_time_targets
    times = [reference_sync_time(params, g) for g in _upshifts(params)]
    assert times == pytest.approx(targets, abs=TOL)


def test_reference_sync_time_matches_the_cone_closed_form(params):
    """t = J dw sin(alpha) / (z F mu r_c), each term taken from the plant's outputs.

    J: input side (shaft + idlers, TransParam.input_inertia) plus the clutch secondary, which rides on
    it through a stiff spring, reflected to the idler (x ratio^2). dw: idler slip at
    contact. F: mean axial force on the cone over the synchronisation, estimated from
    the hydraulics, not from the cone torque: the presync strut force until the
    sleeve reaches the ring, then the piston force A (p_push - p_vent) plus the detent
    minus the sliding rail friction (the sleeve creeps into the chamfer contact, so
    the inertial force is negligible). The closed form leaves out the input drag and
    the output shaft's wind-up against the driveshafts, both of which help the cone
    (3-4 % of dw), hence 5 %.
    """
    t, d = params.transmission, params.driveline
    data = Plant(params).data
    j_input = data.trans.p[TransParam.input_inertia] + data.clutch.p[ClutchParam.secondary_inertia]
    for g in _upshifts(params):
        shift = simulate_reference_shift(params, g)
        r_new, r_old = d.gear_ratios[g], d.gear_ratios[g - 1]
        before, during = shift.i_contact - 1, slice(shift.i_contact, shift.i_sync)
        w_in = shift.column("input_shaft_speed")
        dw = w_in[before] / r_new - shift.column("output_shaft_speed")[before]
        # the start state: just out of gear g at the reference speed
        assert w_in[0] == t.sync_reference_speed
        assert shift.column("output_shaft_speed")[0] * r_old == pytest.approx(w_in[0])
        assert dw == pytest.approx(t.sync_reference_speed * (1 / r_new - 1 / r_old), rel=0.02)
        rail, push = "abcd"[shift.rail], "plus" if shift.side > 0 else "minus"
        vent = "minus" if push == "plus" else "plus"
        x = np.abs(shift.column(f"fork_{rail}")[during])
        dp = (shift.column(f"pressure_{rail}_{push}")
              - shift.column(f"pressure_{rail}_{vent}"))[during]
        detent = -t.detent_force * np.sin(2 * np.pi * x / t.end_position)
        force = np.where(x < t.block_position, t.presync_force,
                         t.piston_area * dp + detent - t.fork_friction_dynamic)
        closed = (g, r_new ** 2 * j_input * dw * math.sin(t.cone_angle)
                  / (t.cone_count[g] * force.mean() * t.cone_friction[g] * t.cone_radius[g]))
        assert (g, shift.sync_time) == pytest.approx(closed, rel=0.05)


@jit_only
def test_calibration_brings_perturbed_cones_back_to_the_targets(params):
    t = params.transmission
    start = [1.5 * mu for mu in t.cone_friction]
    result = calibrate(_with_transmission(params, cone_friction=start))
    assert [s.label for s in result.shifts] == ["1-2", "2-3", "3-4", "4-5", "5-6", "6-7"]
    for s in result.shifts:
        assert s.mu_before == start[s.gear - 1]
        assert s.time_before < s.target - 5 * TOL       # 1.5 x mu: clearly too fast
        assert abs(s.time_after - s.target) <= TOL
        assert 1 <= s.iterations <= 4
    mu = result.params.transmission.cone_friction
    assert mu[0] == start[0]                            # no upshift ends in gear 1
    # an independent run of the calibrated set meets every target
    times = [reference_sync_time(result.params, g) for g in _upshifts(params)]
    assert times == pytest.approx(t.sync_time_targets, abs=TOL)
    # and t falls monotonically with mu, so the shipped values come back
    assert mu[1:] == pytest.approx(t.cone_friction[1:], rel=0.05)


def test_too_short_target_names_the_gear(params):
    targets = list(params.transmission.sync_time_targets)
    targets[0] = 0.010            # the smallest target a file may give; 1-2 needs ~14 ms
    bad = _with_transmission(params, sync_time_targets=targets)
    with pytest.raises(SyncCalibrationError, match=(
            r"^upshift 1-2: sync_time_targets\[0\] = 10\.0 ms cannot be reached by the cone "
            r"of gear 2: cone_friction at its upper limit 0\.5 still gives \d+\.\d ms$")):
        calibrate(bad)


def test_too_long_target_names_the_gear(params):
    targets = list(params.transmission.sync_time_targets)
    targets[2] = 0.9              # 3-4 needs ~160 ms at the lower limit
    bad = _with_transmission(params, sync_time_targets=targets)
    with pytest.raises(SyncCalibrationError, match=(
            r"^upshift 3-4: sync_time_targets\[2\] = 900\.0 ms cannot be reached by the cone "
            r"of gear 4: cone_friction at its lower limit 0\.02 still gives \d+\.\d ms$")):
        calibrate_shift(bad, 3)


@jit_only
def test_a_shift_that_does_not_synchronise_within_1_s_is_an_error(params):
    slow = _with_transmission(params, cone_friction=[0.001] * 7)   # below the file's range
    with pytest.raises(SyncCalibrationError) as err:
        reference_sync_time(slow, 3)
    assert str(err.value) == ("reference upshift 3-4 (cone_friction of gear 4 = 0.001): not "
                              "synchronised within 1 s of cone contact")
