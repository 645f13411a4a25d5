"""Scenario files: open-loop input schedules for the plant, and the runner that plays them.

A scenario is a TOML file with three tables::

    [scenario]
    description = "open-loop 1->2 upshift"
    duration = { value = 1.5, unit = "s" }

    [initial]                        # the operating point of Plant.initialize
    gear = 1
    vehicle_speed = { value = 40, unit = "km/h" }
    engine_speed = { value = 3500, unit = "rpm" }   # optional
    clutch_closed = true
    throttle = { value = 100, unit = "%" }
    line_pressure = { value = 60, unit = "bar" }    # optional

    [inputs]                         # any plant input of plant.signals.INPUTS
    throttle = { t = [150, 230], t_unit = "ms", values = [100, 0], unit = "%" }

Each input is a piecewise-linear table: linear between its points, held constant
before the first and after the last. Units are converted to the signal's SI unit
with :data:`plant.units.UNITS`. Inputs a scenario does not list (``[inputs]`` may
be empty or left out) keep the value the plant gives them in ``initialize``.
Every problem in the file is a :class:`~plant.errors.ParameterError` naming the
file and the key; nothing is dropped or clipped silently.

:func:`run_scenario` steps the plant tick by tick (in chunks of ticks whose inputs
do not change) and records every tick's outputs and applied inputs.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from plant import signals as S
from plant.errors import ParameterError, PlantStateError
from plant.params import PlantParams, parse_toml, read_text_file
from plant.plant import OperatingPoint, Plant
from plant.units import UNITS

log = logging.getLogger(__name__)

# Traces are held in memory at the plant's 1 kHz tick (about 1 MB per simulated
# second), so a scenario is a test manoeuvre, not an endurance run.
MAX_DURATION = 120.0  # s
PROGRESS_TICKS = 250  # ticks per jitted call between progress-bar updates

SECTIONS = ("scenario", "initial", "inputs")
SCENARIO_KEYS = ("description", "duration")
INITIAL_KEYS = ("gear", "vehicle_speed", "engine_speed", "clutch_closed", "throttle",
                "line_pressure")
INITIAL_OPTIONAL = ("engine_speed", "line_pressure")
TABLE_KEYS = ("t", "t_unit", "values", "unit")


@dataclass(frozen=True)
class InputTable:
    """One plant input as a piecewise-linear function of time, SI units."""

    name: str
    t: np.ndarray       # s, strictly increasing
    values: np.ndarray  # the signal's SI unit

    def __call__(self, t: float | np.ndarray) -> float | np.ndarray:
        # np.interp holds the end values outside [t[0], t[-1]]: exactly the
        # scenario's "constant before the first and after the last point"
        return np.interp(t, self.t, self.values)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario file."""

    source: str
    description: str
    duration: float                  # s
    initial: OperatingPoint
    inputs: tuple[InputTable, ...]


@dataclass(frozen=True)
class ScenarioResult:
    """Every tick of a run: outputs (rows of plant.signals.OUTPUTS) and applied inputs."""

    scenario: Scenario
    outputs: np.ndarray   # (n_ticks, len(OUTPUTS)), the plant's outputs after each tick
    inputs: np.ndarray    # (n_ticks, len(INPUTS)), the inputs applied during each tick
    wall_time: float      # s spent stepping the plant

    def output(self, name: str) -> np.ndarray:
        return self.outputs[:, S.OUTPUT_INDEX[name]]

    def input(self, name: str) -> np.ndarray:
        return self.inputs[:, S.INPUT_INDEX[name]]


# ---------------------------------------------------------------------------
# Loading and validation
# ---------------------------------------------------------------------------


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file."""
    return parse_scenario(read_text_file(path), str(path))


def parse_scenario(text: str, src: str = "<string>") -> Scenario:
    """Parse scenario TOML text; ``src`` names it in errors."""
    doc = parse_toml(text, src)
    _check_keys(doc, SECTIONS, "", src, what="section")
    head = _table(doc, "scenario", src)
    _check_keys(head, SCENARIO_KEYS, "scenario", src)
    description = head.get("description", "")
    if not isinstance(description, str):
        raise ParameterError(src, "scenario.description", f"must be a string, got "
                             f"{description!r}")
    if "duration" not in head:
        raise ParameterError(src, "scenario.duration", "is missing")
    duration = _quantity(head["duration"], "s", "scenario.duration", src)
    if not 0.0 < duration <= MAX_DURATION:
        raise ParameterError(src, "scenario.duration", f"{duration:g} s is outside "
                             f"(0, {MAX_DURATION:g}] s")
    inputs = doc.get("inputs", {})
    if not isinstance(inputs, dict):
        raise ParameterError(src, "inputs", f"must be a table, got {inputs!r}")
    return Scenario(source=src, description=description, duration=duration,
                    initial=_initial(_table(doc, "initial", src), src),
                    inputs=tuple(_input_table(name, entry, src)
                                 for name, entry in inputs.items()))


def _table(doc: dict, key: str, src: str) -> dict:
    if key not in doc:
        raise ParameterError(src, key, "is missing")
    if not isinstance(doc[key], dict):
        raise ParameterError(src, key, f"must be a table, got {doc[key]!r}")
    return doc[key]


def _check_keys(table: dict, allowed: tuple[str, ...], prefix: str, src: str,
                what: str = "key") -> None:
    for key in table:
        if key not in allowed:
            raise ParameterError(src, f"{prefix}.{key}" if prefix else key,
                                 f"unknown {what} (allowed: {', '.join(allowed)})")


def _initial(table: dict, src: str) -> OperatingPoint:
    _check_keys(table, INITIAL_KEYS, "initial", src)
    for key in INITIAL_KEYS:
        if key not in table and key not in INITIAL_OPTIONAL:
            raise ParameterError(src, f"initial.{key}", "is missing")
    gear = table["gear"]
    if isinstance(gear, bool) or not isinstance(gear, int) or gear < 0:
        raise ParameterError(src, "initial.gear", f"must be an integer >= 0 (0 = neutral), "
                             f"got {gear!r}")
    closed = table["clutch_closed"]
    if not isinstance(closed, bool):
        raise ParameterError(src, "initial.clutch_closed", f"must be true or false, got "
                             f"{closed!r}")
    # ranges of the matching plant signals bound the operating point
    quantities = {key: _quantity(table[key], sig.unit, f"initial.{key}", src, sig)
                  for key, sig in (("vehicle_speed", S.output_signal("vehicle_speed")),
                                   ("engine_speed", S.output_signal("engine_speed")),
                                   ("throttle", S.input_signal("throttle")),
                                   ("line_pressure", S.output_signal("line_pressure")))
                  if key in table}
    return OperatingPoint(gear=gear, clutch_closed=closed, **quantities)


def _unit_factor(unit: Any, si_unit: str, key: str, src: str) -> float:
    if not isinstance(unit, str) or UNITS.get(unit, ("",))[0] != si_unit:
        allowed = [u for u, (si, _) in UNITS.items() if si == si_unit and u]
        raise ParameterError(src, key, f"unit {unit!r} is not a unit of {si_unit} "
                             f"(allowed: {', '.join(allowed)})")
    return UNITS[unit][1]


def _finite(v: Any, key: str, src: str, label: str = "") -> float:
    """A finite TOML int or float (booleans are ints in Python, so excluded by hand)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ParameterError(src, key, f"{label}must be a number, got {v!r}")
    if not math.isfinite(v):
        raise ParameterError(src, key, f"{label}is not finite ({v})")
    return float(v)


def _numbers(raw: Any, key: str, src: str) -> list[float]:
    """A non-empty list of finite numbers."""
    if not isinstance(raw, list) or not raw:
        raise ParameterError(src, key, f"must be a non-empty list of numbers, got {raw!r}")
    return [_finite(v, key, src, f"entry {i} ") for i, v in enumerate(raw)]


def _check_range(values: list[float], factor: float, unit: str, sig: S.Signal, key: str,
                 src: str) -> None:
    """Values in the file's unit must map into the signal's range; the message speaks
    the file's unit."""
    for i, v in enumerate(values):
        if not sig.lo <= v * factor <= sig.hi:
            where = "" if len(values) == 1 else f"entry {i}: "
            raise ParameterError(src, key, f"{where}{v:g} {unit} is outside the range of "
                                 f"{sig.name}, {sig.lo / factor:g} .. {sig.hi / factor:g} "
                                 f"{unit}")


def _quantity(entry: Any, si_unit: str, key: str, src: str,
              sig: S.Signal | None = None) -> float:
    """``{ value = ..., unit = "..." }`` in SI, optionally within a signal's range."""
    if not isinstance(entry, dict):
        raise ParameterError(src, key, f"must be a table {{ value = ..., unit = \"...\" }}, "
                             f"got {entry!r}")
    _check_keys(entry, ("value", "unit"), key, src)
    for part in ("value", "unit"):
        if part not in entry:
            raise ParameterError(src, f"{key}.{part}", "is missing")
    factor = _unit_factor(entry["unit"], si_unit, f"{key}.unit", src)
    value = _finite(entry["value"], f"{key}.value", src)
    if sig is not None:
        _check_range([value], factor, entry["unit"], sig, f"{key}.value", src)
    return value * factor


def _input_table(name: str, entry: Any, src: str) -> InputTable:
    key = f"inputs.{name}"
    if name not in S.INPUT_INDEX:
        raise ParameterError(src, key, "unknown plant input (allowed: "
                             f"{', '.join(s.name for s in S.INPUTS)})")
    sig = S.input_signal(name)
    if not isinstance(entry, dict):
        raise ParameterError(src, key, "must be a table { t = [...], t_unit = \"s\", "
                             f"values = [...], unit = \"...\" }}, got {entry!r}")
    _check_keys(entry, TABLE_KEYS, key, src)
    for part in TABLE_KEYS:
        if part not in entry:
            raise ParameterError(src, f"{key}.{part}", "is missing")
    t_factor = _unit_factor(entry["t_unit"], "s", f"{key}.t_unit", src)
    factor = _unit_factor(entry["unit"], sig.unit, f"{key}.unit", src)
    t = _numbers(entry["t"], f"{key}.t", src)
    values = _numbers(entry["values"], f"{key}.values", src)
    if len(values) != len(t):
        raise ParameterError(src, f"{key}.values", f"has {len(values)} entries but t has "
                             f"{len(t)}")
    for i in range(1, len(t)):
        if t[i] <= t[i - 1]:
            raise ParameterError(src, f"{key}.t", f"must be strictly increasing; entry {i} "
                                 f"({t[i]:g}) follows {t[i - 1]:g}")
    _check_range(values, factor, entry["unit"], sig, f"{key}.values", src)
    return InputTable(name=name, t=np.array(t) * t_factor, values=np.array(values) * factor)


# ---------------------------------------------------------------------------
# Running
# ---------------------------------------------------------------------------


def tick_count(scenario: Scenario, params: PlantParams) -> int:
    """Ticks the scenario runs for (its duration rounded to whole ticks, at least one)."""
    return max(1, round(scenario.duration / params.plant.tick))


def input_schedule(scenario: Scenario, plant: Plant, n_ticks: int) -> np.ndarray:
    """Inputs for every tick, (n_ticks, len(INPUTS)): the plant's own values (after
    initialize) for unlisted inputs, each table sampled at the start of its tick
    (a zero-order hold, as a controller's command would be)."""
    t = np.arange(n_ticks) * plant.tick
    u = np.tile(plant.u, (n_ticks, 1))
    for table in scenario.inputs:
        u[:, S.INPUT_INDEX[table.name]] = table(t)
    return u


def run_scenario(scenario: Scenario, params: PlantParams,
                 on_progress: Callable[[int], Any] | None = None,
                 substeps: int | None = None) -> ScenarioResult:
    """Initialize a plant at the scenario's operating point and play its inputs.

    on_progress(n) is called after every chunk with the number of ticks it advanced;
    substeps overrides the parameter file's substeps per tick (faster offline runs).
    """
    plant = Plant(params, substeps)
    try:
        plant.initialize(scenario.initial)
    except PlantStateError as err:
        raise ParameterError(scenario.source, "initial", str(err)) from err
    n_ticks = tick_count(scenario, params)
    u = input_schedule(scenario, plant, n_ticks)
    y = np.zeros((n_ticks, len(S.OUTPUTS)))
    log.info("%s: %d ticks", scenario.source, n_ticks)
    plant.play(u[:0], y[:0])     # load the compiled kernel before the clock starts
    start = time.perf_counter()
    for a in range(0, n_ticks, PROGRESS_TICKS):
        b = min(n_ticks, a + PROGRESS_TICKS)
        plant.play(u[a:b], y[a:b])
        if on_progress is not None:
            on_progress(b - a)
    wall = time.perf_counter() - start
    plant.terminate()
    return ScenarioResult(scenario=scenario, outputs=y, inputs=u, wall_time=wall)
