"""CAN protocols, pure (what an agent's driver and a drive or sensor node agree on): the MIT
motor protocol, ODrive CANSimple, co3mandr's sensor node, and the bus budget."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def node_id_of(module_ids: tuple[str, ...], module_id: str, options: Mapping[str, Any]) -> Any:
    """A module's CAN node id: its hardware option ``node_id``, by default its place in the
    rig from 1 (what the driver and the emulated drive both use)."""
    return options.get("node_id", module_ids.index(module_id) + 1)


def sensor_node_of(module_ids: tuple[str, ...], module_id: str, options: Mapping[str, Any]
                   ) -> Any:
    """A module's sensor node id: its hardware option ``sensor_node``, by default 32 + its place
    in the rig from 0 (clear of the drives' default ids, 1 and up)."""
    from schemas.can.sensor_node import SENSOR_NODES

    return options.get("sensor_node", SENSOR_NODES + module_ids.index(module_id))
