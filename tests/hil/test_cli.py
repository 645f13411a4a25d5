"""The command registry of ``amt-hil``: entry points, broken plugins."""

from __future__ import annotations

from importlib.metadata import EntryPoint

import pytest

from hil import cli

COMMANDS = {"calibrate-sync", "compare", "dbc-info", "driver", "ecu", "engine", "serve",
            "shift", "simulate", "tcu", "vcan-setup"}


def _subcommands(parser) -> dict:
    action = next(a for a in parser._actions if a.dest == "command")
    return action.choices


def test_every_registered_command_loads_and_registers_its_own_name():
    eps = cli.command_entry_points()
    assert {ep.name for ep in eps} == COMMANDS
    subs = _subcommands(cli.build_parser())
    assert set(subs) == COMMANDS
    for name, p in subs.items():
        assert p.get_default("func").__name__ == "run", name     # not the stand-in


def _with(monkeypatch, *extra: EntryPoint) -> None:
    real = [ep for ep in cli.command_entry_points() if ep.name != "vcan-setup"]
    monkeypatch.setattr(cli, "command_entry_points", lambda: [*real, *extra])


@pytest.mark.parametrize("value, why", [
    ("no_such_module_amt_hil", "ModuleNotFoundError: No module named 'no_such_module_amt_hil'"),
    ("json", "AttributeError: module 'json' has no attribute 'register'"),
    ("hil.commands.vcan_setup", "LookupError: hil.commands.vcan_setup.register() added no "
                                "command 'broken'"),
])
def test_a_broken_plugin_is_reported_when_run_and_the_others_still_work(monkeypatch, capsys,
                                                                        value, why):
    _with(monkeypatch, EntryPoint(name="broken", value=value, group=cli.GROUP))
    assert cli.main(["broken", "--anything", "x"]) == 2
    assert capsys.readouterr().err == (f"amt-hil broken: error: command 'broken' cannot be "
                                       f"loaded from {value} ({why})\n")
    assert cli.main(["dbc-info", "--nominal-bitrate", "0"]) == 2   # the others still run
    assert "--nominal-bitrate: value 0 must be > 0" in capsys.readouterr().err
