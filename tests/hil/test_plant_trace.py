"""serve --trace: every tick's outputs and inputs, across block boundaries, and back."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from hil.bus import bus_kwarg
from hil.plant_trace import BLOCK_TICKS, PlantTrace, load_trace
from plant import signals as S


def test_rows_across_a_block_boundary_come_back_exactly(tmp_path):
    tr = PlantTrace()
    n = BLOCK_TICKS + 3
    for k in range(n):
        tr.record(1000.0 + k * 1e-3, np.full(len(S.OUTPUTS), float(k)),
                  np.full(len(S.INPUTS), -float(k)))
    tr.save(tmp_path / "t.npz")
    z = load_trace(tmp_path / "t.npz")
    assert z["outputs"].shape == (n, len(S.OUTPUTS)) and z["inputs"].shape == (n, len(S.INPUTS))
    np.testing.assert_array_equal(z["outputs"][:, 0], np.arange(n))
    np.testing.assert_array_equal(z["inputs"][:, -1], -np.arange(n))
    np.testing.assert_array_equal(z["wall"], 1000.0 + np.arange(n) * 1e-3)
    assert list(z["output_names"]) == [s.name for s in S.OUTPUTS]
    assert list(z["input_names"]) == [s.name for s in S.INPUTS]


def test_an_empty_trace_saves_empty_arrays(tmp_path):
    PlantTrace().save(tmp_path / "e.npz")
    assert load_trace(tmp_path / "e.npz")["outputs"].shape == (0, len(S.OUTPUTS))


def test_bus_kwargs_are_cast_like_python_can_does():
    assert bus_kwarg("port=43114") == ("port", 43114)
    assert bus_kwarg("receive_own_messages=False") == ("receive_own_messages", False)
    assert bus_kwarg("app_name=Rig_1") == ("app_name", "Rig_1")
    with pytest.raises(argparse.ArgumentTypeError, match="KEY=VALUE"):
        bus_kwarg("port")


def test_recording_stops_at_its_limit_with_a_warning(caplog):
    tr = PlantTrace(max_ticks=5)
    with caplog.at_level("WARNING"):
        for k in range(8):
            tr.record(float(k), np.zeros(len(S.OUTPUTS)), np.zeros(len(S.INPUTS)))
    assert tr.rows().shape[0] == 5
    assert [r.message for r in caplog.records] == [
        "plant trace full after 5 ticks: no more rows recorded"]
