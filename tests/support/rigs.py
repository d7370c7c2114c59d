"""The shipped rigs and the values tests expect, read from the rig itself."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Any

from schemas.rig import GRAVITY, Rig

ROOT = Path(__file__).resolve().parent.parent.parent
RIGS = ROOT / "deploy" / "rigs"
PAPER_RIG = RIGS / "paper-planar4.toml"
SPATIAL_RIG = RIGS / "spatial-box8.toml"


def rig_data(path: Path = PAPER_RIG) -> dict[str, Any]:
    """A shipped rig file as the TOML data it holds, to change and validate anew with
    ``rig_from_dict`` (a fresh copy each call)."""
    return tomllib.loads(path.read_text())


def weight(rig: Rig) -> float:
    """The payload's weight, N."""
    return rig.payload.mass * GRAVITY


def tension_range(rig: Rig, module_id: str) -> float:
    """A module's ``Tmax - Tmin``, N."""
    spec = rig.module(module_id)
    return spec.t_max - spec.t_min


def patched(rig: Rig, section: str, **changes: Any) -> Rig:
    """A copy of ``rig`` with fields of one of its sections (``safety``, ``control``,
    ``payload``...) changed: ``patched(rig, "safety", ramp_in=1.0)``."""
    return dataclasses.replace(rig, **{section: dataclasses.replace(getattr(rig, section),
                                                                    **changes)})


def held_current(rig: Rig, tension: float, module: int = 0) -> float:
    """The motor current (A) that balances ``tension`` on a still drum of the rig's module
    ``module``: what a synthetic frame reports for its load cell's tension to agree with the
    motor's current (the agent checks one against the other, issue 34)."""
    return tension / rig.modules[module].drive.newtons_per_amp()
