"""The elastic catenary (:mod:`schemas.catenary`, issue 32): against Irvine's closed forms,
against a lumped-mass cable solved statically, and against the straight line as its weight
goes to zero."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import fsolve

from schemas.catenary import (
    CatenaryError,
    attachment_tension,
    end_forces,
    hang,
    mid_span_sag,
    pull_at_attachment,
    pulley_tension,
    sag_floor,
    span,
    span_jacobian,
)
from schemas.rig import GRAVITY

STEEL = (0.25 * GRAVITY, 3.0e6)  # 8 mm steel rope: N/m, EA (N)
SYNTHETIC = (0.045 * GRAVITY, 4.0e5)  # 8 mm Dyneema
SEGMENTS = 4000  # the lumped-mass reference's springs


def lumped(h: float, v: float, length: float, weight: float, ea: float,
           n: int = SEGMENTS) -> tuple[float, float, float]:
    """A chain of ``n`` springs of ``length / n`` with the cable's weight lumped at its
    joints, held at its pulley by ``(h, v)``: where the pulley stands from the attachment
    ``(x, z)`` and the direction of its end (rad, from level), each joint's balance solved
    from the pulley down (the statics of the chain, exactly)."""
    piece = length / n
    k = np.arange(n)
    fv = v - weight * piece * (k + 0.5)  # the vertical force in spring k from the pulley
    f = np.hypot(h, fv)
    stretched = piece * (1.0 + f / ea)
    dx, dz = stretched * h / f, stretched * fv / f
    # the end's direction from the first two springs' (to the chain's second order)
    a0, a1 = math.atan2(fv[0], h), math.atan2(fv[1], h)
    return float(dx.sum()), float(dz.sum()), 1.5 * a0 - 0.5 * a1


CASES = [(span_m, slope, t, cable) for span_m in (5.0, 15.0, 30.0, 40.0)
         for slope in (-30.0, 0.0, 35.0, 60.0) for t in (200.0, 2000.0, 20000.0)
         for cable in (STEEL, SYNTHETIC)]


@pytest.mark.parametrize(("chord", "slope", "tension", "cable"), CASES)
def test_the_catenary_agrees_with_a_lumped_mass_cable(chord: float, slope: float,
                                                      tension: float,
                                                      cable: tuple[float, float]) -> None:
    weight, ea = cable
    x, z = chord * math.cos(math.radians(slope)), chord * math.sin(math.radians(slope))
    length = chord / (1.0 + tension / ea)  # about this tension
    h, v = end_forces(x, z, length, weight, ea)
    sx, sz = span(h, v, length, weight, ea)
    assert math.hypot(float(sx) - x, float(sz) - z) < 1e-8  # the inverse is the inverse
    lx, lz, angle = lumped(float(h), float(v), length, weight, ea)
    assert math.hypot(lx - x, lz - z) < 1e-4  # 0.1 mm
    assert abs(math.degrees(angle - math.atan2(float(v), float(h)))) < 0.01
    # and the chain's own inverse gives the same end forces, to its end's 0.1 mm
    hv = fsolve(lambda f: np.subtract(lumped(f[0], f[1], length, weight, ea)[:2], (x, z)),
                [float(h), float(v)], xtol=1e-10)
    lx, lz, _ = lumped(float(hv[0]), float(hv[1]), length, weight, ea)
    assert math.hypot(lx - x, lz - z) < 1e-6
    assert math.degrees(abs(math.atan2(hv[1], hv[0]) - math.atan2(float(v), float(h)))) < 0.01


def test_a_level_inextensible_cable_is_irvines_closed_catenary() -> None:
    """Level supports, l apart, a cable of length L0 with ea huge: L0 = (2H/w) sinh(wl/2H),
    sag d = (H/w)(cosh(wl/2H) - 1), and each end holds half the weight."""
    weight, apart, h_true = 0.25 * GRAVITY, 30.0, 500.0
    length = 2.0 * h_true / weight * math.sinh(weight * apart / (2.0 * h_true))
    h, v = end_forces(apart, 0.0, length, weight, 1e15)
    assert float(h) == pytest.approx(h_true, rel=1e-7)
    assert float(v) == pytest.approx(weight * length / 2.0, rel=1e-9)
    sag = h_true / weight * (math.cosh(weight * apart / (2.0 * h_true)) - 1.0)
    assert mid_span_sag(float(h), float(v), length, weight, 1e15, points=2001) == \
        pytest.approx(sag, rel=1e-6)


def test_a_level_elastic_cable_is_irvines_closed_form() -> None:
    """Irvine (2.34) for level supports: l = H L0 / EA + (2H / w) asinh(w L0 / 2H)."""
    weight, ea, length, h = STEEL[0], STEEL[1], 30.0, 1500.0
    apart = h * length / ea + 2.0 * h / weight * math.asinh(weight * length / (2.0 * h))
    x, z = span(h, weight * length / 2.0, length, weight, ea)
    assert float(x) == pytest.approx(apart, abs=1e-10)
    assert abs(float(z)) < 1e-10


def test_as_its_weight_goes_to_zero_the_cable_is_the_straight_elastic_line() -> None:
    length, ea, t, angle = 30.0, 3e6, 2000.0, math.radians(35.0)
    h, v = t * math.cos(angle), t * math.sin(angle)
    for weight in (0.0, 1e-12, 1e-6):
        x, z = span(h, v, length, weight, ea)
        stretched = length * (1.0 + t / ea)
        assert float(x) == pytest.approx(stretched * math.cos(angle), abs=1e-6 + weight * 30)
        assert float(z) == pytest.approx(stretched * math.sin(angle), abs=1e-6 + weight * 30)
    # exactly weightless: the straight line to rounding, and the inverse finds its tension
    x, z = span(h, v, length, 0.0, ea)
    assert math.hypot(float(x), float(z)) == pytest.approx(length * (1.0 + t / ea), rel=1e-14)
    h2, v2 = end_forces(x, z, length, 0.0, ea)
    assert math.hypot(float(h2), float(v2)) == pytest.approx(t, rel=1e-9)
    # a level weightless cable (V = 0) has no cancellation either
    x, z = span(t, 0.0, length, 0.0, ea)
    assert float(x) == pytest.approx(length * (1.0 + t / ea), rel=1e-14) and float(z) == 0.0


def test_the_jacobian_is_the_derivative_of_the_span() -> None:
    h, v = np.array([800.0, 50.0]), np.array([900.0, 30.0])
    rest = (30.0, STEEL[0], STEEL[1])
    _, _, xh, xv, zh, zv = span_jacobian(h, v, *rest)
    step = np.array([1e-3, 1e-4])
    for dx, dz, (x1, z1), (x0, z0) in (
            (xh, zh, span(h + step, v, *rest), span(h - step, v, *rest)),
            (xv, zv, span(h, v + step, *rest), span(h, v - step, *rest))):
        np.testing.assert_allclose(dx, (x1 - x0) / (2 * step), rtol=1e-5)
        np.testing.assert_allclose(dz, (z1 - z0) / (2 * step), rtol=1e-5)


def test_the_inverse_is_vectorised_and_warm_starts() -> None:
    x = np.array([28.0, 10.0, 3.0])
    z = np.array([5.0, -4.0, 20.0])
    length = np.array([28.4, 10.9, 20.3])  # one taut, two sagging
    h, v = end_forces(x, z, length, STEEL[0], STEEL[1])
    sx, sz = span(h, v, length, STEEL[0], STEEL[1])
    np.testing.assert_allclose(sx, x, atol=1e-8)
    np.testing.assert_allclose(sz, z, atol=1e-8)
    h2, v2 = end_forces(x + 1e-3, z, length, STEEL[0], STEEL[1], guess=(h, v), iterations=3)
    np.testing.assert_allclose(span(h2, v2, length, STEEL[0], STEEL[1])[0], x + 1e-3,
                               atol=1e-8)


def test_bad_cables_are_refused_with_what_is_wrong() -> None:
    with pytest.raises(CatenaryError, match="length > 0"):
        end_forces(10.0, 0.0, -1.0, STEEL[0], STEEL[1])
    with pytest.raises(CatenaryError, match="x >= 0"):
        end_forces(-1.0, 0.0, 10.0, STEEL[0], STEEL[1])
    with pytest.raises(CatenaryError, match="did not converge"):
        end_forces(29.0, 1.0, 30.0, STEEL[0], STEEL[1], iterations=1)


def test_the_world_forms_agree_with_the_plane() -> None:
    """The forward kinematics, the pull on the payload and the two ends' tensions."""
    weight, ea = STEEL
    h, v, length = 1200.0, 700.0, 30.0
    x, z = span(h, v, length, weight, ea)
    t_b = math.hypot(h, v)
    heading = math.radians(30.0)
    tangent = np.array([[math.cos(heading) * h / t_b, math.sin(heading) * h / t_b, v / t_b]])
    chord = hang(tangent, np.array([t_b]), np.array([length]), np.array([weight]),
                 np.array([ea]))
    np.testing.assert_allclose(chord[0], [float(x) * math.cos(heading),
                                          float(x) * math.sin(heading), float(z)], atol=1e-12)
    pull = pull_at_attachment(tangent, np.array([t_b]), np.array([length]),
                              np.array([weight]))[0]
    assert pull[2] == pytest.approx(v - weight * length)
    t_a = float(np.linalg.norm(pull))
    u_z = pull[2] / t_a
    assert float(pulley_tension(np.array(t_a), u_z, weight * length)) == pytest.approx(t_b)
    assert float(attachment_tension(np.array(t_b), u_z, weight * length)) == \
        pytest.approx(t_a)


def test_the_sag_floor_keeps_the_sag_and_the_turn_under_their_bounds() -> None:
    weight, ea = STEEL
    chord = np.array([[30.0, 0.0, 8.0]])
    floor = sag_floor(chord, weight, 0.05, None)[0]
    # at that tension the true elastic catenary's sag is the bound's 5 cm, to 5 %
    h, v, length = _at_tension(30.0, 8.0, floor, weight, ea)
    assert mid_span_sag(h, v, length, weight, ea) == pytest.approx(0.05, rel=0.05)
    turn = sag_floor(chord, weight, None, math.radians(0.5))[0]
    assert turn == pytest.approx(weight * 30.0 / (2.0 * math.radians(0.5)))
    assert sag_floor(chord, weight, 0.05, math.radians(0.5))[0] == max(floor, turn)
    assert sag_floor(chord, weight, None, None)[0] == 0.0


def test_bridge_scale_sag_is_what_the_issue_says() -> None:
    """Issue 32's figures: a 30 m span of 8 mm steel rope at 2 kN sags about 14 cm and leaves
    its pulley about a degree off its chord; at 200 N it sags more than a metre."""
    weight, ea = STEEL
    for tension, least, most in ((2000.0, 0.12, 0.16), (200.0, 1.0, 1.6)):
        h, v, length = _at_tension(30.0, 0.0, tension, weight, ea)
        sag = mid_span_sag(h, v, length, weight, ea)
        assert least < sag < most, (tension, sag)
    h, v, _ = _at_tension(30.0, 0.0, 2000.0, weight, ea)
    assert 0.8 < math.degrees(math.atan2(v, h)) < 1.3


def _at_tension(x: float, z: float, tension: float, weight: float, ea: float
                ) -> tuple[float, float, float]:
    """The end forces and unstretched length of a cable spanning ``(x, z)`` at a pulley-end
    ``tension`` (by bisection on the length)."""
    lo, hi = math.hypot(x, z) * 0.98, math.hypot(x, z) * 1.2
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        h, v = end_forces(x, z, mid, weight, ea)
        lo, hi = (mid, hi) if math.hypot(float(h), float(v)) > tension else (lo, mid)
    return float(h), float(v), mid
