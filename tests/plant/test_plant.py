"""Plant lifecycle, named signals, robustness against any input sequence."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from plant import signals as S
from plant.errors import PlantStateError
from plant.plant import OperatingPoint, Plant


@pytest.fixture(scope="module")
def plant():
    return Plant()


def test_step_before_initialize_is_refused():
    pl = Plant()
    with pytest.raises(PlantStateError, match="call initialize"):
        pl.step(1)


def test_initialize_rejects_inconsistent_operating_point(plant):
    with pytest.raises(PlantStateError, match="must match the vehicle speed"):
        plant.initialize(OperatingPoint(gear=2, vehicle_speed=20.0, engine_speed=100.0))
    with pytest.raises(PlantStateError, match="gear 9 not in 0..7"):
        plant.initialize(OperatingPoint(gear=9))


def test_initialized_speeds_follow_the_gear_ratios(plant, params):
    """gear 3 at 30 m/s: wheels v/r, output x i_fd, input and engine x r_3 (rel 1e-12)."""
    plant.initialize(OperatingPoint(gear=3, vehicle_speed=30.0))
    w = 30.0 / params.vehicle.wheel_radius
    assert plant.output("wheel_speed_rl") == pytest.approx(w, rel=1e-12)
    w_out = w * params.driveline.final_drive_ratio
    assert plant.output("output_shaft_speed") == pytest.approx(w_out, rel=1e-12)
    w_in = w_out * params.driveline.gear_ratios[2]
    assert plant.output("input_shaft_speed") == pytest.approx(w_in, rel=1e-12)
    assert plant.output("engine_speed") == pytest.approx(w_in, rel=1e-12)
    assert plant.output("engaged_gear") == 3


def test_unknown_signal_names_are_reported(plant):
    with pytest.raises(KeyError, match="unknown plant input 'throtle'"):
        plant.set_input("throtle", 1.0)
    with pytest.raises(KeyError, match="unknown plant output 'speed'"):
        plant.output("speed")


def test_registry_units_are_si():
    allowed = {"1", "rad", "rad/s", "N*m", "m", "Pa", "A", "N", "s", "m/s", "m/s^2", "J"}
    assert {s.unit for s in S.INPUTS + S.OUTPUTS} <= allowed
    assert len({s.name for s in S.INPUTS}) == len(S.INPUTS)
    assert len({s.name for s in S.OUTPUTS}) == len(S.OUTPUTS)


def test_inputs_are_clipped_and_nan_replaced(plant):
    """Out-of-range inputs reach the physics clipped, NaN as the default (exact)."""
    plant.initialize(OperatingPoint(gear=2, vehicle_speed=15.0))
    plant.set_inputs(throttle=7.0, clutch_demand=float("nan"), valve_a_plus=-3.0)
    plant.step(1)
    i = S.INPUT_INDEX
    assert plant.u[i["throttle"]] == 1.0
    assert plant.u[i["clutch_demand"]] == S.input_signal("clutch_demand").default
    assert plant.u[i["valve_a_plus"]] == 0.0


# the crank cannot turn backwards; pressures, travel and clamp force cannot be negative.
# (The clutch primary may rock slightly backwards on its elastic coupling to a stopped
# crank, so it is not in this list.)
NONNEGATIVE = ("engine_speed", "engine_speed_avg", "line_pressure", "pressure_a_minus",
               "pressure_b_plus", "clutch_position", "clutch_clamp_force")

_inputs = st.lists(
    st.tuples(st.integers(1, 60),
              st.lists(st.one_of(st.floats(-5, 5), st.sampled_from([math.nan, math.inf, -1e9])),
                       min_size=len(S.INPUTS), max_size=len(S.INPUTS))),
    min_size=1, max_size=6)
_examples = 8 if os.environ.get("NUMBA_DISABLE_JIT") == "1" else 40


@settings(max_examples=_examples, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seq=_inputs, gear=st.integers(0, 7), speed=st.floats(0.0, 60.0))
def test_any_input_sequence_keeps_outputs_finite(plant, seq, gear, speed):
    """Random inputs within and far beyond the signal ranges, NaN and inf included:
    every output stays finite and speeds that cannot go negative don't."""
    clutch = gear == 0 or speed > 3.0
    plant.initialize(OperatingPoint(gear=gear, vehicle_speed=speed, clutch_closed=clutch,
                                    engine_speed=None if gear and clutch else 300.0))
    for ticks, values in seq:
        plant.u[:] = values
        y = plant.step(ticks)
        assert np.all(np.isfinite(y))
        for name in NONNEGATIVE:
            assert plant.output(name) >= 0.0, name
