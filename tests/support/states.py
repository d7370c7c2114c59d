"""Module states as the modules of a rig would send them with the payload at a pose."""

from __future__ import annotations

import numpy as np

from coordinator.geometry import cable_vectors
from coordinator.placement import Placement
from coordinator.sag import Cables
from coordinator.states import Newest
from schemas import catenary
from schemas.messages import ModuleMode, ModuleState
from schemas.rig import Rig
from schemas.rows import StateRows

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


def read(placement: Placement, states: list[ModuleState]) -> tuple[np.ndarray, Newest]:
    """``states`` (one per module) taken by ``placement``: their rig places and newest."""
    newest = Newest(len(placement.rig.modules))
    rows = StateRows.of(states)
    idx = np.array([placement.index[s.id] for s in states], dtype=np.intp)
    newest.put(idx, rows, 0.0)
    placement.orient(idx, rows.tilt, rows.u)
    return idx, newest


def cables_of(placement: Placement, states: list[ModuleState]) -> Cables:
    """The cables ``placement`` reads from ``states`` (one per module)."""
    return placement.cables(*read(placement, states))


def hanging(chord: np.ndarray, tension: float, weight: float, ea: float
            ) -> tuple[float, np.ndarray, np.ndarray, float]:
    """A cable of ``weight`` (N/m) and ``ea`` spanning ``chord`` (attachment to exit point,
    world) at the pulley-end ``tension``: its unstretched length, its pulley-end tangent, the
    pull on its attachment (world) and its pulley-end tension (found by bisection on the
    length, to the newton)."""
    flat, across = catenary.level(chord[None, :])
    size = float(np.linalg.norm(chord))
    lo, hi = 0.95 * size, 1.05 * size
    for _ in range(60):
        length = 0.5 * (lo + hi)
        h, v = catenary.end_forces(flat[0], chord[2], length, weight, ea)
        lo, hi = (length, hi) if float(np.hypot(h, v)) > tension else (lo, length)
    tangent, pull = catenary.ends(across[0], h, v, weight * length)
    return length, tangent, pull, float(np.hypot(h, v))


def hanging_states(rig: Rig, position: np.ndarray, tensions: np.ndarray
                   ) -> tuple[list[ModuleState], np.ndarray]:
    """Every module's state with the payload at ``position`` (level) and its cable hanging at
    its pulley-end tension ``tensions[i]`` as an elastic catenary of its rig file's cable:
    its direction the pulley end's, its length reading the unstretched length stretched as
    the agent works it out (``L0 (1 + T / EA)``); and the pulls on the payload (n x 3)."""
    units, _, lengths = cable_vectors(rig.anchors(), rig.attachments_from_com(), position,
                                      np.eye(3))
    states, pulls = [], []
    for i, m in enumerate(rig.module_ids):
        spec = rig.module(m)
        length, tangent, pull, pulley = hanging(units[i] * lengths[i], float(tensions[i]),
                                                spec.cable.weight, spec.cable_ea)
        states.append(ModuleState(id=m, seq=1, mode=ModuleMode.ACTIVE, tension=pulley,
                                  tension_cmd=pulley, u=tuple(spec.rotation().T @ tangent),
                                  length=length * (1.0 + pulley / spec.cable_ea), speed=0.0,
                                  current=1.0))
        pulls.append(pull)
    return states, np.array(pulls)
