"""The one place a CAN bus is built: python-can's ``can.Bus(**config)``.

Every python-can interface works unchanged (socketcan, virtual, udp_multicast, pcan,
vector, kvaser, ...), and so do python-can's configuration file (``~/.can``) and
environment variables (CAN_INTERFACE, CAN_CHANNEL, CAN_BITRATE, CAN_CONFIG): what
the command line leaves out, python-can fills in. Every command that opens a bus
(serve, the ecu/tcu/driver nodes, shift --realtime) takes the same options
(:func:`add_bus_options`) and builds its configuration the same way
(:func:`bus_config_from_args`). The server receives the bus object (dependency
injection), so tests hand it a virtual bus.
"""

from __future__ import annotations

import argparse
import logging
import re
from pathlib import Path
from typing import Any

import can
from can.util import cast_from_string, load_config

from hil.errors import BusOpenError

log = logging.getLogger(__name__)

VIRTUAL_RX_QUEUE = 10000    # frames; python-can's virtual default is unbounded

# options of add_bus_options that take a value, by their argparse dest
_VALUE_OPTIONS = ("interface", "channel", "bitrate", "data_bitrate", "bus_config",
                  "bus_context")


def bus_config(interface: str | None, channel: str | None, fd: bool,
               bitrate: int | None = None, data_bitrate: int | None = None,
               extra: dict[str, Any] | None = None, config_file: str | None = None,
               context: str | None = None) -> dict[str, Any]:
    """Keyword arguments for can.Bus; None values are left to python-can's config.

    config_file: a python-can configuration file (the format of ``~/.can``) read
    instead of python-can's default ones; context: its section (python-can's
    ``config_context``, default ``[default]``).
    """
    cfg: dict[str, Any] = {"fd": fd}
    if interface:
        cfg["interface"] = interface
    if channel:
        cfg["channel"] = channel
    if bitrate:
        cfg["bitrate"] = bitrate
    if data_bitrate:
        cfg["data_bitrate"] = data_bitrate
    cfg.update(extra or {})
    if config_file is not None:
        cfg = _with_file(cfg, config_file, context)
    elif context:
        cfg["config_context"] = context
    if cfg.get("interface") == "virtual":
        cfg.setdefault("rx_queue_size", VIRTUAL_RX_QUEUE)
    return cfg


def _with_file(cfg: dict[str, Any], path: str, context: str | None) -> dict[str, Any]:
    """cfg completed from a python-can configuration file (and the environment), as
    python-can would from its default files; can.Bus then reads no other file."""
    if not Path(path).is_file():
        raise BusOpenError(f"python-can configuration file {path} not found")
    try:
        merged = dict(load_config(path=path, config=cfg, context=context))
    except (can.CanError, ValueError, TypeError) as err:
        raise BusOpenError(f"{path}: bad python-can configuration: {err}") from err
    merged["ignore_config"] = True
    return merged


def bus_kwarg(text: str) -> tuple[str, Any]:
    """argparse type of ``--bus-kwargs``: ``KEY=VALUE`` with python-can's own value
    casting (int, float, bool, else str), as python-can's command-line tools take it."""
    m = re.fullmatch(r"([_a-zA-Z][_a-zA-Z0-9]*)=(\S*)", text)
    if m is None:
        raise argparse.ArgumentTypeError(f"{text!r} is not KEY=VALUE (e.g. port=43114, "
                                         "app_name=MyRig, receive_own_messages=False)")
    return m[1], cast_from_string(m[2])


def add_bus_options(p: argparse.ArgumentParser, when: str = "") -> None:
    """The bus options, the same for every command that opens a bus; ``when``
    prefixes their help (e.g. "with --realtime")."""
    pre = f"{when}: " if when else ""
    g = p.add_argument_group("CAN bus", "python-can's can.Bus: what is left out comes from "
                             "python-can's configuration file and environment")
    g.add_argument("--interface", default=None, help=pre + "python-can interface: "
                   "socketcan, virtual, udp_multicast, pcan, vector, ... [python-can config]")
    g.add_argument("--channel", default=None,
                   help=pre + "channel, e.g. vcan0, can0 [python-can config]")
    g.add_argument("--bitrate", type=int, default=None, help=pre + "nominal bit rate, bit/s")
    g.add_argument("--data-bitrate", type=int, default=None,
                   help=pre + "CAN FD data bit rate, bit/s")
    g.add_argument("--fd", action=argparse.BooleanOptionalAction, default=True,
                   help=pre + "open the bus for CAN FD (the shipped DBC needs it) [on]")
    g.add_argument("--bus-kwargs", type=bus_kwarg, nargs="+", default=[], metavar="KEY=VALUE",
                   help=pre + "more keyword arguments for python-can's can.Bus (interface "
                   "specific: port=43114 for udp_multicast, app_name=... for vector)")
    g.add_argument("--bus-config", default=None, metavar="FILE",
                   help=pre + "python-can configuration file to read instead of python-can's "
                   "own (~/.can, ...)")
    g.add_argument("--bus-context", default=None, metavar="SECTION",
                   help=pre + "section of the python-can configuration [default]")


def bus_config_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """can.Bus keyword arguments from the options of :func:`add_bus_options`."""
    return bus_config(args.interface, args.channel, args.fd, args.bitrate, args.data_bitrate,
                      dict(args.bus_kwargs), args.bus_config, args.bus_context)


def bus_options_given(args: argparse.Namespace) -> list[str]:
    """The bus options set on the command line (as spelt there), in option order."""
    given = [f"--{k.replace('_', '-')}" for k in _VALUE_OPTIONS if getattr(args, k) is not None]
    if not args.fd:
        given.append("--no-fd")
    if args.bus_kwargs:
        given.append("--bus-kwargs")
    return given


def bus_argv(args: argparse.Namespace) -> list[str]:
    """The bus options again as command-line words, for a child process."""
    argv = [w for k in _VALUE_OPTIONS if getattr(args, k) is not None
            for w in (f"--{k.replace('_', '-')}", str(getattr(args, k)))]
    if not args.fd:
        argv.append("--no-fd")
    if args.bus_kwargs:
        argv += ["--bus-kwargs", *(f"{k}={v}" for k, v in args.bus_kwargs)]
    return argv


def open_bus(**config: Any) -> can.BusABC:
    """can.Bus(**config), with a clear error naming interface and channel."""
    try:
        bus = can.Bus(**config)
    except (can.CanError, OSError, ValueError, ImportError) as err:
        where = f"interface={config.get('interface', '<from python-can config>')}, " \
                f"channel={config.get('channel', '<from python-can config>')}"
        raise BusOpenError(f"cannot open the CAN bus ({where}): {err}") from err
    log.info("bus open: %s", bus.channel_info)
    return bus
