"""Cables as they hang: Irvine's elastic catenary (Cable Structures, 1981), pure and vectorised.

A cable of unstretched length ``L0``, weight ``w`` per metre (N/m) and axial stiffness ``EA``
(N) hangs in the vertical plane through its two ends. In that plane, ``x`` runs level from
its attachment (the payload's end, the origin) toward its pulley and ``z`` up. The pulley
holds the cable with the force ``(H, V)``: ``H > 0`` level, ``V`` up. The attachment holds it
with ``(-H, W - V)``, ``W = w L0`` the cable's weight. The pulley then stands at

    x = H L0 / EA + (H / w) [asinh(V / H) - asinh((V - W) / H)]
    z = V L0 / EA - W L0 / (2 EA) + (1 / w) [sqrt(H^2 + V^2) - sqrt(H^2 + (V - W)^2)]

(Irvine's (2.28)-(2.29) with the origin at the lower support's end). Both differences are
written below in forms that do not cancel as ``w`` goes to zero. There the cable is the
straight elastic line, ``|(x, z)| = L0 (1 + T / EA)``, to rounding.

- The load cell reads the pulley-end tension ``T_B = sqrt(H^2 + V^2)``.
- The direction encoders see the pulley-end tangent ``(H, V) / T_B``.
- The payload feels ``(H, V - W)`` (in the world ``T_B t_B - W z``). Its tension is
  ``T_A = sqrt(H^2 + (V - W)^2)``.

:func:`span` is the forward use, closed form: from the pulley-end force and ``L0``, where
the pulley stands from the attachment. :func:`end_forces` is the inverse: the end forces
from the two ends and ``L0``, by Newton's method on :func:`span` with its exact Jacobian.
:func:`hang`, :func:`pull_at_attachment` and :func:`pulley_tension` put them in the world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from schemas.units import GRAVITY

TOLERANCE = 1e-9  # m: the inverse's end point error at which it stops
ITERATIONS = 30  # Newton steps of the inverse, at the most (a cold start takes 5-12)
LEAST_H = 1e-6  # N: the least level force (a vertical cable's, kept off zero)
_SERIES = 1e-4  # below this, asinh(d) / d by its series


class CatenaryError(ValueError):
    """A cable the catenary cannot describe: non-finite or impossible inputs, no solution."""


@dataclass(frozen=True, slots=True)
class Cable:
    """A cable's make: its mass per metre (kg/m) and its axial stiffness ``ea`` (E A, N)."""

    mass_per_metre: float = 0.0
    ea: float = 5e4

    @property
    def weight(self) -> float:
        """Its weight per metre, N/m."""
        return self.mass_per_metre * GRAVITY


def _asinhc(d: np.ndarray) -> np.ndarray:
    """``asinh(d) / d``, 1 at 0."""
    small = np.abs(d) < _SERIES
    if not small.any():
        return np.arcsinh(d) / d
    safe = np.where(small, 1.0, d)
    return np.where(small, 1.0 - d * d / 6.0, np.arcsinh(safe) / safe)


def _terms(h: np.ndarray, v: np.ndarray, weight: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(T_B, T_A, r)``: the end tensions, and ``r = D / W`` with
    ``asinh(D) = asinh(V / H) - asinh((V - W) / H)``, ``D = (V T_A - (V - W) T_B) / H^2``.
    Where ``V`` and ``V - W`` share a sign, ``D = W (2V - W) / (V T_A + (V - W) T_B)``
    (no cancellation); else its terms add. A level weightless cable has ``r = 1 / H``."""
    t_b = np.hypot(h, v)
    low = v - weight
    t_a = np.hypot(h, low)
    same = v * low > 0.0
    if same.all():  # every cable's ends pulled the same way up or down (the loop's case)
        return t_b, t_a, (2.0 * v - weight) / (v * t_a + low * t_b)
    with np.errstate(divide="ignore", invalid="ignore"):
        r_same = (2.0 * v - weight) / (v * t_a + low * t_b)
        r_apart = (v * t_a - low * t_b) / (h * h * weight)
    r = np.where(same, r_same, np.where(weight > 0.0, r_apart, 1.0 / t_b))
    return t_b, t_a, r


def _arrays(*values: ArrayLike) -> list[np.ndarray]:
    arrays = [np.asarray(v, dtype=float) for v in values]
    shape = arrays[0].shape
    if all(a.shape == shape for a in arrays):
        return arrays
    return [np.asarray(v, dtype=float) for v in np.broadcast_arrays(*arrays)]


def _shape(h: ArrayLike, v: ArrayLike, length: ArrayLike, weight: ArrayLike, ea: ArrayLike
           ) -> tuple[np.ndarray, ...]:
    """:func:`span`'s ``(x, z)`` and the terms its derivatives take: ``(x, z, H, V, W, T_B,
    T_A, r, L0 / EA, (1 / w) asinh(D), L0)``."""
    h, v, length, w, ea = _arrays(h, v, length, weight, ea)
    h = np.maximum(h, LEAST_H)
    weight = w * length
    t_b, t_a, r = _terms(h, v, weight)
    stretch = length / ea
    arc = length * r * _asinhc(r * weight)  # (1 / w) asinh(D)
    x = h * stretch + h * arc
    z = v * stretch - weight * stretch / 2.0 + length * (2.0 * v - weight) / (t_a + t_b)
    return x, z, h, v, weight, t_b, t_a, r, stretch, arc, length


def span(h: ArrayLike, v: ArrayLike, length: ArrayLike, weight: ArrayLike, ea: ArrayLike
         ) -> tuple[np.ndarray, np.ndarray]:
    """Where the pulley stands from the attachment, ``(x, z)`` in the cable's plane, for the
    pulley's force ``(h, v)`` (N) on a cable of unstretched ``length`` (m), ``weight`` (N/m)
    and ``ea`` (N). Vectorised: each argument a number or an array of one shape."""
    x, z, *_ = _shape(h, v, length, weight, ea)
    return x, z


def span_jacobian(h: ArrayLike, v: ArrayLike, length: ArrayLike, weight: ArrayLike, ea: ArrayLike
                  ) -> tuple[np.ndarray, ...]:
    """:func:`span` and its derivatives: ``(x, z, dx/dH, dx/dV, dz/dH, dz/dV)``."""
    x, z, h, v, weight, t_b, t_a, r, stretch, arc, length = _shape(h, v, length, weight, ea)
    bend = length * r * h * h / (t_a * t_b)  # (1 / w) (V / T_B - (V - W) / T_A)
    cross = -h * length * (2.0 * v - weight) / ((t_a + t_b) * t_a * t_b)
    return x, z, stretch + arc - bend, cross, cross, stretch + bend


def _newton_step(x: np.ndarray, z: np.ndarray, length: np.ndarray, w: np.ndarray,
                 ea: np.ndarray, h: np.ndarray, v: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One Newton step of the inverse from ``(h, v)``: the new ``(H, V)`` and how far the
    pulley stood from ``(x, z)`` before it (m). A step that would turn the level force round
    halves it instead."""
    sx, sz, a, b, c, d = span_jacobian(h, v, length, w, ea)
    ex, ez = x - sx, z - sz
    det = a * d - b * c
    dh = (d * ex - b * ez) / det
    return np.where(h + dh <= 0.0, 0.5 * h, h + dh), v + (a * ez - c * ex) / det, \
        np.hypot(ex, ez)


def end_forces(x: ArrayLike, z: ArrayLike, length: ArrayLike, weight: ArrayLike, ea: ArrayLike,
               guess: tuple[np.ndarray, np.ndarray] | None = None,
               iterations: int = ITERATIONS, tolerance: float = TOLERANCE
               ) -> tuple[np.ndarray, np.ndarray]:
    """The pulley's force ``(H, V)`` on a cable whose pulley stands at ``(x, z)`` from its
    attachment (``x >= 0``), of unstretched ``length``: the inverse of :func:`span`, by
    Newton's method from ``guess`` (the last solution, in a loop) or from the straight line
    (a taut cable) or Irvine's sagging start (a slack one). Raises :class:`CatenaryError` when
    it does not converge."""
    x, z, length, w, ea = _arrays(x, z, length, weight, ea)
    if np.any(~np.isfinite(x) | ~np.isfinite(z)) or np.any(x < 0.0):
        raise CatenaryError(f"end points must be finite with x >= 0, got x={x}, z={z}")
    if np.any(~(length > 0.0)) or np.any(~(ea > 0.0)) or np.any(~(w >= 0.0)):
        raise CatenaryError("a cable needs length > 0, EA > 0 and weight >= 0 "
                            f"(got {length}, {ea}, {w})")
    h, v = _start(x, z, length, w, ea) if guess is None else (
        np.array(guess[0], dtype=float), np.array(guess[1], dtype=float))
    for _ in range(iterations):
        stepped, moved, off = _newton_step(x, z, length, w, ea, h, v)
        if np.all(off <= tolerance):
            return np.maximum(h, LEAST_H), v
        h, v = stepped, moved
    sx, sz = span(h, v, length, w, ea)
    worst = float(np.max(np.hypot(x - sx, z - sz)))
    if worst > 1e3 * tolerance:
        raise CatenaryError(f"the catenary did not converge: {worst:.3g} m off after "
                            f"{iterations} steps")
    return np.maximum(h, LEAST_H), v


def track(x: ArrayLike, z: ArrayLike, length: ArrayLike, weight: ArrayLike, ea: ArrayLike,
          guess: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """One Newton step of :func:`end_forces` from ``guess``, with no check: a loop's
    (the sim's) that follows its cables from the last step's solution, where the ends move
    a little a step (the error left is of the square of the step's)."""
    x, z, length, w, ea = _arrays(x, z, length, weight, ea)
    h, v, _ = _newton_step(x, z, length, w, ea, *guess)
    return np.maximum(h, LEAST_H), v


def _start(x: np.ndarray, z: np.ndarray, length: np.ndarray, w: np.ndarray,
           ea: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Newton's start: the straight elastic line where the chord is longer than the cable
    (taut), Irvine's sagging catenary where it is not (``lambda`` of Irvine's 2.4)."""
    chord = np.hypot(x, z)
    weight = w * length
    taut = np.maximum(ea * (chord - length) / length, 1e-3 * ea)
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.sqrt(np.maximum(3.0 * ((length**2 - z**2) / np.maximum(x, 1e-9)**2 - 1.0),
                                 0.04))
        h_sag = np.abs(w * x / (2.0 * lam))
        v_sag = w / 2.0 * (z / np.tanh(lam) + length)
    sagging = (chord < length) & (w > 0.0)
    h = np.where(sagging, np.maximum(h_sag, LEAST_H), taut * x / np.maximum(chord, 1e-12))
    v = np.where(sagging, v_sag, taut * z / np.maximum(chord, 1e-12) + weight / 2.0)
    return h, v


def level(vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each vector's (``... x 3``) level length and its level unit (x where it has none)."""
    flat = np.hypot(vectors[..., 0], vectors[..., 1])
    unit = np.array(vectors, dtype=float)
    unit[..., 2] = 0.0
    upright = flat == 0.0
    if upright.any():
        unit[upright] = (1.0, 0.0, 0.0)
        unit[~upright] /= flat[~upright][..., None]
    else:
        unit /= flat[..., None]
    return flat, unit


def hang(tangent: ArrayLike, tension: ArrayLike, length: ArrayLike, weight: ArrayLike,
         ea: ArrayLike) -> np.ndarray:
    """The chord from each cable's attachment to its pulley (n x 3, world), from its
    pulley-end ``tangent`` (n x 3 unit vectors toward the pulley: the encoders'), its
    pulley-end ``tension`` (the load cell's) and its unstretched ``length``: the forward
    kinematics of one cable."""
    tangent = np.asarray(tangent, dtype=float)
    tension = np.asarray(tension, dtype=float)
    flat, unit = level(tangent)
    x, z = span(tension * flat, tension * tangent[..., 2], length, weight, ea)
    chord = unit * x[..., None]
    chord[..., 2] = z
    return chord


def ends(across: ArrayLike, h: ArrayLike, v: ArrayLike, cable_weight: ArrayLike
         ) -> tuple[np.ndarray, np.ndarray]:
    """The end forces ``(h, v)`` of cables whose planes run level along ``across`` (n x 3
    units, :func:`level`'s), in the world: each pulley-end tangent (n x 3 unit vectors toward
    the pulley, the encoders') and each pull on the payload (n x 3: ``(h across, v - W)``,
    ``cable_weight`` its whole weight ``W``, N)."""
    across = np.asarray(across, dtype=float)
    h, v, weight = _arrays(h, v, cable_weight)
    pulley = np.maximum(np.hypot(h, v), LEAST_H)
    tangent = across * (h / pulley)[..., None]
    tangent[..., 2] = v / pulley
    pull = across * h[..., None]
    pull[..., 2] = v - weight
    return tangent, pull


def pull_at_attachment(tangent: ArrayLike, tension: ArrayLike, length: ArrayLike,
                       weight: ArrayLike) -> np.ndarray:
    """The force each cable puts on the payload (n x 3, world): its pulley-end pull
    ``T_B t_B`` less its own weight."""
    pull = np.asarray(tangent, dtype=float) * np.asarray(tension, dtype=float)[..., None]
    pull[..., 2] -= np.asarray(weight) * np.asarray(length)
    return pull


def pulley_tension(tension: ArrayLike, unit_z: ArrayLike, cable_weight: ArrayLike
                   ) -> np.ndarray:
    """The pulley-end tension that gives the attachment-end ``tension`` along a direction
    whose upward part is ``unit_z``, for a cable weighing ``cable_weight`` (N) in all:
    ``|T_A u_A + W z|``."""
    t, uz, w = _arrays(tension, unit_z, cable_weight)
    return np.sqrt(np.maximum(t * t + 2.0 * t * uz * w + w * w, 0.0))


def attachment_tension(tension: ArrayLike, unit_z: ArrayLike, cable_weight: ArrayLike
                       ) -> np.ndarray:
    """The inverse of :func:`pulley_tension`: the attachment-end tension along that
    direction that a pulley-end ``tension`` gives (0 where it cannot hold the cable up)."""
    t, uz, w = _arrays(tension, unit_z, cable_weight)
    return np.maximum(-uz * w + np.sqrt(np.maximum(t * t - w * w * (1.0 - uz * uz), 0.0)), 0.0)


def sag_floor(chord: ArrayLike, weight: ArrayLike, sag: float | None,
              angle: float | None) -> np.ndarray:
    """The least tension (N) that keeps each cable's mid-span sag under ``sag`` (m) and its
    ends' turn off the chord under ``angle`` (rad), either None for no bound. ``chord``:
    n x 3, attachment to pulley. In the small-sag (parabolic) form: the sag across the chord
    is ``w c^2 cos(theta) / (8 T)`` and the ends' turn ``w c cos(theta) / (2 T)``, ``c`` the
    chord's length and ``theta`` its slope."""
    chord, w = np.asarray(chord, dtype=float), np.asarray(weight, dtype=float)
    level = np.hypot(chord[..., 0], chord[..., 1])  # c cos(theta)
    length = np.sqrt(np.einsum("...i,...i->...", chord, chord))
    floor = np.zeros(level.shape)
    if sag is not None:
        floor = np.maximum(floor, w * length * level / (8.0 * sag))
    if angle is not None:
        floor = np.maximum(floor, w * level / (2.0 * angle))
    return floor


def mid_span_sag(h: float, v: float, length: float, weight: float, ea: float,
                 points: int = 201) -> float:
    """The most a cable hangs off its chord, across it (m): its shape sampled at ``points``
    points along its unstretched length (a figure for tests and reports, not the loop)."""
    s = np.linspace(0.0, length, points)  # unstretched length from the attachment
    x_end, z_end = span(h, v, length, weight, ea)
    # the cable from the attachment up to s is a catenary of length s with the same H and
    # the vertical force the part above it holds: V - w (L0 - s)
    x, z = span(np.full_like(s, h), v - weight * (length - s), s, weight, ea)
    x, z = np.where(s > 0.0, x, 0.0), np.where(s > 0.0, z, 0.0)
    chord = math.hypot(float(x_end), float(z_end))
    across = (x * float(z_end) - z * float(x_end)) / chord
    return float(np.max(np.abs(across)))
