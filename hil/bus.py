"""The one place a CAN bus is built: python-can's ``can.Bus(**config)``.

Every python-can interface works unchanged (socketcan, virtual, udp_multicast, pcan,
vector, kvaser, ...), and so do python-can's configuration file (``~/.can``) and
environment variables (CAN_INTERFACE, CAN_CHANNEL, CAN_BITRATE): what the command
line leaves out, python-can fills in. The server receives the bus object (dependency
injection), so tests hand it a virtual bus.
"""

from __future__ import annotations

import argparse
import logging
import re
from typing import Any

import can
from can.util import cast_from_string

from hil.errors import BusOpenError

log = logging.getLogger(__name__)

VIRTUAL_RX_QUEUE = 10000    # frames; python-can's virtual default is unbounded


def bus_config(interface: str | None, channel: str | None, fd: bool,
               bitrate: int | None = None, data_bitrate: int | None = None,
               extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Keyword arguments for can.Bus; None values are left to python-can's config."""
    cfg: dict[str, Any] = {"fd": fd}
    if interface:
        cfg["interface"] = interface
    if channel:
        cfg["channel"] = channel
    if bitrate:
        cfg["bitrate"] = bitrate
    if data_bitrate:
        cfg["data_bitrate"] = data_bitrate
    if interface == "virtual":
        cfg.setdefault("rx_queue_size", VIRTUAL_RX_QUEUE)
    cfg.update(extra or {})
    return cfg


def bus_kwarg(text: str) -> tuple[str, Any]:
    """argparse type of ``--bus-kwargs``: ``KEY=VALUE`` with python-can's own value
    casting (int, float, bool, else str), as python-can's command-line tools take it."""
    m = re.fullmatch(r"([_a-zA-Z][_a-zA-Z0-9]*)=(\S*)", text)
    if m is None:
        raise argparse.ArgumentTypeError(f"{text!r} is not KEY=VALUE (e.g. port=43114, "
                                         "app_name=MyRig, receive_own_messages=False)")
    return m[1], cast_from_string(m[2])


def add_bus_kwargs_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--bus-kwargs", type=bus_kwarg, nargs="+", default=[], metavar="KEY=VALUE",
                   help="more keyword arguments for python-can's can.Bus (interface "
                        "specific: port=43114 for udp_multicast, app_name=... for vector)")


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
