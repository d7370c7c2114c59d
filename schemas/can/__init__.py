"""CAN actuator protocols, pure (what an agent's driver and a drive agree on): the MIT motor
protocol, ODrive CANSimple, and the UDP carriage of CAN frames between the simulated drives and
the agents."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def node_id_of(module_ids: tuple[str, ...], module_id: str, options: Mapping[str, Any]) -> Any:
    """A module's CAN node id: its hardware option ``node_id``, by default its place in the
    rig from 1 (what the driver and the emulated drive both use)."""
    return options.get("node_id", module_ids.index(module_id) + 1)
