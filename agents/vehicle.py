"""A module's mobile base as its agent drives it (issue 31): the vehicle backends and the
pure rules of the coordinator's orders.

The coordinator orders a base to one of its sites (a BaseDrive on
``co3mandr/R/module/ID/drive``); the module's agent hands the order to its base's vehicle and
puts the vehicle's odometry on ``co3mandr/R/module/ID/odometry``, :data:`ODOMETRY_RATE` a
second (:mod:`schemas.odometry`). A vehicle is a backend, named by the rig file's
``[modules.mobile] vehicle``: ``sim`` (the simulated world's base, :class:`SimVehicle`),
``crew`` (carried by hand, :class:`agents.crew.CrewVehicle`), or
a lab's own through the entry-point group ``co3mandr.vehicles`` (a class of the
:class:`Vehicle` protocol). A module without ``[modules.mobile]`` stands where it was set
down and has no vehicle.

The rules (:class:`Orders`) keep a base safe whatever the network does: it follows only the
live coordinator's orders, newest first; an e-stop stops it at once, on the module's own
hearing of the e-stop, and it drives again only on a new order once the e-stop is released.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import threading
import time
from collections.abc import Callable, Sequence
from typing import Protocol

from runtime.bridge import Bridge, Inbox
from runtime.registry import Registry
from schemas import keys
from schemas.messages import EStop
from schemas.odometry import ODOMETRY_RATE, BaseDrive, BaseMotion, Odometry
from schemas.rig import ModuleSpec, Rig

log = logging.getLogger("co3mandr.agent")


class Vehicle(Protocol):
    """What drives a module's base: to a site, or to a stop; and its odometry."""

    def open(self) -> None:
        """Connect to the vehicle."""

    def drive(self, site: Sequence[float], heading: float) -> None:
        """Drive to ``site`` (world, m) turning to ``heading`` (rad), from where it is."""

    def stop(self) -> None:
        """Stop where it is, at once."""

    def odometry(self) -> Odometry | None:
        """Its newest odometry (None before the first); its ``fault`` says why it does not
        drive as ordered ("" while it does)."""

    def sense(self, moving: bool) -> None:
        """What the module's own IMU says of its base now (a vehicle with odometry of its
        own may pass it by)."""

    def close(self) -> None:
        """Stop and release the vehicle."""


class Orders:
    """Which of the coordinator's orders a base follows, pure: only those of the live
    coordinator (``epoch``), each newer than the last (``seq``); none while the e-stop is
    engaged. :meth:`take` says what to do with one; :meth:`on_estop` whether to stop now."""

    def __init__(self) -> None:
        self.estopped = False
        self.followed = 0  # the seq of the order followed last (0: none)
        self._epoch: int | None = None
        self.refused = ""  # why the last order was not followed ("" if it was)

    def on_estop(self, engage: bool) -> bool:
        """The e-stop engaged or released; True: stop the base now."""
        self.estopped = engage
        return engage

    def take(self, order: BaseDrive, live_epoch: int | None) -> str:
        """``"drive"``, ``"stop"`` or ``""`` (ignore it) for ``order`` while ``live_epoch``
        commands the rig (None: none does)."""
        if live_epoch is None or order.epoch != live_epoch:
            self.refused = f"an order of coordinator {order.epoch}, not the live one's"
            return "stop" if not order.go else ""
        if order.epoch == self._epoch and order.seq <= self.followed:
            return ""  # an old or repeated order
        if self.estopped and order.go:
            self.refused = "the e-stop is engaged: the base stays"
            return ""
        self._epoch, self.followed, self.refused = order.epoch, order.seq, ""
        return "drive" if order.go else "stop"


class SimVehicle:
    """The simulated world's base of a module (``co3mandr sim``): its orders go on
    ``co3mandr/R/sim/module/ID/drive`` and its odometry comes on
    ``co3mandr/R/sim/module/ID/odometry``."""

    def __init__(self, rig: Rig, spec: ModuleSpec, bridge: Bridge) -> None:
        self._rig, self._spec, self._bridge = rig, spec, bridge
        self._seq = 0
        self._newest: Odometry | None = None
        self._inbox: Inbox[Odometry] | None = None

    def open(self) -> None:
        """Take the simulated base's odometry; ready its orders' publisher."""
        rig, mid = self._rig.name, self._spec.id
        self._inbox = self._bridge.inbox(keys.sim_odometry(rig, mid), Odometry, 16)
        self._orders = self._bridge.publisher(keys.sim_drive(rig, mid))

    def _order(self, site: Sequence[float], heading: float, go: bool) -> None:
        self._seq += 1
        x, y, z = (float(v) for v in site)
        self._orders.put(BaseDrive(id=self._spec.id, epoch=0, seq=self._seq, site=(x, y, z),
                                   heading=float(heading), go=go))

    def drive(self, site: Sequence[float], heading: float) -> None:
        """Order the simulated base to ``site`` and ``heading``."""
        self._order(site, heading, True)

    def stop(self) -> None:
        """Order the simulated base to stop."""
        newest = self.odometry()
        self._order(newest.position if newest else (0.0, 0.0, 0.0), 0.0, False)

    def sense(self, moving: bool) -> None:
        """The simulated base has odometry of its own."""

    def odometry(self) -> Odometry | None:
        """The simulated base's newest odometry."""
        if self._inbox is not None:
            self._newest = self._inbox.newest() or self._newest
        return self._newest

    def close(self) -> None:
        """Stop the simulated base."""
        if self._inbox is not None:
            self.stop()


VEHICLES = Registry("vehicle", {"sim": "agents.vehicle:SimVehicle",
                               "crew": "agents.crew:CrewVehicle"},
                    group="co3mandr.vehicles")
"""The vehicle backends, by name: built in, and a lab's own through the entry-point group
``co3mandr.vehicles`` (a class taking the rig, the module and the process's bridge)."""


def create(rig: Rig, spec: ModuleSpec, bridge: Bridge) -> Vehicle | None:
    """The vehicle of a module's base (None for a module without ``[modules.mobile]``);
    ValueError naming the module and the known vehicles for an unknown one."""
    if spec.mobility is None:
        return None
    try:
        factory = VEHICLES.get(spec.mobility.vehicle)
    except ValueError as exc:
        raise ValueError(f"module {spec.id}: {exc}") from None
    vehicle: Vehicle = factory(rig, spec, bridge)
    return vehicle


class BaseDriver:
    """A module's base on the rig, in its agent's process: each pass (:data:`ODOMETRY_RATE` a
    second, on the asyncio loop, off the tension loop) it stops the vehicle on an e-stop,
    follows the coordinator's orders by :class:`Orders` and puts the vehicle's odometry.
    ``live_epoch``: the coordinator the module follows now (its agent's core's);
    ``on_motion``: the base's velocity (world, m/s) and heading, for its drum; ``clock``: the
    tension loop's (the sim's time on its clock), which that velocity is counted by;
    ``moving``: whether the module's IMU says its base moves (the vehicle is told)."""

    def __init__(self, rig: Rig, spec: ModuleSpec, bridge: Bridge, vehicle: Vehicle,
                 live_epoch: Callable[[], int | None],
                 on_motion: Callable[[tuple[float, float, float], float], None],
                 clock: Callable[[], float] = time.monotonic,
                 moving: Callable[[], bool] = lambda: False) -> None:
        self.rig, self.spec, self.bridge, self.vehicle = rig, spec, bridge, vehicle
        self.orders = Orders()
        self._live_epoch = live_epoch
        self._on_motion = on_motion
        self._clock = clock
        self._moving = moving
        self._last: Odometry | None = None
        self._motion = BaseMotion()
        self._seq = 0

    def start(self) -> None:
        """Open the vehicle; take orders and e-stops; ready the odometry's publisher."""
        rig, mid, b = self.rig.name, self.spec.id, self.bridge
        self.vehicle.open()
        self._drives = b.inbox(keys.module_drive(rig, mid), BaseDrive, 16)
        self._estops = b.inbox(keys.estop(rig), EStop, 16)
        self._odometry = b.publisher(keys.module_odometry(rig, mid))

    def step(self) -> Odometry | None:
        """One pass: e-stops, then orders (oldest first), then the odometry put (returned)."""
        vehicle, orders, mid = self.vehicle, self.orders, self.spec.id
        for estop in self._estops.drain():
            if orders.on_estop(estop.engage):
                vehicle.stop()
                log.warning("module %s: e-stop: its base stops", mid)
        for key, order in self._drives.drain_keyed():
            if order.id != mid:
                self.bridge.count_invalid(key, f"an order for module {order.id!r}")
                continue
            what = orders.take(order, self._live_epoch())
            if what == "drive":
                vehicle.drive(order.site, order.heading)
                log.info("module %s: its base drives to (%s) m", mid,
                         ", ".join(f"{v:.2f}" for v in order.site))
            elif what == "stop":
                vehicle.stop()
        vehicle.sense(self._moving())
        odometry = vehicle.odometry()
        if odometry is None:
            return None
        if odometry is not self._last:  # a new reading (the sim's come at its own pace)
            self._last = odometry
            self._on_motion(self._motion.update(odometry, self._clock()), odometry.heading)
        self._seq += 1
        out = dataclasses.replace(odometry, id=mid, seq=self._seq, order=orders.followed,
                                  fault=odometry.fault or orders.refused, stamp=time.time())
        self._odometry.put(out)
        return out

    async def run(self, halt: threading.Event) -> None:
        """Pass after pass until ``halt``; then the vehicle stops and is released."""
        try:
            while not halt.is_set():
                self.step()
                await asyncio.sleep(1.0 / ODOMETRY_RATE)
        finally:
            self.vehicle.close()
