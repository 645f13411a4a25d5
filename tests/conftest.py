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
