"""``amt-hil calibrate-sync`` rewrites exactly the cone_friction entry and nothing else."""

from __future__ import annotations

import datetime
import os
import re
from importlib import resources
from pathlib import Path

import pytest

from hil.cli import main
from hil.commands.calibrate_sync import rewrite_cone_friction
from plant.errors import ParameterError
from plant.params import load_params, parse_params
from plant.sync_calibration import reference_sync_time

DAY = datetime.date(2024, 5, 17)
NOTE = "; calibrated by amt-hil calibrate-sync to sync_time_targets on "
LINE = re.compile(r"^cone_friction = \{ values = \[([^\]]*)\]", re.MULTILINE)

jit_only = pytest.mark.skipif(
    os.environ.get("NUMBA_DISABLE_JIT") == "1",
    reason="a calibration simulates some 20 reference shifts: ~10 s interpreted")


@pytest.fixture(scope="module")
def shipped_text() -> str:
    return resources.files("plant.data").joinpath("sportscar.toml").read_bytes().decode()


def _changed_lines(a: str, b: str) -> list[int]:
    la, lb = a.splitlines(keepends=True), b.splitlines(keepends=True)
    assert len(la) == len(lb)
    return [i for i, (x, y) in enumerate(zip(la, lb)) if x != y]


def _line_of(text: str, prefix: str) -> int:
    return next(i for i, ln in enumerate(text.splitlines()) if ln.startswith(prefix))


def _scaled(text: str, factor: float) -> str:
    """text with every cone_friction value multiplied (a miscalibrated file)."""
    m = LINE.search(text)
    values = [float(v) * factor for v in m.group(1).split(",")]
    new = ", ".join(f"{v:.6g}" for v in values)
    return text[:m.start(1)] + new + text[m.end(1):]


# --- the rewrite ----------------------------------------------------------------------


def test_rewrite_changes_only_the_cone_friction_line(shipped_text):
    old = parse_params(shipped_text).transmission.cone_friction
    new_values = [old[0], 0.081234, 0.07, 0.05, 0.045, 0.0812345678, 0.05]
    text = rewrite_cone_friction(shipped_text, new_values, DAY)
    assert _changed_lines(shipped_text, text) == [_line_of(shipped_text, "cone_friction =")]
    line = text.splitlines()[_line_of(text, "cone_friction =")]
    assert line.startswith("cone_friction = { values = [0.1, 0.081234, 0.07, 0.05, 0.045, "
                           "0.081235, 0.05], unit = \"1\", source = \"")
    assert line.endswith(f"{NOTE}2024-05-17\" }}")
    loaded = parse_params(text).transmission.cone_friction
    assert loaded == [0.1, 0.081234, 0.07, 0.05, 0.045, 0.081235, 0.05]


def test_rewrite_replaces_an_earlier_note_instead_of_stacking(shipped_text):
    once = rewrite_cone_friction(shipped_text, [0.1] * 7, DAY)
    twice = rewrite_cone_friction(once, [0.1] * 7, datetime.date(2025, 1, 2))
    line = twice.splitlines()[_line_of(twice, "cone_friction =")]
    assert line.count("calibrated by") == 1
    assert line.endswith(f"{NOTE}2025-01-02\" }}")


def test_rewrite_keeps_unit_comments_and_line_endings():
    text = ("# head\r\n[transmission]\r\n"
            "cone_friction = { values = [10, 10.0], unit = \"%\", source = 'a \"b\"' } # keep\r\n"
            "cone_friction_static_ratio = { value = 1.2, source = \"x\" }\r\n"
            "[other]\r\ncone_friction = { values = [1], source = \"not this one\" }\r\n")
    new = rewrite_cone_friction(text, [0.1, 0.123456789], DAY)
    assert new == ("# head\r\n[transmission]\r\n"
                   "cone_friction = { values = [10, 12.346], unit = \"%\", source = "
                   f"\"a \\\"b\\\"{NOTE}2024-05-17\" }} # keep\r\n"
                   "cone_friction_static_ratio = { value = 1.2, source = \"x\" }\r\n"
                   "[other]\r\ncone_friction = { values = [1], source = \"not this one\" }\r\n")


def test_rewrite_without_entry_names_the_key():
    with pytest.raises(ParameterError) as err:
        rewrite_cone_friction("[transmission]\nx = 1\n", [0.1], DAY, "f.toml")
    assert str(err.value) == ("f.toml: transmission.cone_friction: no `cone_friction = "
                              "{ values = [...], ... }` entry in [transmission] to rewrite")


def test_bad_tolerance_stops_with_exit_2_before_simulating(tmp_path, capsys):
    out = tmp_path / "new.toml"
    assert main(["calibrate-sync", "--out", str(out), "--tolerance-ms", "0"]) == 2
    assert capsys.readouterr().err == ("amt-hil calibrate-sync: error: command line: "
                                       "--tolerance-ms: value 0.0 must be > 0\n")
    assert not out.exists()


def test_missing_params_file_stops_with_exit_2(tmp_path, capsys):
    missing = tmp_path / "missing.toml"
    assert main(["calibrate-sync", "--params", str(missing), "--out",
                 str(tmp_path / "new.toml")]) == 2
    assert f"{missing}: <file>: cannot be read" in capsys.readouterr().err


# --- the command (simulates reference shifts) ---------------------------------------


@jit_only
def test_cli_calibrates_a_miscalibrated_file(tmp_path, shipped_text, capsys):
    src = tmp_path / "off.toml"
    src.write_bytes(_scaled(shipped_text, 1.5).encode())
    out = tmp_path / "sub" / "new.toml"
    assert main(["calibrate-sync", "--params", str(src), "--out", str(out)]) == 0
    before, after = src.read_bytes().decode(), out.read_bytes().decode()
    assert _changed_lines(before, after) == [_line_of(before, "cone_friction =")]
    params = load_params(out)
    targets = params.transmission.sync_time_targets
    times = [reference_sync_time(params, g) for g in range(1, len(targets) + 1)]
    assert times == pytest.approx(targets, abs=0.002)
    printed = capsys.readouterr().out
    assert re.search(r"^  1-2       90\.0 +\d+\.\d\d +\d+\.\d\d +0\.\d+ -> 0\.\d+ \(gear 2\)",
                     printed, re.MULTILINE)
    assert printed.endswith(f"-> {out}\n")


def test_cli_unreachable_target_exits_2_naming_the_gear(tmp_path, shipped_text, capsys):
    text = shipped_text.replace("sync_time_targets = { values = [90, 80, 70, 65, 60, 55]",
                                "sync_time_targets = { values = [900, 80, 70, 65, 60, 55]")
    assert text != shipped_text
    src = tmp_path / "slow.toml"
    src.write_text(text)
    out = tmp_path / "new.toml"
    assert main(["calibrate-sync", "--params", str(src), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert re.fullmatch(r"amt-hil calibrate-sync: error: upshift 1-2: sync_time_targets\[0\] "
                        r"= 900\.0 ms cannot be reached by the cone of gear 2: cone_friction "
                        r"at its lower limit 0\.02 still gives \d+\.\d ms\n", err)
    assert not out.exists()
    assert Path(src).read_text() == text
