"""The coordinator's mode machine as one table (docs/design.md draws it from this table).

Each cycle classifies what it knows into at most one :class:`Event` per decision point (who
is a member, the e-stop and whether the members can carry the weight, the QP's answer); the
table :data:`COORDINATOR` turns it into the next mode and an :class:`Action`.
"""

from __future__ import annotations

from enum import StrEnum

from schemas.machine import Edge, Machine, edges
from schemas.messages import CoordinatorMode

IDLE, ACTIVE, SAFE, BACKUP = (CoordinatorMode.IDLE, CoordinatorMode.ACTIVE,
                              CoordinatorMode.SAFE, CoordinatorMode.BACKUP)


class Event(StrEnum):
    """What the coordinator knows at a decision point."""

    STAND_BY = "another coordinator commands"  # its token is alive: this one stands by
    TAKE_RIG = "the rig is taken"  # the other's token went: this one declared its own
    NO_MEMBERS = "no members"  # no module is a member this cycle
    ESTOP = "estop"  # the e-stop is engaged
    MEMBERS = "members"  # modules are members and the e-stop is released
    CAN_CARRY = "released and can carry"  # released, and the members can carry the weight
    CANNOT_CARRY = "cannot carry"  # the QP is infeasible and even full bounds cannot carry it


class Action(StrEnum):
    """What an edge does besides changing the mode."""

    LOSE = "lose"  # every member was lost: a running motion resumes from the payload at rest
    RESUME = "resume"  # every member ramped in anew from what it holds, a lift from here


COORDINATOR = Machine("coordinator", (
    Edge(IDLE, Event.STAND_BY, BACKUP),
    Edge(BACKUP, Event.TAKE_RIG, IDLE),
    *edges((ACTIVE, SAFE), Event.NO_MEMBERS, IDLE, Action.LOSE),
    *edges((IDLE, ACTIVE), Event.ESTOP, SAFE),
    Edge(IDLE, Event.MEMBERS, ACTIVE),
    Edge(SAFE, Event.CAN_CARRY, ACTIVE, Action.RESUME),
    Edge(ACTIVE, Event.CANNOT_CARRY, SAFE),
))
"""The coordinator's modes (docs/design.md). SAFE commands every member to lock its cable;
it is left once the e-stop is released and the members can carry the weight again."""
