"""``amt-hil simulate``: scenario files, their evaluation, and the shipped 1->2 upshift."""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
from pathlib import Path

import numpy as np
import pytest

from hil.cli import main
from hil.commands.simulate import fault_names
from hil.scenario import InputTable, input_schedule, parse_scenario, run_scenario
from plant.errors import ParameterError
from plant.plant import Plant
from plant.signals import INPUTS

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "scenarios" / "upshift_1_2_open_loop.toml"
INPUT_NAMES = ", ".join(s.name for s in INPUTS)

BASE = """
[scenario]
description = "test"
duration = { value = 0.5, unit = "s" }

[initial]
gear = 1
vehicle_speed = { value = 36, unit = "km/h" }
clutch_closed = true
throttle = { value = 20, unit = "%" }

[inputs]
throttle = { t = [0, 100, 300], t_unit = "ms", values = [20, 50, 50], unit = "%" }
"""


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    data = np.array(rows[1:], dtype=float)
    return {k: data[:, i] for i, k in enumerate(rows[0])}


# --- piecewise-linear tables ---------------------------------------------------


def test_table_is_linear_between_points_and_held_outside():
    table = InputTable("throttle", t=np.array([1.0, 2.0, 4.0]), values=np.array([0.25, 0.75, 0.5]))
    at = np.array([0.0, 1.0, 1.5, 2.0, 3.0, 4.0, 9.0])
    expected = np.array([0.25, 0.25, 0.5, 0.75, 0.625, 0.5, 0.5])
    assert np.array_equal(table(at), expected)


def test_single_point_table_is_constant():
    table = InputTable("line_valve", t=np.array([0.0]), values=np.array([1.0]))
    assert np.array_equal(table(np.array([-1.0, 0.0, 7.5])), np.array([1.0, 1.0, 1.0]))


# --- unit conversion -----------------------------------------------------------


def test_units_convert_to_the_signals_si_units():
    sc = parse_scenario(BASE + """
valve_a_plus = { t = [0, 0.25], t_unit = "s", values = [0, 500], unit = "mA" }
ignition_retard = { t = [0], t_unit = "s", values = [30], unit = "deg" }
""", "s.toml")
    tables = {tb.name: tb for tb in sc.inputs}
    assert tables["throttle"].t.tolist() == [0.0, 0.1, 0.3]
    assert tables["throttle"].values.tolist() == [0.2, 0.5, 0.5]
    assert tables["valve_a_plus"].values.tolist() == [0.0, 0.5]
    assert tables["ignition_retard"].values[0] == pytest.approx(math.radians(30), rel=1e-15)
    assert sc.duration == 0.5
    assert sc.initial.vehicle_speed == pytest.approx(10.0, rel=1e-15)
    assert sc.initial.throttle == pytest.approx(0.2, rel=1e-15)
    assert sc.initial.engine_speed is None


def test_optional_initial_quantities_convert():
    text = BASE.replace('throttle = { value = 20, unit = "%" }',
                        'throttle = { value = 20, unit = "%" }\n'
                        'engine_speed = { value = 3000, unit = "rpm" }\n'
                        'line_pressure = { value = 60, unit = "bar" }')
    op = parse_scenario(text, "s.toml").initial
    assert op.engine_speed == pytest.approx(100 * math.pi, rel=1e-15)
    assert op.line_pressure == pytest.approx(6e6, rel=1e-15)


def test_schedule_samples_each_tick_start_and_keeps_initialize_values(params):
    sc = parse_scenario(BASE, "s.toml")
    plant = Plant(params)
    plant.initialize(sc.initial)
    u = input_schedule(sc, plant, 200)
    column = {s.name: u[:, i] for i, s in enumerate(INPUTS)}
    thr = column["throttle"]
    # tick k starts at k ms: 20 % at 0 ms, ramp to 50 % at 100 ms, then held
    assert thr[0] == 0.2
    assert thr[50] == pytest.approx(0.35, abs=1e-12)
    assert thr[100] == 0.5 and thr[199] == 0.5
    # unlisted inputs keep what initialize set: clutch closed, full line current
    assert np.all(column["clutch_demand"] == 1.0)
    assert np.all(column["line_valve"] == 1.2)


# --- errors: every problem names the file and the key --------------------------


def _with_input(line: str) -> str:
    return BASE + line + "\n"


ERRORS = [
    (_with_input('throtle = { t = [0], t_unit = "s", values = [0], unit = "%" }'),
     f"inputs.throtle: unknown plant input (allowed: {INPUT_NAMES})"),
    (_with_input('clutch_demand = { t = [0], t_unit = "s", values = [0], unit = "mA" }'),
     "inputs.clutch_demand.unit: unit 'mA' is not a unit of 1 (allowed: 1, %)"),
    (_with_input('clutch_demand = { t = [0], t_unit = "deg", values = [0], unit = "%" }'),
     "inputs.clutch_demand.t_unit: unit 'deg' is not a unit of s (allowed: s, ms)"),
    (_with_input('brake = { t = [0, 100, 100], t_unit = "ms", values = [0, 1, 1], unit = "%" }'),
     "inputs.brake.t: must be strictly increasing; entry 2 (100) follows 100"),
    (_with_input('brake = { t = [0, 100, 50], t_unit = "ms", values = [0, 1, 1], unit = "%" }'),
     "inputs.brake.t: must be strictly increasing; entry 2 (50) follows 100"),
    (_with_input('brake = { t = [0, 100, 200], t_unit = "ms", values = [0, 1], unit = "%" }'),
     "inputs.brake.values: has 2 entries but t has 3"),
    (_with_input('brake = { t = [0, 100], t_unit = "ms", values = [0, nan], unit = "%" }'),
     "inputs.brake.values: entry 1 is not finite (nan)"),
    (_with_input('brake = { t = [0, inf], t_unit = "ms", values = [0, 1], unit = "%" }'),
     "inputs.brake.t: entry 1 is not finite (inf)"),
    (_with_input('brake = { t = [0, 1], t_unit = "ms", values = [0, "x"], unit = "%" }'),
     "inputs.brake.values: entry 1 must be a number, got 'x'"),
    (_with_input('brake = { t = [], t_unit = "ms", values = [], unit = "%" }'),
     "inputs.brake.t: must be a non-empty list of numbers, got []"),
    (_with_input('ignition_retard = { t = [0, 1], t_unit = "s", values = [10, 70], '
                 'unit = "deg" }'),
     ("inputs.ignition_retard.values: entry 1: 70 deg is outside the range of "
      "ignition_retard, 0 .. 60 deg")),
    (_with_input('valve_b_minus = { t = [0], t_unit = "s", values = [1500], unit = "mA" }'),
     "inputs.valve_b_minus.values: 1500 mA is outside the range of valve_b_minus, 0 .. 1200 mA"),
    (_with_input('grade = { t = [0], t_unit = "s", values = [-0.5], unit = "1" }'),
     "inputs.grade.values: -0.5 1 is outside the range of grade, -0.3 .. 0.3 1"),
    (_with_input('brake = { t = [0], t_unit = "s", values = [0], unit = "%", slope = 1 }'),
     "inputs.brake.slope: unknown key (allowed: t, t_unit, values, unit)"),
    (_with_input('brake = { t = [0], t_unit = "s", values = [0] }'),
     "inputs.brake.unit: is missing"),
    (_with_input('brake = 5'),
     ('inputs.brake: must be a table { t = [...], t_unit = "s", values = [...], '
      'unit = "..." }, got 5')),
    (BASE.replace('duration = { value = 0.5, unit = "s" }\n', ''),
     "scenario.duration: is missing"),
    (BASE.replace('value = 0.5, unit = "s"', 'value = 0, unit = "s"'),
     "scenario.duration: 0 s is outside (0, 120] s"),
    (BASE.replace('value = 0.5, unit = "s"', 'value = 0.5, unit = "rpm"'),
     "scenario.duration.unit: unit 'rpm' is not a unit of s (allowed: s, ms)"),
    (BASE.replace('description = "test"', 'description = "test"\nauthor = "x"'),
     "scenario.author: unknown key (allowed: description, duration)"),
    (BASE + "[outputs]\n",
     "outputs: unknown section (allowed: scenario, initial, inputs)"),
    (BASE.replace("gear = 1\n", ""), "initial.gear: is missing"),
    (BASE.replace("gear = 1", "gear = -1"),
     "initial.gear: must be an integer >= 0 (0 = neutral), got -1"),
    (BASE.replace("clutch_closed = true", "clutch_closed = 1"),
     "initial.clutch_closed: must be true or false, got 1"),
    (BASE.replace("gear = 1", "gear = 1\nspeed = 3"),
     ("initial.speed: unknown key (allowed: gear, vehicle_speed, engine_speed, "
      "clutch_closed, throttle, line_pressure)")),
    (BASE.replace('value = 36, unit = "km/h"', 'value = 36, unit = "rpm"'),
     "initial.vehicle_speed.unit: unit 'rpm' is not a unit of m/s (allowed: m/s, km/h)"),
    (BASE.replace('vehicle_speed = { value = 36, unit = "km/h" }', "vehicle_speed = 36"),
     'initial.vehicle_speed: must be a table { value = ..., unit = "..." }, got 36'),
    (BASE.replace('value = 20, unit = "%" }', 'value = 150, unit = "%" }'),
     "initial.throttle.value: 150 % is outside the range of throttle, 0 .. 100 %"),
    (BASE.replace("[initial]", "[initial_state]"),
     "initial_state: unknown section (allowed: scenario, initial, inputs)"),
    ("[scenario\n", None),
]


@pytest.mark.parametrize("text, problem", ERRORS, ids=[e[1] or "toml" for e in ERRORS])
def test_scenario_error_names_file_and_key(text, problem):
    with pytest.raises(ParameterError) as info:
        parse_scenario(text, "s.toml")
    if problem is None:
        assert str(info.value).startswith("s.toml: <toml>: is not valid TOML: ")
    else:
        assert str(info.value) == f"s.toml: {problem}"


def test_operating_point_the_plant_rejects_is_named(params):
    sc = parse_scenario(BASE.replace("gear = 1", "gear = 9"), "s.toml")
    with pytest.raises(ParameterError) as info:
        run_scenario(sc, params)
    assert str(info.value) == "s.toml: initial: initialize: gear 9 not in 0..7"


def test_fault_flags_decode_to_names():
    assert fault_names(0) == []
    assert fault_names(1 | 8) == ["interlock", "dog_clash"]


# --- the command line ------------------------------------------------------------


def test_cli_bad_scenario_exits_2_with_the_message(tmp_path, capsys):
    bad = tmp_path / "up.toml"
    bad.write_text(_with_input('throtle = { t = [0], t_unit = "s", values = [0], unit = "%" }'))
    out = tmp_path / "out"
    assert main(["simulate", str(bad), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err == (f"amt-hil simulate: error: {bad}: inputs.throtle: unknown plant input "
                   f"(allowed: {INPUT_NAMES})\n")
    assert not out.exists()


def test_cli_missing_scenario_file_exits_2(tmp_path, capsys):
    missing = tmp_path / "nope.toml"
    assert main(["simulate", str(missing), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert f"amt-hil simulate: error: {missing}: <file>: cannot be read: " in \
        capsys.readouterr().err


# --- the shipped open-loop upshift (needs the compiled plant) --------------------

jit_only = pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1",
                              reason="the interpreted plant is ~60x slower; the end-to-end shift "
                              "runs compiled only")


@pytest.fixture(scope="module")
def shipped_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("upshift")
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        rc = main(["simulate", str(SHIPPED), "--out", str(out), "--quiet"])
    return rc, out, stdout.getvalue(), _read_csv(out / "traces.csv")


@jit_only
def test_shipped_upshift_engages_second_without_faults(shipped_run):
    rc, _, stdout, c = shipped_run
    assert rc == 0
    gear = c["engaged_gear[1]"]
    # 1st, then neutral, then 2nd: each phase once, in this order
    phases = gear[np.r_[True, np.diff(gear) != 0]]
    assert phases.tolist() == [1.0, 0.0, 2.0]
    assert gear[-1] == 2.0
    assert np.all(c["fault_flags[1]"] == 0.0)
    assert "final gear 2, fault flags 0 (none)" in stdout


@jit_only
def test_shipped_upshift_ends_locked_in_second_gear_ratio(shipped_run):
    c = shipped_run[3]
    ratio = c["input_shaft_speed[rad/s]"][-1] / c["output_shaft_speed[rad/s]"][-1]
    assert ratio == pytest.approx(2.438, abs=1e-6)


@jit_only
def test_shipped_upshift_vehicle_accelerates_after_the_shift(shipped_run):
    c = shipped_run[3]
    t, v, a = c["time[s]"], c["vehicle_speed[m/s]"], c["vehicle_accel[m/s^2]"]
    after = t >= 0.9                      # clutch closed and full load again
    assert np.all(a[after] > 5.0)
    # 0.6 s at about 7.2 m/s^2: in 2nd at full load the rear tyres are at their limit
    assert v[-1] - v[np.argmax(after)] == pytest.approx(4.3, rel=0.1)


@jit_only
def test_shipped_upshift_writes_traces_and_overview(shipped_run):
    _, out, _, c = shipped_run
    assert len(c["time[s]"]) == 1500
    assert c["time[s]"][-1] == pytest.approx(1.5, abs=1e-9)
    assert c["in.valve_b_minus[A]"].max() == pytest.approx(1.0, abs=1e-12)
    assert c["in.line_valve[A]"][0] == pytest.approx(1.0, abs=1e-12)
    assert (out / "overview.png").stat().st_size > 50_000
