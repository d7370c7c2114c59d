"""Which message type each key of the wire contract carries, and each type's JSON Schema
(what an MCAP recording declares, so that Foxglove and any MCAP reader decode a run without
our code). The schema is generated from the fields' wire checks: the same types, lengths,
ranges, patterns and enum values that ``decode`` enforces."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from schemas import fields, keys
from schemas.codec import SCHEMA_VERSION, Message
from schemas.link import (
    ActuatorCommand,
    CoordinatorCycle,
    SensorFrame,
    SimClock,
    SimDisturbance,
    SimFault,
    SimLink,
    SimPose,
)
from schemas.messages import (
    CoordinatorStatus,
    EStop,
    MocapPose,
    ModuleInfo,
    ModuleState,
    ModuleStates,
    OperatorCommand,
    OperatorReply,
    PayloadState,
    TensionSetpoint,
    TensionSetpoints,
)
from schemas.odometry import BaseDrive, Odometry

MESSAGE_OF_TOPIC: dict[str, type[Message]] = {
    "module/info": ModuleInfo,
    "module/state": ModuleState,
    "module/setpoint": TensionSetpoint,
    "module/stats": OperatorReply,
    "module/reset": OperatorReply,
    "module/odometry": Odometry,
    "module/drive": BaseDrive,
    "computer/states": ModuleStates,
    "computer/setpoints": TensionSetpoints,
    "payload/state": PayloadState,
    "coordinator/status": CoordinatorStatus,
    "coordinator/cmd": OperatorCommand,
    "estop": EStop,
    "mocap/pose": MocapPose,
    "sim/link": SimLink,
    "sim/clock": SimClock,
    "sim/stats": OperatorReply,
    "coordinator/cycle": CoordinatorCycle,
    "sim/payload/pose": SimPose,
    "sim/disturbance": SimDisturbance,
    "sim/fault": SimFault,
    "sim/module/sensors": SensorFrame,
    "sim/module/command": ActuatorCommand,
    "sim/module/odometry": Odometry,
    "sim/module/drive": BaseDrive,
}
"""The message type on each topic of :func:`schemas.keys.parse` (liveliness tokens carry none)."""


BATCHES: dict[str, tuple[str, str]] = {
    "module/state": ("computer/states", "states"),
    "module/setpoint": ("computer/setpoints", "setpoints"),
}
"""The per-module topics whose messages also travel batched, one message per module
computer: the batch's topic and the field that lists them (each exactly its own key's
message)."""


def message_of(key: str) -> type[Message] | None:
    """The message type a concrete key carries; None for a key that carries no message (a
    liveliness token); ValueError for a key outside the contract."""
    return MESSAGE_OF_TOPIC.get(keys.parse(key).topic)


def _field_schema(check: Any) -> dict[str, Any]:
    if check is fields.id_list:
        return {"type": "array", "maxItems": fields.MAX_MEMBERS,
                "items": {"type": "string", "pattern": f"^{fields.ID_PATTERN.pattern}$"},
                "uniqueItems": True}
    if check is fields.text_list:
        return {"type": "array", "maxItems": 32, "items": {"type": "string", "maxLength": 200}}
    if check is fields.arguments:
        return {"type": "object", "description": "named arguments: numbers, strings, "
                "booleans, lists of numbers, lists of lists of numbers"}
    kind, params = check.fast
    if kind == "messages":
        element = json_schema(params["cls"])
        del element["$schema"]
        return {"type": "array", "maxItems": params["max_len"], "items": element,
                "description": f"{params['cls'].NAME} maps, no two of one module"}
    if kind in ("float", "int"):
        out: dict[str, Any] = {"type": "number" if kind == "float" else "integer"}
        if math.isfinite(params["lo"]):
            out["minimum"] = params["lo"]
        if math.isfinite(params["hi"]):
            out["maximum"] = params["hi"]
        return out
    if kind == "bool":
        return {"type": "boolean"}
    if kind == "str":
        out = {"type": "string", "maxLength": params["max_len"]}
        if params["pattern"] is not None:
            out["pattern"] = f"^{params['pattern'].pattern}$"
        return out
    if kind == "enum":
        return {"type": "string", "enum": list(params["values"])}
    if kind == "vector":
        item: dict[str, Any] = {"type": "number"}
        if math.isfinite(params["lo"]):
            item["minimum"] = params["lo"]
        if math.isfinite(params["hi"]):
            item["maximum"] = params["hi"]
        n = params["n"]
        return {"type": "array", "items": item, "maxItems": n if n is not None
                else params["max_len"], **({"minItems": n} if n is not None else {})}
    raise TypeError(f"no JSON Schema for a field check of kind {kind!r}")


def json_schema(cls: type[Message]) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of one message type as it goes on the wire."""
    properties: dict[str, Any] = {"v": {"type": "integer", "minimum": 1,
                                        "maximum": SCHEMA_VERSION,
                                        "description": "major version of the wire contract"}}
    required = ["v"]
    for f in dataclasses.fields(cls):
        properties[f.name] = _field_schema(f.metadata["check"])
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            required.append(f.name)
    doc = (cls.__doc__ or "").strip().split("\n\n")[0]
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": cls.NAME,
            "description": " ".join(doc.split()), "type": "object",
            "properties": properties, "required": required}
