"""The hardware backends a module can run on, by name: the registry alone, light to import
(the CLI's help reads its names). What a backend is: :mod:`agents.hardware`."""

from __future__ import annotations

from runtime.registry import Registry

HARDWARE = Registry("hardware backend", {
    "sim": "agents.sim_hardware:SimHardware",
    "mit-can": "agents.can.hardware:mit_can",
    "odrive-can": "agents.can.hardware:odrive_can",
    "mit-can-emulated": "agents.can.hardware:mit_can_emulated",
    "odrive-can-emulated": "agents.can.hardware:odrive_can_emulated",
    "can-sensor": "agents.can.sensors:CanSensors",
}, group="co3mandr.hardware")
"""The hardware backends, by name: built in, and a lab's own through the entry-point group
``co3mandr.hardware``."""
