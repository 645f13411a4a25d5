"""README's promises: the test command CI runs is the one README gives a newcomer."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    head = text.split("## Guide")[0]
    return re.findall(r"```sh\n(.*?)\n```", head, flags=re.S)


def test_readme_starts_with_exactly_two_commands():
    cmds = _readme_commands()
    assert len(cmds) == 2
    assert all("\n" not in c for c in cmds)
    assert all(c.startswith("python3 -m venv .venv && ") for c in cmds)


def test_ci_runs_the_readme_test_command():
    lines = [ln for ln in (ROOT / ".ci/run").read_text().splitlines()
             if ln.strip() and not ln.lstrip().startswith("#")]
    assert lines[-1] == _readme_commands()[1]
