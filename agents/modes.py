"""The agent's mode machine as one table (docs/design.md draws it from this table).

Every tension-loop step classifies what it knows into one :class:`Event` (the first that
holds, in the order of the enum: a fault outranks a leave, a leave an e-stop, and so on) and
looks it up with the module's mode in :data:`AGENT`; an edge found changes the mode and names
its :class:`Action`, no edge keeps the mode. A fault reset is an event of its own, taken only
on request (:meth:`agents.core.AgentCore.reset`).
"""

from __future__ import annotations

from enum import StrEnum

from schemas.machine import Edge, Machine, edges
from schemas.messages import ModuleMode

STANDBY, ACTIVE, HOLD, SAFE, FAULT = (ModuleMode.STANDBY, ModuleMode.ACTIVE, ModuleMode.HOLD,
                                      ModuleMode.SAFE, ModuleMode.FAULT)
DRIVEN = (ACTIVE, HOLD)


class Event(StrEnum):
    """What a step knows, in order of precedence."""

    FAULT = "fault"  # a sensor or actuator fault is latched
    LEAVE = "leave"  # a clean stop's last step: let the tension down and go slack
    ESTOP = "estop"  # the e-stop is engaged (latched until it is released)
    UNCOMMANDED = "uncommanded"  # no setpoint followed yet, and none fresh now
    COORDINATOR_GONE = "coordinator gone"  # the commanding coordinator's token went
    SAFE_ASKED = "safe asked"  # the coordinator's newest setpoint says SAFE
    STALE = "setpoint stale"  # the newest setpoint is older than safe_after
    LATE = "setpoint late"  # older than hold_after
    FRESH = "setpoint fresh"  # a fresh ACTIVE setpoint of the commanding coordinator
    RESET = "reset"  # a fault reset that was asked for and whose causes are gone


class Action(StrEnum):
    """What an edge does besides changing the mode (``lock`` is what the modes it enters do
    at the drive every step, :meth:`agents.core.AgentCore._command`: named in the table so that
    the diagram says it)."""

    LOCK = "lock"  # hold the cable length (brake at the tension held)
    TRACK = "track"  # track from the tension held (bumpless), the cable judged anew once taut
    RESUME = "resume"  # track from the tension held; the cable, held locked, judged as before
    CLEAR = "clear"  # forget the faults and the detectors' verdicts


AGENT = Machine("agent", (
    *edges((STANDBY, ACTIVE, HOLD, SAFE), Event.FAULT, FAULT, Action.LOCK),
    *edges((ACTIVE, HOLD, SAFE), Event.LEAVE, STANDBY),
    *edges((STANDBY, ACTIVE, HOLD), Event.ESTOP, SAFE, Action.LOCK),
    Edge(SAFE, Event.UNCOMMANDED, STANDBY),
    *edges(DRIVEN, Event.COORDINATOR_GONE, SAFE, Action.LOCK),
    *edges(DRIVEN, Event.SAFE_ASKED, SAFE, Action.LOCK),
    *edges(DRIVEN, Event.STALE, SAFE, Action.LOCK),
    Edge(ACTIVE, Event.LATE, HOLD),
    Edge(STANDBY, Event.FRESH, ACTIVE, Action.TRACK),
    Edge(HOLD, Event.FRESH, ACTIVE),
    Edge(SAFE, Event.FRESH, ACTIVE, Action.RESUME),
    Edge(FAULT, Event.RESET, SAFE, Action.CLEAR),
))
"""The agent's modes (docs/design.md, Agent modes and safety). FAULT is left only by a reset;
SAFE after an e-stop only once it is released (the e-stop outranks every later event); SAFE
after a timeout when the live coordinator's setpoints flow again, bumplessly."""
