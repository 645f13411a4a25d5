"""Bad command-line values and output paths stop a command at start-up: one line
naming the option and what is allowed, exit code 2, nothing opened or written."""

from __future__ import annotations

import pytest

from hil import cli_values as V
from hil.cli import main
from hil.errors import UsageError


def _fails(capsys, tmp_path, argv, message):
    before = sorted(tmp_path.rglob("*"))
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err == f"amt-hil {argv[0]}: error: command line: {message}\n"
    assert sorted(tmp_path.rglob("*")) == before, "something was written"


@pytest.mark.parametrize("argv, message", [
    (["--duration", "-1"], "--duration: value -1 s out of range (0, 1e+07] s"),
    (["--duration", "0"], "--duration: value 0 s out of range (0, 1e+07] s"),
    (["--duration", "nan"], "--duration: value nan is not a finite number"),
    (["--speed", "inf"], "--speed: value inf is not a finite number"),
    (["--gear", "9"], "--gear: value 9 out of range [0, 7]"),
    (["--log-retention", "-2"], "--log-retention: value -2 out of range [0, 1000000]"),
    (["--realtime-priority", "0"], "--realtime-priority: value 0 out of range [1, 99]"),
])
def test_serve_rejects_bad_values(capsys, tmp_path, argv, message):
    _fails(capsys, tmp_path, ["serve", "--interface", "virtual", "--lockstep", *argv], message)


def test_serve_checks_every_output_path_before_the_run(capsys, tmp_path):
    missing = tmp_path / "no" / "such"
    for option, name, message in (
            ("--log", "t.log", f"{missing}/t.log: directory {missing} does not exist"),
            ("--summary-json", "s.json", f"{missing}/s.json: directory {missing} does not exist"),
            ("--trace", "t.npz", f"{missing}/t.npz: directory {missing} does not exist")):
        _fails(capsys, tmp_path, ["serve", "--interface", "virtual", "--lockstep",
                                  "--duration", "1", option, str(missing / name)],
               f"{option}: {message}")
    _fails(capsys, tmp_path, ["serve", "--interface", "virtual", "--trace",
                              str(tmp_path / "t.csv")],
           f"--trace: {tmp_path}/t.csv: suffix '.csv' not one of .npz")
    _fails(capsys, tmp_path, ["serve", "--interface", "virtual", "--log", str(tmp_path)],
           f"--log: {tmp_path}: suffix '(none)' not one of .asc, .blf, .log")


def test_other_commands_check_their_outputs_and_values(capsys, tmp_path):
    afile = tmp_path / "a_file"
    afile.write_text("x")
    _fails(capsys, tmp_path, ["shift", "--out", str(afile)],
           f"--out: {afile} exists and is not a directory")
    _fails(capsys, tmp_path, ["shift", "--shift-rpm", "-5"],
           "--shift-rpm: value -5 rpm out of range (0, 20000] rpm")
    _fails(capsys, tmp_path, ["compare", "--pedal", "150", "--out", str(tmp_path / "c")],
           "--pedal: value 150 % out of range [0, 100] %")
    _fails(capsys, tmp_path, ["engine", "--out", str(tmp_path / "x" / "e.csv")],
           f"--out: {tmp_path}/x/e.csv: directory {tmp_path}/x does not exist")
    _fails(capsys, tmp_path, ["ecu", "--interface", "virtual", "--duration", "-3"],
           "--duration: value -3 s out of range (0, 1e+07] s")


def test_value_checks_pass_good_values_through(tmp_path):
    assert V.number("--x", 2.5, 0.0, 10.0) == 2.5
    assert V.number("--x", None, 0.0, 1.0) is None
    assert V.integer("--n", 3, 1, 3) == 3
    assert V.output_file("--f", str(tmp_path / "f.log"), {".log"}) == tmp_path / "f.log"
    assert V.output_dir("--d", str(tmp_path / "new" / "deeper")) == tmp_path / "new" / "deeper"
    with pytest.raises(UsageError, match=r"^command line: --x: value 11 out of range"):
        V.number("--x", 11.0, 0.0, 10.0)
