"""Key expressions of the wire contract: builders for every key, and a parser.

Rig name ``R`` and module id ``ID`` match ``[a-z0-9_-]+``. All keys live under ``co3mandr/R/``.
"""

from __future__ import annotations

from dataclasses import dataclass

from schemas.fields import ID_PATTERN

PREFIX = "co3mandr"


def _checked(kind: str, value: str) -> str:
    if not ID_PATTERN.fullmatch(value):
        raise ValueError(f"{kind} {value!r} must match {ID_PATTERN.pattern}")
    return value


def _rig(rig: str) -> str:
    return f"{PREFIX}/{_checked('rig name', rig)}"


def module_info(rig: str, module: str) -> str:
    """ModuleInfo, published on join and answered as a queryable."""
    return f"{_rig(rig)}/module/{_checked('module id', module)}/info"


def module_state(rig: str, module: str = "*") -> str:
    """ModuleState of one module, or of all with the default ``*``."""
    return f"{_rig(rig)}/module/{_wild(module)}/state"


def module_setpoint(rig: str, module: str) -> str:
    """TensionSetpoint for one module."""
    return f"{_rig(rig)}/module/{_checked('module id', module)}/setpoint"


def computer_states(rig: str, computer: str = "*") -> str:
    """ModuleStates: the states of one module computer's modules of one period, in one
    message (of all computers with the default ``*``)."""
    return f"{_rig(rig)}/computer/{_wild(computer)}/states"


def computer_setpoints(rig: str, computer: str) -> str:
    """TensionSetpoints: one cycle's setpoints of one module computer's modules."""
    return f"{_rig(rig)}/computer/{_checked('computer', computer)}/setpoints"


def alive_module(rig: str, module: str = "*") -> str:
    """A module's liveliness token (``*``: all of them)."""
    return f"{_rig(rig)}/alive/module/{_wild(module)}"


def alive_coordinator(rig: str, epoch: int | None = None) -> str:
    """The token of the coordinator that commands the rig, named by its epoch
    (``co3mandr/R/alive/coordinator/EPOCH``; without an epoch: every such token). A module
    follows only setpoints of the epoch whose token is alive."""
    if epoch is None:
        return f"{_rig(rig)}/alive/coordinator/*"
    if isinstance(epoch, bool) or not isinstance(epoch, int) or epoch < 0:
        raise ValueError(f"coordinator epoch {epoch!r} must be an integer >= 0")
    return f"{_rig(rig)}/alive/coordinator/{epoch}"


def payload_state(rig: str) -> str:
    """PayloadState, the estimate the coordinator controls on."""
    return f"{_rig(rig)}/payload/state"


def coordinator_status(rig: str) -> str:
    """CoordinatorStatus."""
    return f"{_rig(rig)}/coordinator/status"


def coordinator_cmd(rig: str, command: str = "**") -> str:
    """Operator command ``command`` (``**``: the queryable's whole space)."""
    if command != "**":
        _checked("command", command)
    return f"{_rig(rig)}/coordinator/cmd/{command}"


def estop(rig: str) -> str:
    """EStop from any operator tool."""
    return f"{_rig(rig)}/estop"


def mocap_pose(rig: str) -> str:
    """MocapPose: the payload's pose from motion capture (the sim stands in for one)."""
    return f"{_rig(rig)}/mocap/pose"


def module_odometry(rig: str, module: str = "*") -> str:
    """Odometry: a mobile base's, from its module's agent (of all with the default ``*``)."""
    return f"{_rig(rig)}/module/{_wild(module)}/odometry"


def module_drive(rig: str, module: str) -> str:
    """BaseDrive: the coordinator's order to one module's mobile base."""
    return f"{_rig(rig)}/module/{_checked('module id', module)}/drive"


def module_stats(rig: str, module: str) -> str:
    """A module's tension-loop statistics, answered as a query (OperatorReply)."""
    return f"{_rig(rig)}/module/{_checked('module id', module)}/stats"


def module_reset(rig: str, module: str) -> str:
    """A module's fault reset, asked as a query (OperatorReply: done, or why it is refused)."""
    return f"{_rig(rig)}/module/{_checked('module id', module)}/reset"


def sim_link(rig: str) -> str:
    """SimLink: the sim's hardware-bus endpoint, answered as a query."""
    return f"{_rig(rig)}/sim/link"


def sim_clock(rig: str) -> str:
    """SimClock: the sim's time and real-time factor."""
    return f"{_rig(rig)}/sim/clock"


def sim_stats(rig: str) -> str:
    """The sim's step statistics, answered as a query (OperatorReply)."""
    return f"{_rig(rig)}/sim/stats"


def coordinator_cycle(rig: str) -> str:
    """CoordinatorCycle: a coordinator on the sim's clock has cycled for a tick."""
    return f"{_rig(rig)}/coordinator/cycle"


def sim_sensors(rig: str, module: str = "*") -> str:
    """The simulated world's SensorFrame for one module (as a key: frames travel on the sim
    link, see :func:`sim_link`)."""
    return f"{_rig(rig)}/sim/module/{_wild(module)}/sensors"


def sim_command(rig: str, module: str = "*") -> str:
    """A module's ActuatorCommand to the simulated world (as a key: commands travel on the sim
    link, see :func:`sim_link`)."""
    return f"{_rig(rig)}/sim/module/{_wild(module)}/command"


def sim_odometry(rig: str, module: str = "*") -> str:
    """Odometry of a simulated mobile base, from the sim to its module's ``sim`` vehicle."""
    return f"{_rig(rig)}/sim/module/{_wild(module)}/odometry"


def sim_drive(rig: str, module: str = "*") -> str:
    """BaseDrive: a module's ``sim`` vehicle passes its order on to the simulated base."""
    return f"{_rig(rig)}/sim/module/{_wild(module)}/drive"


def sim_pose(rig: str) -> str:
    """The simulated payload's true pose (SimPose)."""
    return f"{_rig(rig)}/sim/payload/pose"


def sim_disturbance(rig: str) -> str:
    """SimDisturbance: an external wrench on the simulated payload."""
    return f"{_rig(rig)}/sim/disturbance"


def sim_fault(rig: str) -> str:
    """SimFault: a fault injected into the simulated world (sim only)."""
    return f"{_rig(rig)}/sim/fault"


def rig_all(rig: str) -> str:
    """Every key of one rig."""
    return f"{_rig(rig)}/**"


def _wild(module: str) -> str:
    return module if module == "*" else _checked("module id", module)


@dataclass(frozen=True, slots=True)
class Key:
    """A parsed key: its rig, its topic (``module/state``, ``alive/coordinator``...), and the
    module id, command name, epoch or module computer it carries, if any."""

    rig: str
    topic: str
    module: str | None = None
    command: str | None = None
    epoch: int | None = None
    computer: str | None = None


_MODULE_TOPICS = {"info", "state", "setpoint", "stats", "reset", "odometry", "drive"}
_SIM_MODULE_TOPICS = {"sensors", "command", "odometry", "drive"}
_COMPUTER_TOPICS = {"states", "setpoints"}
_FIXED = {
    ("payload", "state"): "payload/state",
    ("coordinator", "status"): "coordinator/status",
    ("estop",): "estop",
    ("sim", "payload", "pose"): "sim/payload/pose",
    ("sim", "disturbance"): "sim/disturbance",
    ("sim", "fault"): "sim/fault",
    ("sim", "link"): "sim/link",
    ("sim", "clock"): "sim/clock",
    ("sim", "stats"): "sim/stats",
    ("coordinator", "cycle"): "coordinator/cycle",
    ("mocap", "pose"): "mocap/pose",
}


def parse(key: str) -> Key:
    """Parse a concrete key of the contract; ValueError naming the key if it is not one."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != PREFIX or not ID_PATTERN.fullmatch(parts[1]):
        raise ValueError(f"key {key!r} is not under {PREFIX}/<rig>/")
    rig, rest = parts[1], parts[2:]
    if len(rest) == 3 and rest[0] == "module" and rest[2] in _MODULE_TOPICS:
        return Key(rig, f"module/{rest[2]}", module=_parsed_id(key, rest[1]))
    if len(rest) == 3 and rest[0] == "computer" and rest[2] in _COMPUTER_TOPICS:
        return Key(rig, f"computer/{rest[2]}", computer=_parsed_id(key, rest[1]))
    if len(rest) == 3 and rest[:2] == ["alive", "module"]:
        return Key(rig, "alive/module", module=_parsed_id(key, rest[2]))
    if len(rest) == 4 and rest[:2] == ["sim", "module"] and rest[3] in _SIM_MODULE_TOPICS:
        return Key(rig, f"sim/module/{rest[3]}", module=_parsed_id(key, rest[2]))
    if len(rest) == 3 and rest[:2] == ["alive", "coordinator"]:
        if not rest[2].isdigit():
            raise ValueError(f"key {key!r}: the coordinator epoch {rest[2]!r} is not a number")
        return Key(rig, "alive/coordinator", epoch=int(rest[2]))
    if len(rest) == 3 and rest[:2] == ["coordinator", "cmd"]:
        return Key(rig, "coordinator/cmd", command=_parsed_id(key, rest[2]))
    topic = _FIXED.get(tuple(rest))
    if topic is None:
        raise ValueError(f"key {key!r} is not a key of the co3mandr contract")
    return Key(rig, topic)


def _parsed_id(key: str, value: str) -> str:
    if not ID_PATTERN.fullmatch(value):
        raise ValueError(f"key {key!r}: {value!r} must match {ID_PATTERN.pattern}")
    return value
