"""Module states as the modules of a rig would send them with the payload at a pose."""

from __future__ import annotations

import numpy as np

from coordinator.geometry import cable_vectors
from schemas.messages import ModuleMode, ModuleState
from schemas.rig import Rig

POSE = np.array([0.1, 0.0, 1.0])
"""A pose of the paper rig's payload inside its workspace."""


def states_at(rig: Rig, position: np.ndarray, tension: float = 100.0,
              mode: ModuleMode = ModuleMode.ACTIVE, seq: int = 1) -> list[ModuleState]:
    """Every module's state with the payload at ``position`` (level), each cable at
    ``tension``, its direction measured in its own base's frame."""
    units, _, lengths = cable_vectors(rig.anchors(), rig.attachments_from_com(), position,
                                      np.eye(3))
    return [ModuleState(id=m, seq=seq, mode=mode, tension=tension, tension_cmd=tension,
                        u=tuple(rig.module(m).rotation().T @ units[i]),
                        length=float(lengths[i]), speed=0.0, current=1.0)
            for i, m in enumerate(rig.module_ids)]
