"""The structure matrix of the payload and the selection of controlled rows.

``J = [u_1 .. u_n ; r_1 x u_1 .. r_n x u_n]`` with ``u_i`` the unit vector from the attachment
point ``p + R b_i`` toward the cable's exit point ``a_i`` and ``r_i = R b_i`` (from the COM), so
that the wrench on the payload is ``W = J T`` and a positive tension pulls toward the module.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from schemas.frames import Vector, cross
from schemas.rig import DOF_NAMES, DOF_PRESETS

MIN_CABLE_LENGTH = 1e-6


class GeometryError(ValueError):
    """Geometry the structure matrix cannot be built from (coincident points, bad shapes)."""


def cable_vectors(
    anchors: np.ndarray, attachments: np.ndarray, position: Vector,
    rotation: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per cable: unit vector ``u`` (n x 3), lever arm ``r = R b`` (n x 3) and length (n)."""
    anchors = np.asarray(anchors, dtype=float)
    attachments = np.asarray(attachments, dtype=float)
    if anchors.ndim != 2 or anchors.shape[1] != 3 or attachments.shape != anchors.shape:
        raise GeometryError(f"anchors {anchors.shape} and attachments {attachments.shape} "
                            "must both be n x 3")
    rotation = np.asarray(rotation, dtype=float)
    if rotation.shape != (3, 3):
        raise GeometryError(f"rotation must be 3 x 3, got {rotation.shape}")
    levers = attachments @ rotation.T
    spans = anchors - (np.asarray(position, dtype=float) + levers)
    lengths = np.linalg.norm(spans, axis=1)
    short = np.flatnonzero(lengths < MIN_CABLE_LENGTH)
    if short.size:
        raise GeometryError(f"cable {int(short[0])}: exit point coincides with attachment point")
    return spans / lengths[:, None], levers, lengths


def structure_matrix(
    anchors: np.ndarray, attachments: np.ndarray, position: Vector,
    rotation: np.ndarray,
) -> np.ndarray:
    """The 6 x n structure matrix at payload pose (``position`` of the COM, ``rotation``).

    ``anchors`` are the cables' exit points (world frame) and ``attachments`` the attachment
    points relative to the COM (payload frame), both n x 3.
    """
    units, levers, _ = cable_vectors(anchors, attachments, position, rotation)
    return structure_matrix_from_units(units, levers)


def structure_matrix_from_units(units: np.ndarray, levers: np.ndarray) -> np.ndarray:
    """The 6 x n structure matrix from measured unit vectors and world-frame lever arms."""
    return np.vstack([units.T, cross(levers, units).T])


def controlled_rows(dof: str | Sequence[str] | Sequence[int]) -> tuple[int, ...]:
    """Row indices of the controlled degrees of freedom: a preset (``planar-xz``,
    ``point-xyz``, ``6dof``), names from ``x y z rx ry rz``, or indices."""
    if isinstance(dof, str):
        try:
            return DOF_PRESETS[dof]
        except KeyError:
            raise ValueError(f"unknown dof preset {dof!r}; use {', '.join(DOF_PRESETS)}") from None
    rows = []
    for d in dof:
        if isinstance(d, str):
            if d not in DOF_NAMES:
                raise ValueError(f"unknown degree of freedom {d!r}; use {', '.join(DOF_NAMES)}")
            rows.append(DOF_NAMES.index(d))
        elif 0 <= int(d) < 6:
            rows.append(int(d))
        else:
            raise ValueError(f"row index {d} is outside 0..5")
    if len(set(rows)) != len(rows):
        raise ValueError("a degree of freedom is repeated")
    return tuple(sorted(rows))
