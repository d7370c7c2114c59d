"""The house's import rules (docs/design.md, Layout), read from the source with ``ast``: the
process packages import ``schemas``, ``runtime`` and themselves; ``runtime`` imports ``schemas``;
``schemas`` imports none of ours and no zenoh, threads, asyncio or cryptography; nothing imports
the umbrella; and the controller never reads the simulator's settings."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from tests.support.rigs import ROOT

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


def import_graph(root: Path) -> dict[str, set[str]]:
    """Every module of ours and the modules of ours it imports (anywhere in it, a function's
    body and under ``if TYPE_CHECKING:`` too: a circle through a type couples its modules as
    much), by dotted name."""
    modules = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            modules[name] = path
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        found = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                # ``from package import module`` imports the module
                names = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules
                         else node.module for a in node.names]
            else:
                continue
            # a module's own packages are loaded before it: no circle through them
            found |= {n for n in names if n in modules and n != name
                      and not name.startswith(f"{n}.")}
        graph[name] = found
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Each import circle once, as the modules around it from its least name back to it."""
    out: list[list[str]] = []
    seen: set[tuple[str, ...]] = set()

    def walk(start: str, at: str, path: list[str]) -> None:
        for nxt in sorted(graph.get(at, ())):
            if nxt == start:
                key = tuple(sorted(path))
                if key not in seen:
                    seen.add(key)
                    out.append([*path, start])
            elif nxt > start and nxt not in path:
                walk(start, nxt, [*path, nxt])

    for start in sorted(graph):
        walk(start, start, [start])
    return out


def test_no_module_imports_itself_around_a_circle() -> None:
    assert circles(import_graph(ROOT)) == []


def test_an_import_circle_is_named(tmp_path: Path) -> None:
    for package in PACKAGES:
        (tmp_path / package).mkdir()
    (tmp_path / "coordinator" / "a.py").write_text("from coordinator.b import x\n")
    (tmp_path / "coordinator" / "b.py").write_text(
        "def late():\n    import coordinator.a\n")
    (tmp_path / "coordinator" / "c.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from coordinator.a import y\n")
    (tmp_path / "coordinator" / "__init__.py").write_text("from coordinator import d\n")
    (tmp_path / "coordinator" / "d.py").write_text("from coordinator import c\n")
    (tmp_path / "coordinator" / "e.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from coordinator.f import y\n")
    (tmp_path / "coordinator" / "f.py").write_text("from coordinator.e import z\n")
    assert circles(import_graph(tmp_path)) == [
        ["coordinator.a", "coordinator.b", "coordinator.a"],
        ["coordinator.e", "coordinator.f", "coordinator.e"]]


MOST_LINES = 420
"""The most lines a module of the coordinator has: a part near 400 lines with fields for
several concerns is several parts."""


def test_no_coordinator_module_is_over_the_most_lines() -> None:
    long = {str(p.relative_to(ROOT)): n for p in sorted((ROOT / "coordinator").glob("*.py"))
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > MOST_LINES}
    assert long == {}, f"split these by job: {long}"


FIELD = ("co3mandr/bringup", "co3mandr/rig", "co3mandr/runs")
"""The tools a crew runs on a real rig: they load neither the sim nor the bench (a bench
option such as ``--sim`` imports them in its own function, only when asked for)."""


def field_violations(root: Path) -> list[str]:
    """Every module-level import of the sim or the bench in a field tool."""
    out = []
    for folder in FIELD:
        for path in sorted((root / folder).rglob("*.py")):
            tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
            for node in tree.body:
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                    [node.module] if isinstance(node, ast.ImportFrom) and node.module else []
                out += [f"{path.relative_to(root)}:{node.lineno}: imports {n}" for n in names
                        if n.split(".")[0] == "sim" or n.startswith("co3mandr.bench")]
    return out


def test_the_field_tools_do_not_load_the_sim() -> None:
    assert field_violations(ROOT) == []


def test_a_field_tool_loading_the_sim_is_named(tmp_path: Path) -> None:
    (tmp_path / "co3mandr" / "bringup").mkdir(parents=True)
    (tmp_path / "co3mandr" / "bringup" / "tool.py").write_text(
        "from sim.world import true_base_poses\n\ndef bench():\n    import sim.hand\n")
    assert field_violations(tmp_path) == [
        "co3mandr/bringup/tool.py:1: imports sim.world"]


PRIVATE = re.compile(r"\b(core|coordinator|solver|agent|membership|placement|director|"
                     r"allocation|computer|h)\._[a-z]\w*")
"""A test's reach into a private name of the objects it tests."""


def test_no_test_reaches_into_a_private_name() -> None:
    found = [f"{p.name}:{n}: {m.group(0)}" for p in sorted((ROOT / "tests").glob("test_*.py"))
             for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
             if (m := PRIVATE.search(line))]
    assert found == []
