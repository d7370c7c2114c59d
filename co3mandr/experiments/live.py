"""The live runs' rig: the multi-process rig (:class:`co3mandr.rig.launch.LiveRig`) of a rig file,
or of a copy with only some of its modules."""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Sequence
from pathlib import Path

import tomli_w

from schemas.rig import Rig


def subset(rig: Rig, modules: Sequence[str]) -> Rig:
    """The rig with only ``modules`` (the others' cables detached)."""
    return dataclasses.replace(rig, modules=tuple(rig.module(m) for m in modules))


def subset_file(rig: Rig, modules: Sequence[str], work: Path) -> Path:
    """The rig file with only ``modules``, for the processes (written under ``work``)."""
    data = tomllib.loads(Path(rig.source).read_text(encoding="utf-8"))
    data["modules"] = [m for m in data["modules"] if m["id"] in modules]
    path = work / f"{rig.name}-{len(modules)}.toml"
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    return path
