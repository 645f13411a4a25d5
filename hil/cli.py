"""``amt-hil``: the command line. Each subcommand lives in ``hil/commands/<name>.py``."""

from __future__ import annotations

import argparse
import logging
import sys

from hil.commands import calibrate_sync as calibrate_sync_cmd
from hil.commands import compare as compare_cmd
from hil.commands import dbc_info as dbc_info_cmd
from hil.commands import driver as driver_cmd
from hil.commands import ecu as ecu_cmd
from hil.commands import engine as engine_cmd
from hil.commands import serve as serve_cmd
from hil.commands import shift as shift_cmd
from hil.commands import simulate as simulate_cmd
from hil.commands import tcu as tcu_cmd
from hil.commands import vcan_setup as vcan_setup_cmd
from hil.errors import HilError
from plant.errors import PlantError

COMMANDS = (engine_cmd, calibrate_sync_cmd, simulate_cmd, serve_cmd, shift_cmd, compare_cmd,
            ecu_cmd,
            tcu_cmd, driver_cmd, dbc_info_cmd, vcan_setup_cmd)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="amt-hil",
        description="AMT powertrain plant: engine dynamometer, plant simulation, "
                    "CAN HIL server.")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more log output (-v info, -vv debug)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMANDS:
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=(logging.WARNING, logging.INFO, logging.DEBUG)[min(2, args.verbose)],
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except (PlantError, HilError) as err:
        print(f"amt-hil {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
