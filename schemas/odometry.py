"""A mobile base's wire (issue 31), pure: what it reports of itself (:class:`Odometry`, on
``co3mandr/R/module/ID/odometry``) and what the coordinator orders it (:class:`BaseDrive`,
on ``co3mandr/R/module/ID/drive``). The module's agent carries both between the rig and its
base's vehicle (:mod:`agents.vehicle`); the sim's bases speak them too (:mod:`sim.bases`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from schemas.codec import Message
from schemas.fields import SEQ, STAMP, VEC3, boolean, f64, ident, spec, text

ODOMETRY_RATE = 20.0  # Hz: a base's odometry on the wire (its agent's, and the sim's)
HEADING = f64(-100.0, 100.0)  # rad: a heading counted on (an odometry's turns add up)


@dataclass(frozen=True, slots=True)
class Odometry(Message):
    """What a base's odometry says: where it is (world, m), its heading (rad), whether it
    moves, the coordinator's order it follows (``order``: that BaseDrive's ``seq``, 0 for
    none) and, ``fault``, why it does not drive as ordered ("" while it does)."""

    NAME: ClassVar[str] = "Odometry"
    id: str = spec(ident)
    position: tuple[float, float, float] = spec(VEC3)
    heading: float = spec(HEADING)
    moving: bool = spec(boolean)
    seq: int = spec(SEQ, default=0)
    order: int = spec(SEQ, default=0)
    fault: str = spec(text(256), default="")
    stamp: float = spec(STAMP, default=0.0)


@dataclass(frozen=True, slots=True)
class BaseDrive(Message):
    """The coordinator's order to a module's mobile base: drive to ``site`` (world, m: one of
    its sites) turning to ``heading`` (rad), or, with ``go`` False, stop where it stands (an
    e-stop, a relocation given up). ``seq`` counts the coordinator's orders; a base follows
    the live coordinator's (``epoch``) newest."""

    NAME: ClassVar[str] = "BaseDrive"
    id: str = spec(ident)
    epoch: int = spec(SEQ)
    seq: int = spec(SEQ)
    site: tuple[float, float, float] = spec(VEC3)
    heading: float = spec(HEADING)
    go: bool = spec(boolean, default=True)
    stamp: float = spec(STAMP, default=0.0)


class BaseMotion:
    """Each base's velocity (world, m/s) from its odometry, pure: the difference of its two
    newest positions over their time; zero while it stands."""

    def __init__(self) -> None:
        self._last: dict[str, tuple[tuple[float, float, float], float]] = {}

    def update(self, odometry: Odometry, t: float) -> tuple[float, float, float]:
        """The velocity of ``odometry``'s base at ``t`` (s, any clock)."""
        last = self._last.get(odometry.id)
        self._last[odometry.id] = (odometry.position, t)
        if not odometry.moving or last is None or t <= last[1]:
            return (0.0, 0.0, 0.0)
        (x, y, z), (px, py, pz), dt = odometry.position, last[0], t - last[1]
        return ((x - px) / dt, (y - py) / dt, (z - pz) / dt)
