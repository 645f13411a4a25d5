"""Shared fixtures: the default parameter set and the packed engine data."""

from __future__ import annotations

import json
import os
import socket
from types import SimpleNamespace

import pytest

from plant import engine as E
from plant.params import load_params
from plant.units import RPM  # noqa: F401  (the name tests know from here)


@pytest.fixture(scope="session")
def params():
    return load_params()


@pytest.fixture(scope="session")
def data(params):
    return E.pack_engine(params)


@pytest.fixture(autouse=True)
def no_leaked_virtual_channels():
    """Fail a test that leaves a python-can virtual bus open (as python-can's own
    test/conftest.py does): an open bus keeps its channel, and its queue, alive."""
    from can.interfaces import virtual

    before = {ch: len(qs) for ch, qs in virtual.channels.items()}
    yield
    leaked = {ch: len(qs) - before.get(ch, 0) for ch, qs in virtual.channels.items()
              if len(qs) > before.get(ch, 0)}
    assert not leaked, f"virtual buses left open (channel: count): {leaked}"


@pytest.fixture
def udp_group():
    """A multicast group and a UDP port of its own for a cross-process test.

    python-can's udp_multicast sockets bind their port on all addresses, so on Linux
    (IP_MULTICAST_ALL) they also receive every other group joined on this host on
    that port: two runs of these tests at once would hear each other's plants. Child
    processes get the port through python-can's CAN_CONFIG environment variable.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        port = s.getsockname()[1]
    return SimpleNamespace(channel=f"239.74.{os.getpid() % 250}.{port % 250}", port=port,
                           env={**os.environ, "CAN_CONFIG": json.dumps({"port": port})})
