"""Shared fixtures: the shipped rigs."""

from __future__ import annotations

from pathlib import Path

import pytest

from schemas.rig import Rig, load_rig

ROOT = Path(__file__).resolve().parent.parent
RIGS = ROOT / "deploy" / "rigs"
PAPER_RIG = RIGS / "paper-planar4.toml"
SPATIAL_RIG = RIGS / "spatial-box8.toml"


@pytest.fixture(scope="session")
def paper_rig() -> Rig:
    return load_rig(PAPER_RIG)


@pytest.fixture(scope="session")
def spatial_rig() -> Rig:
    return load_rig(SPATIAL_RIG)
