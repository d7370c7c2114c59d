"""Edit a rig file in place, keeping its comments and layout (tomlkit round-trips TOML): the
settings a bring-up tool found put into one module's ``[[modules]]`` table, with the diff."""

from __future__ import annotations

import difflib
from collections.abc import Mapping
from pathlib import Path

import tomlkit
from tomlkit.items import AoT, Table

from schemas.rigfile import rig_from_dict


def _module_table(doc: tomlkit.TOMLDocument, path: Path, module_id: str) -> Table:
    modules = doc.get("modules")
    if not isinstance(modules, AoT):
        raise ValueError(f"{path}: no [[modules]] tables")
    for table in modules:
        if table.get("id") == module_id:
            return table
    raise ValueError(f"{path}: no [[modules]] table with id = {module_id!r}")


def set_module_settings(path: str | Path, module_id: str,
                        values: Mapping[str, str | float]) -> tuple[str, str]:
    """The rig file's text with ``values`` set in module ``module_id``'s table (existing keys
    replaced where they stand, new ones appended to the table, everything else as it was),
    and the unified diff from the file as it is. The new text must still be a valid rig (a
    RigError naming the setting if not); nothing is written."""
    path = Path(path)
    before = path.read_text()
    doc = tomlkit.parse(before)
    table = _module_table(doc, path, module_id)
    for key, value in values.items():
        table[key] = value
    after = tomlkit.dumps(doc)
    rig_from_dict(tomlkit.parse(after).unwrap(), str(path))
    diff = "".join(difflib.unified_diff(before.splitlines(keepends=True),
                                        after.splitlines(keepends=True),
                                        str(path), f"{path} (new)"))
    return after, diff


def write_module_settings(path: str | Path, module_id: str,
                          values: Mapping[str, str | float]) -> str:
    """Set ``values`` in module ``module_id``'s table of the rig file and write it (whole, by
    a rename: never half written); the diff."""
    path = Path(path)
    after, diff = set_module_settings(path, module_id, values)
    temporary = path.with_name(f".{path.name}.new")
    temporary.write_text(after)
    temporary.replace(path)
    return diff
