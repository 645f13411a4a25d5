"""Golden outputs reproduce bit for bit (see record.py: what they are, how to
regenerate them on purpose). Tolerance: none, every float64 must be identical."""

from __future__ import annotations

import numpy as np
import pytest

from record import cases, path_of


def first_difference(name: str, key: str, got: np.ndarray, want: np.ndarray) -> str:
    bad = np.argwhere(~((got == want) | (np.isnan(got) & np.isnan(want))))
    row = tuple(int(i) for i in bad[0])
    return (f"{name}.{key}: {len(bad)} values differ, first at {row}: "
            f"{got[row]!r} != golden {want[row]!r}")


@pytest.mark.parametrize("name", list(cases()))
def test_reproduces_golden_bit_for_bit(name):
    golden = np.load(path_of(name))
    got = cases()[name]()
    assert sorted(got) == sorted(golden.files)
    for key in golden.files:
        want = golden[key]
        assert got[key].shape == want.shape, f"{name}.{key}: shape {got[key].shape}"
        same = (got[key] == want) | (np.isnan(got[key]) & np.isnan(want))
        assert same.all(), first_difference(name, key, got[key], want)
