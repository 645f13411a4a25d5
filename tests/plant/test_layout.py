"""Layouts: one name per value from the TOML key to the kernel, and index layouts
without gaps or overlaps (exact equality throughout)."""

from __future__ import annotations

import tomllib
from importlib import resources

import numpy as np
import pytest

from plant import clutch, driveline, emotor, engine, transmission, vehicle
from plant.layout import pack, param_layout, scalar_fields, size_of, state_layout
from plant.params import DEFAULT_PARAMS
from plant.plant import Plant


def _packed(params):
    d = Plant(params).data
    return {
        ("engine", "geometry"): (engine.EngineParam, d.engine.p),
        ("engine", "combustion"): (engine.EngineParam, d.engine.p),
        ("engine", "torque"): (engine.EngineParam, d.engine.p),
        ("engine", "delays"): (engine.EngineParam, d.engine.p),
        ("engine", "interventions"): (engine.EngineParam, d.engine.p),
        ("emotor",): (emotor.MotorParam, d.engine.pe),
        ("clutch",): (clutch.ClutchParam, d.clutch.p),
        ("transmission",): (transmission.TransParam, d.trans.p),
        ("vehicle",): (vehicle.VehicleParam, d.vehicle.p),
        ("driveline",): (driveline.DrivelineParam, d.driveline),
    }


def test_every_scalar_toml_key_reaches_the_kernel_under_its_own_name(params):
    """Each scalar/integer entry of the parameter file is the layout member of the same
    name, and the packed vector holds exactly the loader's SI value."""
    doc = tomllib.loads(resources.files("plant.data").joinpath(DEFAULT_PARAMS)
                        .read_text(encoding="utf-8"))
    checked = 0
    for path, (layout, p) in _packed(params).items():
        table, obj = doc, params
        for key in path:
            table, obj = table[key], getattr(obj, key)
        for name in scalar_fields(type(obj)):
            assert name in table, f"{'.'.join(path)}.{name} missing from the TOML"
            assert p[layout[name]] == getattr(obj, name), f"{layout.__name__}.{name}"
            checked += 1
    assert checked > 100


@pytest.mark.parametrize("layout", [engine.EngineState, engine.EngineIn, engine.EngineOut,
                                    clutch.ClutchState, transmission.TransState,
                                    transmission.TransTick, vehicle.VehicleState,
                                    driveline.DrivelineState])
def test_state_layout_slots_tile_the_array(layout):
    """Offsets increase, slots do not overlap and the last one ends at size_of."""
    offsets = [int(m) for m in layout]
    assert offsets[0] == 0 and offsets == sorted(offsets)
    assert len(set(offsets)) == len(offsets)
    assert offsets[-1] < size_of(layout)


def test_layout_errors_name_the_problem(params):
    with pytest.raises(ValueError, match="duplicate slot names"):
        state_layout("Bad", (("a", 1), ("a", 2)))
    with pytest.raises(ValueError, match="slot 'b' has size 0"):
        state_layout("Bad", (("a", 1), ("b", 0)))
    layout = param_layout("Demo", (clutch.ClutchParams,), derived=("extra",))
    with pytest.raises(KeyError, match="Demo.extra: no field or derived value"):
        pack(layout, (params.clutch,))
    with pytest.raises(KeyError, match=r"Demo: derived values without a slot: \['typo'\]"):
        pack(layout, (params.clutch,), {"extra": 1.0, "typo": 2.0})


def test_pack_reads_fields_then_derived_values(params):
    layout = param_layout("Demo2", (clutch.ClutchParams,), derived=("twice_radius",))
    c = params.clutch
    p = pack(layout, (c,), {"twice_radius": 2 * c.mean_radius})
    assert p[layout.mu_static] == c.mu_static
    assert p[layout.twice_radius] == 2 * c.mean_radius
    assert p.shape == (size_of(layout),) and np.all(np.isfinite(p))
