"""The house's import rules (docs/design.md, Layout), read from the source with ``ast``: the
process packages import ``schemas``, ``runtime`` and themselves; ``runtime`` imports ``schemas``;
``schemas`` imports none of ours and no zenoh, threads, asyncio or cryptography; nothing imports
the umbrella; and the controller never reads the simulator's settings."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from tests.conftest import ROOT

PACKAGES = ("agents", "coordinator", "sim", "runtime", "schemas", "co3mandr")
ALLOWED = {
    "agents": {"agents", "schemas", "runtime"},
    "coordinator": {"coordinator", "schemas", "runtime"},
    "sim": {"sim", "schemas", "runtime"},
    "runtime": {"runtime", "schemas"},
    "schemas": {"schemas"},
    "co3mandr": set(PACKAGES),
}
IMPURE = ("zenoh", "threading", "asyncio", "cryptography", "concurrent", "socket", "can")
"""What the pure contract may not import: I/O, threads and the libraries that do them."""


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
                elif package == "schemas" and top in IMPURE:
                    out.append(f"{path.relative_to(root)}:{line}: imports {name} (schemas is "
                               "pure: no zenoh, threads, asyncio, sockets or cryptography)")
    return out


def test_the_process_packages_import_only_schemas_runtime_and_themselves() -> None:
    assert violations(ROOT) == []


def test_a_broken_rule_is_named(tmp_path: Path) -> None:
    for package in PACKAGES:
        (tmp_path / package).mkdir()
    (tmp_path / "agents" / "bad.py").write_text("import os\nfrom coordinator.qp import x\n")
    (tmp_path / "runtime" / "up.py").write_text("from agents.core import AgentCore\n")
    (tmp_path / "schemas" / "worse.py").write_text("import co3mandr.cli\nimport zenoh\n")
    assert violations(tmp_path) == [
        "agents/bad.py:2: imports coordinator.qp (agents imports only agents, runtime, "
        "schemas)",
        "runtime/up.py:1: imports agents.core (runtime imports only runtime, schemas)",
        "schemas/worse.py:1: imports co3mandr.cli (schemas imports none of the others)",
        "schemas/worse.py:2: imports zenoh (schemas is pure: no zenoh, threads, asyncio, "
        "sockets or cryptography)",
    ]


@pytest.mark.parametrize("package", ["agents", "coordinator"])
def test_the_controller_does_not_know_it_is_simulated(package: str) -> None:
    for path in sorted((ROOT / package).rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        assert ".sim." not in text.replace("schemas.sim", ""), \
            f"{path.relative_to(ROOT)} reads the simulator's settings (rig.sim)"
        assert "SimPose" not in text, f"{path.relative_to(ROOT)} reads the sim's true pose"
