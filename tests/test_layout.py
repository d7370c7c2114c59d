"""The house's import rules (DESIGN.md, Layout), read from the source with ``ast``: the process
packages import only ``schemas`` and themselves, ``schemas`` imports none of them, nothing
imports the umbrella, and the controller never reads the simulator's settings."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from tests.conftest import ROOT

PACKAGES = ("agents", "coordinator", "sim", "schemas", "co3mandr")
ALLOWED = {
    "agents": {"agents", "schemas"},
    "coordinator": {"coordinator", "schemas"},
    "sim": {"sim", "schemas"},
    "schemas": {"schemas"},
    "co3mandr": set(PACKAGES),
}


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
    return found


def violations(root: Path) -> list[str]:
    """Every import that breaks a rule, as ``file:line: imports X (rule)``."""
    out = []
    for package, allowed in ALLOWED.items():
        for path in sorted((root / package).rglob("*.py")):
            for line, name in _imports(path):
                top = name.split(".")[0]
                if top in PACKAGES and top not in allowed:
                    rule = (f"{package} imports only {', '.join(sorted(allowed))}"
                            if package != "schemas" else "schemas imports none of the others")
                    out.append(f"{path.relative_to(root)}:{line}: imports {name} ({rule})")
    return out


def test_the_process_packages_import_only_schemas_and_themselves() -> None:
    assert violations(ROOT) == []


def test_a_broken_rule_is_named(tmp_path: Path) -> None:
    for package in PACKAGES:
        (tmp_path / package).mkdir()
    (tmp_path / "agents" / "bad.py").write_text("import os\nfrom coordinator.qp import x\n")
    (tmp_path / "schemas" / "worse.py").write_text("import co3mandr.cli\n")
    assert violations(tmp_path) == [
        "agents/bad.py:2: imports coordinator.qp (agents imports only agents, schemas)",
        "schemas/worse.py:1: imports co3mandr.cli (schemas imports none of the others)",
    ]


@pytest.mark.parametrize("package", ["agents", "coordinator"])
def test_the_controller_does_not_know_it_is_simulated(package: str) -> None:
    for path in sorted((ROOT / package).rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        assert ".sim." not in text.replace("schemas.sim", ""), \
            f"{path.relative_to(ROOT)} reads the simulator's settings (rig.sim)"
        assert "SimPose" not in text, f"{path.relative_to(ROOT)} reads the sim's true pose"
