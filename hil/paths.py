"""Where the shipped bus contract lives: ``dbc/powertrain.dbc`` and its E2E sidecar.

The DBC is the contract between the plant, the ECU, the TCU and the test bench, so
it lives in the repository's top-level ``dbc/`` folder (next to ``hil/``), not inside
a package. The paths are resolved relative to this file (``hil/../dbc``), which is
the repository tree for a source checkout and for the editable install the README
uses (``pip install -e .``): an editable install imports ``hil`` from the
repository, so ``hil/..`` is the checkout and no package data is needed.

A regular (non-editable) wheel contains only the packages, not ``dbc/``; there the
returned path does not exist and every command taking ``--dbc`` reports it as a
missing file (pass ``--dbc FILE`` explicitly).
"""

from __future__ import annotations

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
DBC_DIR = REPO_ROOT / "dbc"
DEFAULT_DBC_NAME = "powertrain.dbc"


def default_dbc() -> Path:
    """The shipped bus contract, ``<repository>/dbc/powertrain.dbc``."""
    return DBC_DIR / DEFAULT_DBC_NAME


def e2e_sidecar(dbc: str | Path) -> Path:
    """The E2E sidecar of a DBC: ``<dbc stem>.e2e.toml`` in the DBC's folder."""
    p = Path(dbc)
    return p.with_name(p.stem + ".e2e.toml")

