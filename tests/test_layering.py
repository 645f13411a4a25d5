"""The package layers (DESIGN.md, Layout): plant imports neither hil nor ecu_tcu, hil
never imports ecu_tcu, and ecu_tcu uses only the plant's public API, never its
packed-array internals. Every import counts, including those inside functions."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("plant", "hil", "ecu_tcu")

FORBIDDEN = {"plant": ("hil", "ecu_tcu"), "hil": ("ecu_tcu",)}
# what a controller may use of the plant; plant.plant only for the lockstep system
PLANT_PUBLIC = {"plant.model", "plant.params", "plant.units", "plant.signals", "plant.errors"}
PLANT_PLANT_NAMES = {"Plant", "OperatingPoint"}


def imports(path: Path, module: str) -> list[tuple[int, str, str | None]]:
    """(line, imported module, imported name or None) of every import in a file;
    relative imports resolved against ``module``; ``from pkg import sub`` gives the
    submodule ``pkg.sub`` when it is one."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name, None) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = module.split(".")
                is_pkg = path.name == "__init__.py"
                anchor = parts[:len(parts) - node.level + (1 if is_pkg else 0)]
                base = ".".join(anchor + ([base] if base else []))
            for a in node.names:
                sub = f"{base}.{a.name}"
                if _is_module(sub):
                    out.append((node.lineno, sub, None))
                else:
                    out.append((node.lineno, base, a.name))
    return sorted(out, key=lambda x: x[0])


def _is_module(dotted: str) -> bool:
    p = ROOT.joinpath(*dotted.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def sources(package: str):
    for path in sorted((ROOT / package).rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        yield path, ".".join(parts)


def _top(module: str) -> str:
    return module.split(".")[0]


def forbidden_layer_imports(package: str) -> list[str]:
    bad = []
    for path, module in sources(package):
        for line, imported, _name in imports(path, module):
            if _top(imported) in FORBIDDEN.get(package, ()):
                bad.append(f"{path.relative_to(ROOT)}:{line}: imports {imported}")
    return bad


def plant_internals_used(package: str = "ecu_tcu") -> list[str]:
    bad = []
    for path, module in sources(package):
        for line, imported, name in imports(path, module):
            if _top(imported) != "plant":
                continue
            where = f"{path.relative_to(ROOT)}:{line}"
            if imported == "plant.plant":
                if name not in PLANT_PLANT_NAMES:
                    bad.append(f"{where}: uses plant.plant{'.' + name if name else ''}")
            elif imported not in PLANT_PUBLIC:
                bad.append(f"{where}: uses {imported}{'.' + name if name else ''}")
    return bad


COMPONENTS = ("engine", "emotor", "clutch", "transmission", "driveline", "vehicle")
ALLOWED_COMPONENT_IMPORTS = {("engine", "emotor")}   # the P1 motor sits on the crank


def component_cross_imports() -> list[str]:
    """Imports of one plant component by another, or of plant.plant by a component."""
    bad = []
    for path, module in sources("plant"):
        me = module.split(".")[-1]
        if me not in COMPONENTS:
            continue
        for line, imported, _name in imports(path, module):
            other = imported.split(".")[1] if imported.startswith("plant.") else ""
            if other == "plant" or (other in COMPONENTS and other != me
                                    and (me, other) not in ALLOWED_COMPONENT_IMPORTS):
                bad.append(f"{path.relative_to(ROOT)}:{line}: imports {imported}")
    return bad


def test_plant_components_do_not_import_each_other():
    """Components share only the foundations and shared vectors below them
    (layout, ledger, signals, ...), so each can be read and changed on its own."""
    assert component_cross_imports() == []


def test_every_package_has_sources():
    for package in PACKAGES:
        assert len(list(sources(package))) > 3, package


@pytest.mark.parametrize("package", ["plant", "hil"])
def test_no_import_of_a_higher_layer(package):
    assert forbidden_layer_imports(package) == []


def test_controllers_use_only_the_plants_public_api():
    assert plant_internals_used() == []


def test_the_checks_see_every_kind_of_import(tmp_path, monkeypatch):
    """The checks themselves: top-level, in-function, relative and from-imports."""
    pkg = tmp_path / "hil"
    (pkg / "commands").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "commands" / "__init__.py").write_text("")
    (pkg / "commands" / "x.py").write_text(
        "import os\n"
        "def run():\n"
        "    from ecu_tcu.system import run_shift\n"
        "    import ecu_tcu.nodes as n\n"
        "from .. import errors\n")
    (pkg / "errors.py").write_text("")
    ctl = tmp_path / "ecu_tcu"
    ctl.mkdir()
    (ctl / "__init__.py").write_text("")
    (ctl / "a.py").write_text(
        "from plant import engine as E\n"
        "from plant.plant import Plant, _tick\n"
        "from plant import units\n"
        "import plant.tables\n"
        "def f():\n"
        "    from plant.model import EngineModel\n")
    plant = tmp_path / "plant"
    plant.mkdir()
    for name in ("__init__", "engine", "plant", "units", "tables", "model"):
        (plant / f"{name}.py").write_text("")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    assert forbidden_layer_imports("hil") == [
        "hil/commands/x.py:3: imports ecu_tcu.system",
        "hil/commands/x.py:4: imports ecu_tcu.nodes"]
    assert plant_internals_used() == [
        "ecu_tcu/a.py:1: uses plant.engine", "ecu_tcu/a.py:2: uses plant.plant._tick",
        "ecu_tcu/a.py:4: uses plant.tables"]
