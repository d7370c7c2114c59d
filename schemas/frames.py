"""Rotation conventions shared by every process.

Quaternions are ``(w, x, y, z)``, unit norm. Roll-pitch-yaw ``(r, p, y)`` means
``R = Rz(y) @ Ry(p) @ Rx(r)`` (rotations about the fixed world axes x, then y, then z).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

Vector = Sequence[float] | np.ndarray
"""A vector argument: a sequence of floats or a numpy array."""


def rpy_to_matrix(rpy: Vector) -> np.ndarray:
    """Rotation matrix of roll, pitch, yaw (rad)."""
    r, p, y = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def quat_to_matrix(q: Vector) -> np.ndarray:
    """Rotation matrix of a quaternion (w, x, y, z); normalises it first."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix, with w >= 0 (in floats: this runs
    every QP cycle)."""
    rows = m.tolist() if isinstance(m, np.ndarray) else m
    t = rows[0][0] + rows[1][1] + rows[2][2]
    if t > 0.0:
        s = 2.0 * math.sqrt(t + 1.0)
        q = [0.25 * s, (rows[2][1] - rows[1][2]) / s, (rows[0][2] - rows[2][0]) / s,
             (rows[1][0] - rows[0][1]) / s]
    else:
        i = max(range(3), key=lambda d: rows[d][d])
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + rows[i][i] - rows[j][j] - rows[k][k])
        q = [0.0] * 4
        q[0] = (rows[k][j] - rows[j][k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (rows[j][i] + rows[i][j]) / s
        q[1 + k] = (rows[k][i] + rows[i][k]) / s
    norm = math.sqrt(sum(x * x for x in q))
    sign = 1.0 if q[0] >= 0.0 else -1.0
    return np.array([sign * x / norm for x in q])


def rotation_vector_to_matrix(v: Vector) -> np.ndarray:
    """Rotation matrix of a rotation vector (axis times angle, rad), by Rodrigues' formula
    (scalar arithmetic: this runs every control cycle on 3 numbers)."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-12:
        return np.array([[1.0, -z, y], [z, 1.0, -x], [-y, x, 1.0]])
    s, c = math.sin(angle), math.cos(angle)
    x, y, z = x / angle, y / angle, z / angle
    t = 1.0 - c
    return np.array([
        [c + t * x * x, t * x * y - s * z, t * x * z + s * y],
        [t * x * y + s * z, c + t * y * y, t * y * z - s * x],
        [t * x * z - s * y, t * y * z + s * x, c + t * z * z],
    ])


def matrix_to_rotation_vector(m: np.ndarray) -> np.ndarray:
    """Rotation vector (axis times angle) of a rotation matrix."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = m.tolist()
    cos = min(max((m00 + m11 + m22 - 1.0) / 2.0, -1.0), 1.0)
    angle = math.acos(cos)
    ax, ay, az = m21 - m12, m02 - m20, m10 - m01
    if angle < 1e-9:
        return np.array([ax / 2.0, ay / 2.0, az / 2.0])
    if math.pi - angle < 1e-6:
        _, x, y, z = matrix_to_quat(m)
        return np.array([x, y, z]) / np.linalg.norm([x, y, z]) * angle
    f = angle / (2.0 * math.sin(angle))
    return np.array([ax * f, ay * f, az * f])


def skew(v: Vector) -> np.ndarray:
    """The cross-product matrix of v: skew(v) @ w == cross(v, w)."""
    x, y, z = v.tolist() if isinstance(v, np.ndarray) else (float(a) for a in v)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product (numpy's is slow for small arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(a.shape if a.shape == b.shape else np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def vec3(v: Vector) -> tuple[float, float, float]:
    """A 3-vector as a tuple of floats (the form messages carry)."""
    return (float(v[0]), float(v[1]), float(v[2]))


def quat4(q: Vector) -> tuple[float, float, float, float]:
    """A quaternion (w, x, y, z) as a tuple of floats."""
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def base_rotation(heading: float, tilt: Vector) -> np.ndarray:
    """A module base's orientation in the world: the ground's ``tilt`` (roll, pitch, rad: about
    the base's own x and y) under its ``heading`` (rad, about the world's z). Its direction
    encoders and its cable exit point are in this frame."""
    return rpy_to_matrix((float(tilt[0]), float(tilt[1]), float(heading)))


def rpy_to_matrices(rpy: np.ndarray) -> np.ndarray:
    """n x 3 x 3 rotations of n roll-pitch-yaw rows (:func:`rpy_to_matrix`, vectorised)."""
    rpy = np.asarray(rpy, dtype=float).reshape(-1, 3)
    r, p, y = rpy[:, 0], rpy[:, 1], rpy[:, 2]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack([
        np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=-1),
        np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=-1),
        np.stack([-sp, cp * sr, cp * cr], axis=-1)], axis=1)


def base_rotations(headings: np.ndarray, tilts: np.ndarray) -> np.ndarray:
    """n x 3 x 3 base orientations of n headings (rad) and n tilts (roll, pitch; rad):
    :func:`base_rotation`, vectorised."""
    headings = np.asarray(headings, dtype=float).reshape(-1)
    tilts = np.asarray(tilts, dtype=float).reshape(-1, 2)
    return rpy_to_matrices(np.column_stack([tilts, headings]))


def exit_point(base: Vector, rotation: np.ndarray, exit: Vector) -> np.ndarray:
    """A module's cable exit point in the world, ``base + R exit``: its base's position
    (world), its base's orientation ``R`` (:func:`base_rotation`) and its ``exit`` in its
    base's frame. Over n modules at once: n x 3 bases, n x 3 x 3 rotations, n x 3 exits."""
    rotation = np.asarray(rotation, dtype=float)
    exit_ = np.asarray(exit, dtype=float)
    if rotation.ndim == 3:
        return np.asarray(base, dtype=float) + np.einsum("nij,nj->ni", rotation, exit_)
    return np.asarray(base, dtype=float) + rotation @ exit_


def base_of(anchor: Vector, rotation: np.ndarray, exit: Vector) -> np.ndarray:
    """The inverse of :func:`exit_point`: where a module's base stands, ``anchor - R exit``,
    for its exit point ``anchor`` (world)."""
    rotation = np.asarray(rotation, dtype=float)
    exit_ = np.asarray(exit, dtype=float)
    if rotation.ndim == 3:
        return np.asarray(anchor, dtype=float) - np.einsum("nij,nj->ni", rotation, exit_)
    return np.asarray(anchor, dtype=float) - rotation @ exit_


def tilt_from_gravity(accel: Vector) -> tuple[float, float]:
    """The (roll, pitch) of a base at rest from what its accelerometer reads (the reaction to
    gravity, in the base's frame: ``R' (0, 0, g)``)."""
    ax, ay, az = (float(a) for a in accel)
    return math.atan2(ay, az), math.atan2(-ax, math.hypot(ay, az))
