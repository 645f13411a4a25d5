"""The bus contract ``dbc/powertrain.dbc`` and its E2E sidecar say what the design says.

Loaded by both cantools (strict) and canmatrix, so a tool a partner uses to read the
contract (CANoe-style DBC readers are closer to canmatrix) reads the same file.
"""

from __future__ import annotations

import logging
import tomllib

import canmatrix.formats
import cantools
import pytest

from hil import paths
from hil.busload import message_brs
from plant.units import UNITS

CYCLE_MS = {
    "TCU_Valves": 1, "ECU_Control": 1, "PLANT_Fast": 1,
    "TCU_TorqueRequest": 10, "ECU_TorqueEstimate": 10, "DRIVER_Inputs": 10,
    "PLANT_Hydraulics": 10, "PLANT_Driveline": 10,
    "PLANT_Status": 100,
}
# synchronised lockstep (serve --sync): event frames, no cycle time, no E2E
SYNC = {"TESTER_Step": "TESTER", "PLANT_StepDone": "PLANT", "ECU_StepDone": "ECU",
        "TCU_StepDone": "TCU", "DRIVER_StepDone": "DRIVER"}
SENDER = {
    "TCU_Valves": "TCU", "ECU_Control": "ECU", "PLANT_Fast": "PLANT",
    "TCU_TorqueRequest": "TCU", "ECU_TorqueEstimate": "ECU", "DRIVER_Inputs": "DRIVER",
    "PLANT_Hydraulics": "PLANT", "PLANT_Driveline": "PLANT", "PLANT_Status": "PLANT",
    **SYNC,
}


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(str(paths.default_dbc()), strict=True)


@pytest.fixture(scope="module")
def e2e():
    with open(paths.e2e_sidecar(paths.default_dbc()), "rb") as fh:
        return tomllib.load(fh)


def test_default_paths_point_at_the_repository_dbc_folder():
    assert paths.default_dbc().name == "powertrain.dbc"
    assert paths.default_dbc().parent.name == "dbc"
    assert paths.default_dbc().is_file()
    sidecar = paths.e2e_sidecar(paths.default_dbc())
    assert sidecar == paths.default_dbc().with_name("powertrain.e2e.toml")
    assert sidecar.is_file()


def test_loads_with_cantools_strict(db):
    assert len(db.messages) == 14
    assert sorted(m.name for m in db.messages) == sorted([*CYCLE_MS, *SYNC])


def test_loads_with_canmatrix_without_warnings(caplog):
    caplog.set_level(logging.WARNING)          # root logger
    cm = canmatrix.formats.loadp_flat(str(paths.default_dbc()))
    loud = [f"{r.name} {r.levelname}: {r.getMessage()}" for r in caplog.records
            if r.levelno >= logging.WARNING]
    assert loud == []
    assert len(cm.frames) == 14
    assert sorted(f.name for f in cm.frames) == sorted([*CYCLE_MS, *SYNC])
    assert all(f.is_fd for f in cm.frames)
    assert {f.name: f.cycle_time for f in cm.frames} == {**CYCLE_MS, **dict.fromkeys(SYNC, 0)}


def test_network_attributes_declare_can_fd_500k_5m(db):
    attrs = {k: v.value for k, v in db.dbc.attributes.items()}
    assert attrs == {"BusType": "CAN FD", "Baudrate": 500000, "BaudrateCANFD": 5000000}
    assert db.dbc.attribute_definitions["CANFD_BRS"].default_value == "1"


def test_nodes(db):
    assert [n.name for n in db.nodes] == ["PLANT", "ECU", "TCU", "DRIVER", "TESTER"]


def test_every_message_is_fd_with_brs_and_a_contract_cycle_time(db):
    for m in db.messages:
        assert m.is_fd, m.name
        assert not m.is_extended_frame, m.name
        assert m.dbc.attributes["VFrameFormat"].value == 14, m.name     # StandardCAN_FD
        assert message_brs(db, m), m.name
        if m.name in SYNC:          # event frames: one per step of a synchronised run
            assert "GenMsgCycleTime" not in m.dbc.attributes, m.name
            continue
        assert m.dbc.attributes["GenMsgCycleTime"].value in {1, 10, 100}, m.name
    assert {m.name: m.cycle_time for m in db.messages if m.name not in SYNC} == CYCLE_MS


def test_senders(db):
    assert {m.name: m.senders for m in db.messages} == {k: [v] for k, v in SENDER.items()}
    for m in db.messages:
        assert m.name.startswith(m.senders[0] + "_"), m.name


def test_every_control_message_has_an_e2e_profile2_entry(db, e2e):
    """TCU, ECU and DRIVER frames are protected (the contract); plant frames and the
    synchronised-lockstep frames are not, and keep bytes 0-1 free of signals."""
    control = {m.name for m in db.messages
               if not m.name.startswith("PLANT_") and m.name not in SYNC}
    assert set(e2e) == control
    for m in db.messages:
        if m.name not in control:
            assert min(s.start for s in m.signals) >= 16, m.name
            continue
        entry = e2e[m.name]
        crc = m.get_signal_by_name(entry["crc_signal"])
        counter = m.get_signal_by_name(entry["counter_signal"])
        assert (crc.start, crc.length, crc.byte_order, crc.is_signed) == \
            (0, 8, "little_endian", False), m.name
        assert (counter.start, counter.length, counter.byte_order, counter.is_signed) == \
            (8, 4, "little_endian", False), m.name
        ids = entry["data_ids"]
        assert len(ids) == 16, m.name
        assert all(isinstance(i, int) and 0 <= i <= 255 for i in ids), m.name
        assert len(set(ids)) == 16, m.name      # one data ID per counter value
        assert 1 <= entry["max_delta_counter"] <= 15, m.name


def test_signals_are_intel_and_their_range_fits_the_raw_width(db):
    """Raw range from length and signedness, mapped by scale and offset; the
    declared [min|max] must lie inside (tolerance: 1e-9 relative, float rounding)."""
    for m in db.messages:
        for s in m.signals:
            where = f"{m.name}.{s.name}"
            assert s.byte_order == "little_endian", where
            if s.is_signed:
                raw_lo, raw_hi = -(2 ** (s.length - 1)), 2 ** (s.length - 1) - 1
            else:
                raw_lo, raw_hi = 0, 2 ** s.length - 1
            ends = sorted((raw_lo * s.scale + s.offset, raw_hi * s.scale + s.offset))
            assert s.minimum is not None and s.maximum is not None, where
            assert s.minimum <= s.maximum, where
            assert s.minimum >= ends[0] - 1e-9 * max(1.0, abs(ends[0])), where
            assert s.maximum <= ends[1] + 1e-9 * max(1.0, abs(ends[1])), where


def test_value_tables(db):
    def table(msg, sig):
        return {k: str(v) for k, v in db.get_message_by_name(msg)
                .get_signal_by_name(sig).choices.items()}

    assert table("DRIVER_Inputs", "ShiftRequest") == {0: "None", 1: "Up", 2: "Down"}
    assert table("DRIVER_Inputs", "DriveMode") == {0: "Comfort", 1: "Sport"}
    assert table("PLANT_Hydraulics", "EngagedGear") == {
        0: "Neutral", **{g: f"Gear{g}" for g in range(1, 8)}}
    assert table("TCU_TorqueRequest", "InterventionType") == {
        0: "None", 1: "TorqueLimit", 2: "SpeedTarget"}
    assert table("TESTER_Step", "Node") == {1: "PLANT", 2: "ECU", 3: "TCU", 4: "DRIVER"}
    assert table("TESTER_Step", "Command") == {0: "Step", 1: "Query", 2: "End"}
    for node in ("PLANT", "ECU", "TCU", "DRIVER"):
        assert table(f"{node}_StepDone", "Reply") == {0: "Stepped", 1: "Ready", 2: "Ended"}


def test_every_node_answers_steps_with_the_same_layout(db):
    """One <NODE>_StepDone per node the step frame can address, all laid out alike, so
    a master decodes every answer the same way (hil/sync_step.py)."""
    step = db.get_message_by_name("TESTER_Step")
    nodes = [str(v) for v in step.get_signal_by_name("Node").choices.values()]
    layouts = {n: [(s.name, s.start, s.length, s.is_signed)
                   for s in db.get_message_by_name(f"{n}_StepDone").signals] for n in nodes}
    assert len({tuple(v) for v in layouts.values()}) == 1, layouts
    assert [s[0] for s in layouts["PLANT"]] == ["StepCounter", "Reply", "RxFrames",
                                                "TxFrames", "StepsMissed", "StepsRepeated"]
    assert step.get_signal_by_name("StepCounter").length == 32


def test_every_unit_converts_with_plant_units(db):
    units = {s.unit or "" for m in db.messages for s in m.signals}
    missing = sorted(u for u in units if u not in UNITS)
    assert missing == [], f"DBC units plant.units.UNITS cannot convert: {missing}"
    assert units == {"", "%", "mA", "deg", "rpm", "mm", "Nm", "bar", "km/h", "m/s^2",
                     "s", "ms"}
