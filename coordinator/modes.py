"""The coordinator's mode machine as one table (docs/design.md draws it from this table).

Each cycle classifies what it knows into at most one :class:`Event` per decision point (who
is a member, the e-stop and whether the members can carry the weight, the QP's answer); the
table :data:`COORDINATOR` turns it into the next mode and an :class:`Action`.
"""

from __future__ import annotations

from enum import StrEnum

from schemas.machine import Edge, Machine, edges
from schemas.messages import CoordinatorMode

IDLE, ACTIVE, SAFE, BACKUP, SET_DOWN = (CoordinatorMode.IDLE, CoordinatorMode.ACTIVE,
                                        CoordinatorMode.SAFE, CoordinatorMode.BACKUP,
                                        CoordinatorMode.SET_DOWN)


class Event(StrEnum):
    """What the coordinator knows at a decision point."""

    STAND_BY = "another coordinator commands"  # its token is alive: this one stands by
    TAKE_RIG = "the rig is taken"  # the other's token went: this one declared its own
    NO_MEMBERS = "no members"  # no module is a member this cycle
    ESTOP = "estop"  # the e-stop is engaged
    MEMBERS = "members"  # modules are members and the e-stop is released
    CAN_CARRY = "released and can carry"  # released, and the members can carry the weight
    CANNOT_CARRY = "cannot carry"  # the QP is infeasible and even full bounds cannot carry it
    NOWHERE_NEAR = "cannot carry nearby"  # nor at any pose the set-down looks at
    HELD = "held"  # the set-down's move is over and the members can carry it there
    LANDED = "landed"  # the payload is on the ground


class Action(StrEnum):
    """What an edge does besides changing the mode."""

    LOSE = "lose"  # every member was lost: a running motion resumes from the payload at rest
    RESUME = "resume"  # every member ramped in anew from what it holds, a lift from here
    SET_DOWN = "set down"  # a set-down planned from where the payload is (anew on its way)


COORDINATOR = Machine("coordinator", (
    Edge(IDLE, Event.STAND_BY, BACKUP),
    Edge(BACKUP, Event.TAKE_RIG, IDLE),
    *edges((ACTIVE, SAFE, SET_DOWN), Event.NO_MEMBERS, IDLE, Action.LOSE),
    *edges((IDLE, ACTIVE, SET_DOWN), Event.ESTOP, SAFE),
    Edge(IDLE, Event.MEMBERS, ACTIVE),
    Edge(SAFE, Event.CAN_CARRY, ACTIVE, Action.RESUME),
    *edges((ACTIVE, SET_DOWN), Event.CANNOT_CARRY, SET_DOWN, Action.SET_DOWN),
    Edge(ACTIVE, Event.NOWHERE_NEAR, SAFE),
    Edge(SET_DOWN, Event.HELD, ACTIVE),
    Edge(SET_DOWN, Event.LANDED, SAFE),
    Edge(SET_DOWN, Event.NOWHERE_NEAR, SAFE),
))
"""The coordinator's modes (docs/design.md). SAFE commands every member to lock its cable;
it is left once the e-stop is released and the members can carry the weight again. Where the
members cannot carry the payload where it is (a cable lost) but can at a pose near it, SET_DOWN
moves it there slowly, the tensions within their bounds (then ACTIVE, holding there; SAFE if it
lands on the way); the e-stop overrides it (:mod:`coordinator.setdown`, issue 34). Where they
can hold it nowhere near (the paper rig's two left modules alone), every cable locks: driven
toward a goal they could not hold, the payload swung on for seconds where locked it came to
rest on the ground."""
