"""Shared fixtures: the default parameter set and the packed engine data."""

from __future__ import annotations

import math

import pytest

from plant import engine as E
from plant.params import load_params

RPM = math.pi / 30.0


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
