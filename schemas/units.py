"""Quantities in rig files: a bare number is SI; a string carries its unit ("250 mm", "27.2 kg")."""

from __future__ import annotations

import math
import re

GRAVITY = 9.81

# dimension -> unit spelling -> factor to SI. Spellings are compared after normalisation:
# spaces and middle dots become "*", "²" becomes "^2".
UNITS: dict[str, dict[str, float]] = {
    "length": {"m": 1.0, "cm": 1e-2, "mm": 1e-3},
    "mass": {"kg": 1.0, "g": 1e-3},
    "mass_per_length": {"kg/m": 1.0, "g/m": 1e-3},
    "pressure": {"Pa": 1.0, "MPa": 1e6, "GPa": 1e9},
    "force": {"N": 1.0, "kN": 1e3},
    "force_rate": {"N/s": 1.0, "kN/s": 1e3},
    "force_accel": {"N/s^2": 1.0, "kN/s^2": 1e3},
    "inertia": {"kg*m^2": 1.0, "g*cm^2": 1e-7},
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6},
    "frequency": {"Hz": 1.0, "kHz": 1e3},
    "current": {"A": 1.0, "mA": 1e-3},
    "torque_constant": {"N*m/A": 1.0, "Nm/A": 1.0},
    "damping": {"N*s/m": 1.0},
    "stiffness": {"N/m": 1.0, "kN/m": 1e3},
    "speed": {"m/s": 1.0, "mm/s": 1e-3},
    "acceleration": {"m/s^2": 1.0, "mm/s^2": 1e-3},
    "angle": {"rad": 1.0, "deg": math.pi / 180.0},
    "angular_speed": {"rad/s": 1.0, "deg/s": math.pi / 180.0},
    "angular_acceleration": {"rad/s^2": 1.0, "deg/s^2": math.pi / 180.0},
    "ratio": {"": 1.0},
}

_QUANTITY = re.compile(r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*")


def _normalise(unit: str) -> str:
    return re.sub(r"\s*[ ·]\s*", "*", unit.strip()).replace("²", "^2")


def parse_quantity(value: object, dimension: str) -> float:
    """Convert ``value`` (a number in SI, or ``"<number> <unit>"``) to SI for ``dimension``.

    Raises ValueError saying what is wrong: not a number, unknown unit, or a unit of another
    dimension (``"30 kg"`` for a force).
    """
    units = UNITS[dimension]
    if isinstance(value, bool):
        raise ValueError(f"expected a {dimension}, got a boolean")
    if isinstance(value, int | float):
        number = float(value)
    elif isinstance(value, str):
        match = _QUANTITY.fullmatch(value)
        if match is None:
            raise ValueError(f"expected a {dimension} like '1.5 {_example(dimension)}', "
                             f"got {value!r}")
        unit = _normalise(match.group(2))
        if unit not in units:
            other = next((d for d, u in UNITS.items() if unit in u and d != dimension), None)
            if other is not None:
                raise ValueError(f"wrong unit: {unit!r} is a {other}, expected a {dimension} "
                                 f"in {', '.join(repr(u) for u in units)}")
            raise ValueError(f"unknown unit {unit!r} for a {dimension}; "
                             f"use {', '.join(repr(u) for u in units)}")
        number = float(match.group(1)) * units[unit]
    else:
        raise ValueError(f"expected a {dimension}, got {type(value).__name__}")
    if not math.isfinite(number):
        raise ValueError(f"must be finite, got {number}")
    return number


def _example(dimension: str) -> str:
    return next(iter(UNITS[dimension]))
