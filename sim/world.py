"""The simulated world (docs/design.md) as a pure stepping model (no zenoh, no asyncio).

Payload: a rigid body (mass, inertia about its COM) under gravity, cable forces, an external
wrench and ground contact, optionally held to the x-z plane. Cable ``i`` runs from its exit point
``a_i`` to the attachment ``p + R b_i``; it is elastic with damping (``EA / L0`` per metre of
stretch) and goes slack when shorter than its unstretched length ``L0``: it never pushes.

A cable with weight (its module's ``[modules.cable] mass``, or ``[sim] cable_mass``) hangs
as Irvine's elastic catenary (:mod:`schemas.catenary`) of unstretched length ``L0``, followed
from step to step by a Newton step of its inverse: its load cell reads the pulley-end tension,
its direction encoders see the pulley-end tangent, and the payload feels the attachment-end
pull. The damping acts along the chord between the drum and the payload, outside the shape
(a damping force put into the shape, which the load cell reads, would move the shape the
coordinator works out from it: a loop of its own). With no weight it is the straight line
above.

Winch, in cable coordinates (``s`` = cable paid out, m; tension pulls it out, the motor reels it
in): ``m_eff s'' = T - F_motor - friction``, ``F_motor = kt i ratio / r``, ``m_eff`` the rotor and
drum inertia reflected to the cable; viscous plus Coulomb friction, with a stiction band inside
which friction holds the drum up to the Coulomb force; the motor current follows its command
through a first-order lag and is clamped to the current limit. A braked drum does not turn.
A drive whose command is older than ``command_timeout`` brakes, as a drive watchdog does.

Sensors: load cell (noise, bias), yaw/pitch encoders of the cable's direction at the exit point
in the module's own frame (quantised to ``encoder_bits``), drum encoder (``drum_encoder_counts``
per turn; angle 0 = the drum's zero, ``length_zero`` short of no cable paid out), measured
current, the module's IMU (gravity in its base's frame, with noise).

Each module stands where the sim says (:func:`true_base_poses`), not quite where the rig file
says; a base can slide or tip while the rig works (:meth:`World.shift_base`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from schemas import catenary
from schemas.frames import (
    base_rotations,
    exit_point,
    matrix_to_quat,
    rotation_vector_to_matrix,
    skew,
)
from schemas.odometry import BaseDrive, Odometry
from schemas.rig import GRAVITY, Drive, Rig
from sim.bases import CREW_SHAKE, MobileBase

GROUND_STIFFNESS = 2e5  # N/m, the floor the payload starts on
GROUND_FRICTION = 0.6  # Coulomb coefficient against sliding on the floor
GROUND_SLIP = 0.01  # m/s, the speed over which floor friction builds up
GROUND_TILT = 0.002
"""rad: how far the floor lets a resting payload tip under a moment of its weight times its
footprint's half-width (the most it holds: beyond it, the payload tips over its edge). On the
floor the payload also resists turning about the vertical, by Coulomb friction over that
half-width: without either, a resting payload spun and tipped under its cables' floors (a
point on the floor: the spatial rig's turned half a metre of cable in 5 s)."""
DRAG = 1.0  # N s/m: air and cable-bending losses of the swinging payload
ANGULAR_DRAG = 0.1  # N m s/rad


@dataclass(frozen=True, slots=True)
class Reading:
    """One module's raw sensor readings (the payload of its SensorFrame)."""

    load_cell: float
    yaw: float
    pitch: float
    drum_angle: float
    drum_speed: float
    current: float
    imu_accel: tuple[float, float, float]
    command_seq: int


@dataclass(frozen=True, slots=True)
class BasePose:
    """Where a module truly stands: its base (world, m), heading and tilt (rad), and what its
    drum's length reading lacks (m)."""

    base: tuple[float, float, float]
    heading: float
    tilt: tuple[float, float]
    length_zero: float


def true_base_poses(rig: Rig) -> list[BasePose]:
    """Each module's true base pose in the sim: the rig file's, off by a seeded error within
    ``rig.sim``'s ``base_error`` (a uniform point in that ball), ``heading_error``,
    ``tilt_error`` (each axis) and ``length_zero_error`` (seeded by ``placement_seed`` and
    the module's place)."""
    s = rig.sim
    out = []
    for place, spec in enumerate(rig.modules):
        rng = np.random.default_rng([s.placement_seed, place, 7])
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        offset = direction * s.base_error * rng.uniform() ** (1.0 / 3.0)
        base = np.asarray(spec.base_position) + offset
        e = rng.uniform(-1.0, 1.0, 4)
        out.append(BasePose(
            (float(base[0]), float(base[1]), float(base[2])),
            spec.heading + s.heading_error * float(e[0]),
            (spec.tilt[0] + s.tilt_error * float(e[1]), spec.tilt[1] + s.tilt_error * float(e[2])),
            spec.length_zero + s.length_zero_error * float(e[3])))
    return out


def mobile_bases(rig: Rig, poses: Sequence[BasePose]) -> dict[int, MobileBase]:
    """The mobile bases of a rig's modules (those with ``[modules.mobile]``), by module
    index, each at its true pose, its odometry's errors drawn within ``rig.sim``'s
    ``odometry_error`` and ``odometry_drift`` (seeded by ``placement_seed`` and its place)."""
    s = rig.sim
    out = {}
    for place, (spec, pose) in enumerate(zip(rig.modules, poses, strict=True)):
        if spec.mobility is None:
            continue
        e = np.random.default_rng([s.placement_seed, place, 13]).uniform(-1.0, 1.0, 2)
        crew = np.random.default_rng([s.placement_seed, place, 19]) \
            if spec.mobility.vehicle == "crew" else None
        out[place] = MobileBase(spec.mobility, pose.base, pose.heading,
                                s.odometry_error * float(e[0]), s.odometry_drift * float(e[1]),
                                crew, (0,) if s.planar else (0, 1))
    return out


def ground_tilt(rig: Rig, place: int, site: int | None) -> tuple[float, float]:
    """The tilt (roll, pitch, rad) of the ground at a module's site where its base stops:
    within ``rig.sim``'s ``tilt_error`` of level, seeded by the site."""
    e = np.random.default_rng([rig.sim.placement_seed, place, 17, -1 if site is None else site]
                              ).uniform(-1.0, 1.0, 2)
    return (rig.sim.tilt_error * float(e[0]), rig.sim.tilt_error * float(e[1]))


def true_drives(rig: Rig) -> list[Drive]:
    """Each module's true winch in the sim: its data sheet's (the rig file's winch without the
    settings ``hw identify`` writes into the module's table, so that identifying a module
    does not change what it is), each of its friction (Coulomb, breakaway, viscous, stiction
    band), torque constant, current lag and rotor inertia times a factor of its own from ``1
    +- rig.sim.winch_spread`` (uniform, seeded by ``rig.sim.winch_seed`` and the module's
    place in the rig), the friction then times ``rig.sim.friction_scale`` (a rig file whose
    friction is off by that much)."""
    s = rig.sim
    out = []
    for place, spec in enumerate(rig.modules):
        d = spec.datasheet or spec.drive
        rng = np.random.default_rng([s.winch_seed, place])
        f = (1.0 + s.winch_spread * rng.uniform(-1.0, 1.0, 7)).tolist()
        coulomb = d.friction_coulomb * f[0] * s.friction_scale
        out.append(dataclasses.replace(
            d, friction_coulomb=coulomb,
            friction_breakaway=max(d.friction_breakaway * f[1] * s.friction_scale, coulomb),
            friction_viscous=d.friction_viscous * f[2] * s.friction_scale,
            stiction_band=d.stiction_band * f[3], torque_constant=d.torque_constant * f[4],
            current_lag=d.current_lag * f[5], rotor_inertia=d.rotor_inertia * f[6]))
    return out


def hanging_rig(rig: Rig, module_id: str, mass: float) -> Rig:
    """The rig with ``mass`` kg hanging at rest from one module's cable, a metre under its
    exit point (or less, clear of the ground): the world's payload is that mass, attached at
    its centre (a load-cell calibration's bench; unhook the other cables)."""
    if not mass > 0.0:
        raise ValueError(f"a hanging mass must be positive, got {mass!r} kg")
    spec = rig.module(module_id)
    drop = min(1.0, spec.anchor[2] - rig.sim.ground_z - 0.3)
    modules = tuple(dataclasses.replace(m, attachment=(0.0, 0.0, 0.0)) if m.id == module_id
                    else m for m in rig.modules)
    start = (spec.anchor[0], spec.anchor[1], spec.anchor[2] - drop)
    return dataclasses.replace(
        rig, modules=modules, payload=dataclasses.replace(rig.payload, mass=mass),
        sim=dataclasses.replace(rig.sim, start_position=start))


class World:
    """The physical world behind every agent's ``sim`` hardware backend.

    ``step(dt)`` advances by ``dt`` in ``rig.sim.substeps`` substeps; ``command`` sets one
    module's current (or brake); ``read`` gives one module's sensor readings.
    """

    def __init__(self, rig: Rig, seed: int = 0, command_timeout: float | None = None) -> None:
        self.rig = rig
        self.t = 0.0
        self.command_timeout = rig.safety.safe_after if command_timeout is None else command_timeout
        self._rng = np.random.default_rng(seed)
        self.mass = rig.payload.mass
        self.inertia = np.asarray(rig.payload.inertia, dtype=float)
        self.planar = rig.sim.planar
        self.ground_z = rig.sim.ground_z
        # the floor's unloaded surface: the payload's weight sinks it to ground_z, where the
        # rig file says the payload rests (its home_position, the world frame's pose at rest:
        # 5.9 mm below it under the spatial rig's 120 kg, every base came out that much high)
        self._floor = self.ground_z + rig.payload.mass * GRAVITY / GROUND_STIFFNESS
        self.ids = rig.module_ids
        self._where = {module_id: i for i, module_id in enumerate(self.ids)}
        self.base_poses = true_base_poses(rig)
        self._exits = np.array([m.exit for m in rig.modules], dtype=float).reshape(-1, 3)
        self.anchors = np.zeros((len(self.ids), 3))
        self._creep: dict[int, tuple[np.ndarray, np.ndarray, float]] = {}
        self.mobile = mobile_bases(rig, self.base_poses)  # by module index
        self._driving: set[int] = set()
        self._place()
        self.attachments = rig.attachments_from_com()
        self.position = np.asarray(rig.sim.start_position, dtype=float)
        if self.position[2] <= self.ground_z:  # resting on the floor: start at equilibrium
            self.position[2] = self.ground_z
        self.velocity = np.zeros(3)
        self.rotation = np.eye(3)
        self.omega = np.zeros(3)
        self.external = np.zeros(6)
        self.fixed = False  # the payload is held by hand or tied down (see fix_payload)
        self.accel = np.zeros(3)
        self.drag, self.angular_drag = DRAG, ANGULAR_DRAG
        drives = true_drives(rig)
        self.drives = drives
        self.radius = np.array([d.drum_radius for d in drives])
        self.newtons_per_amp = np.array([d.newtons_per_amp() for d in drives])
        self.m_eff = np.array([d.reflected_mass() for d in drives])
        self.current_limit = np.array([d.current_limit for d in drives])
        self.current_lag = np.array([d.current_lag for d in drives])
        self.coulomb = np.array([d.friction_coulomb for d in drives])
        self.viscous = np.array([d.friction_viscous for d in drives])
        self.stiction_band = np.array([d.stiction_band for d in drives])
        # the true cables: the sim's own value, or each module's (what its controller assumes)
        self.ea = np.array([rig.sim.cable_ea or m.cable_ea for m in rig.modules])
        # N/m: the true cables' weight per metre (with any, they hang: _HangingStep)
        self.weight = GRAVITY * np.array([m.cable_mass if rig.sim.cable_mass is None
                                          else rig.sim.cable_mass for m in rig.modules])
        self.hangs = bool(np.any(self.weight > 0.0))  # then every cable is a catenary
        self._hanging: tuple[np.ndarray, np.ndarray] | None = None  # (H, V) of the last step
        n = len(self.ids)
        self.paid_out = self.geometry()[2].copy()  # s: unstretched cable paid out, m
        self.speed = np.zeros(n)  # ds/dt, m/s (positive: paying out)
        self.current = np.zeros(n)  # A, after the current loop
        self.current_cmd = np.zeros(n)  # A
        self.brake = np.ones(n, dtype=bool)  # drives start braked, until commanded
        self.command_t = np.full(n, -math.inf)  # world time of each module's last command
        self.command_seq = np.zeros(n, dtype=np.int64)
        self.cut = np.zeros(n, dtype=bool)  # injected fault: the cable is cut
        self.dropped = np.zeros(n, dtype=bool)  # injected fault: the load cell reads NaN
        self.jammed = np.zeros(n, dtype=bool)  # injected fault: the drum does not turn
        # injected faults of load cells, by place: (stuck at, or None; drift N/s; since)
        self._load_cell_faults: dict[int, tuple[float | None, float, float]] = {}
        self.tensions = np.zeros(n)
        self._cable_mass = self.mass / max(n, 1)  # the mass each cable's damping acts on
        self._damping_factor = 2.0 * rig.sim.cable_damping_ratio * math.sqrt(self._cable_mass)
        self._inertia_inv = np.linalg.inv(self.inertia)
        # the constants of the step in floats (:class:`_Step`)
        self._cables = list(zip(self.anchors.tolist(), self.attachments.tolist(), strict=True))
        self._imu_noise = rig.sim.imu_noise
        self._inertia, self._inertia_inverse = self.inertia.tolist(), self._inertia_inv.tolist()
        self._ea, self._npa, self._m_eff = (self.ea.tolist(), self.newtons_per_amp.tolist(),
                                            self.m_eff.tolist())
        self._limit, self._band = self.current_limit.tolist(), self.stiction_band.tolist()
        self._coulomb, self._viscous = self.coulomb.tolist(), self.viscous.tolist()
        self._breakaway = [d.friction_breakaway for d in drives]
        self._ground_damping = 2.0 * math.sqrt(GROUND_STIFFNESS * self.mass)
        # the half-width the payload stands on: its attachment points' horizontal reach
        self._foot = max(0.05, float(np.mean(np.hypot(self.attachments[:, 0],
                                                      self.attachments[:, 1]))))
        self._tilt_inertia = float(np.max(np.linalg.eigvalsh(self.inertia)))
        self._radius = self.radius.tolist()
        self._lag: tuple[float, list[float]] = (math.nan, [])
        self._units = self.geometry()[0]  # cable directions after the last step
        self._bias, self._gain = rig.sim.load_cell_bias, rig.sim.load_cell_scale
        self._noise = rig.sim.load_cell_noise
        self._angle_step = 2.0 * math.pi / 2**rig.sim.encoder_bits
        self._drum_step = 2.0 * math.pi / rig.sim.drum_encoder_counts
        self._frozen: dict[int, Reading] = {}
        self._readings: list[Reading] = []
        self._sampled_t = math.nan

    # ------------------------------------------------------------------ inputs

    def index(self, module_id: str) -> int:
        """Position of a module in the rig; KeyError naming it if unknown."""
        i = self._where.get(module_id)
        if i is None:
            raise KeyError(f"no module {module_id!r} in rig {self.rig.name}")
        return i

    def command(self, module_id: str, current: float, brake: bool = False, seq: int = 0) -> None:
        """A module's actuator command: motor current (A), or a locked drum."""
        i = self.index(module_id)
        self.current_cmd[i] = float(current) if math.isfinite(current) else 0.0
        self.brake[i] = bool(brake)
        self.command_t[i] = self.t
        self.command_seq[i] = seq

    def set_external_wrench(self, wrench: np.ndarray) -> None:
        """An external wrench on the payload (world frame, about the COM), held until replaced."""
        self.external = np.asarray(wrench, dtype=float).copy()

    def fix_payload(self, position: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Hold the payload by hand: from now on it is where it is put and moves only at the
        given velocity (none: tied to the ground); the cables and winches still act. The
        paper's E1 ties a cable to the ground, its E2 pulls the cable out and in by hand."""
        self.fixed = True
        self.position = np.asarray(position, dtype=float).copy()
        self.velocity = np.zeros(3) if velocity is None else np.asarray(velocity, float).copy()
        self.omega = np.zeros(3)
        self.accel = np.zeros(3)

    def hang_still(self, module_id: str) -> None:
        """The payload hanging at rest from this module's cable alone: the cable paid out
        short of its length by the stretch that holds the payload's weight (a mass hung and
        left to settle, not dropped onto a cable at its unstretched length)."""
        i = self.index(module_id)
        length = float(self.geometry()[2][i])
        weight = self.mass * GRAVITY
        self.paid_out[i] = length * self.ea[i] / (self.ea[i] + weight)
        self.tensions = self.cable_tensions()

    def _place(self) -> None:
        """The exit points and base orientations from where the modules stand now."""
        rotations = base_rotations(np.array([p.heading for p in self.base_poses]),
                                   np.array([p.tilt for p in self.base_poses]))
        self.base_rotations = list(rotations)
        self.anchors[:] = exit_point(np.array([p.base for p in self.base_poses]), rotations,
                                     self._exits)
        self._base_t = [r.T.tolist() for r in self.base_rotations]
        self._gravity = [(GRAVITY * r[2][0], GRAVITY * r[2][1], GRAVITY * r[2][2])
                         for r in (rot.tolist() for rot in self.base_rotations)]
        if hasattr(self, "attachments"):
            self._cables = list(zip(self.anchors.tolist(), self.attachments.tolist(),
                                    strict=True))

    def shift_base(self, module_id: str, offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
                   tilt: tuple[float, float] = (0.0, 0.0), over: float = 0.0) -> None:
        """Injected fault (``anchor-shift``): the module's base slides by ``offset`` (m, world)
        and tips by ``tilt`` (roll, pitch, rad), at once or creeping over ``over`` s."""
        i = self.index(module_id)
        if over > 0.0:
            self._creep[i] = (np.asarray(offset, float) / over, np.asarray(tilt, float) / over,
                              self.t + over)
            return
        self._move_base(i, np.asarray(offset, float), np.asarray(tilt, float))

    def _move_base(self, i: int, offset: np.ndarray, tilt: np.ndarray) -> None:
        p = self.base_poses[i]
        self.base_poses[i] = dataclasses.replace(
            p, base=tuple((np.asarray(p.base) + offset).tolist()),
            tilt=(p.tilt[0] + float(tilt[0]), p.tilt[1] + float(tilt[1])))
        self._place()

    def _creep_bases(self, dt: float) -> None:
        for i, (speed, tilt_rate, until) in list(self._creep.items()):
            step = min(dt, max(until - (self.t - dt), 0.0))
            self._move_base(i, speed * step, tilt_rate * step)
            if self.t >= until:
                del self._creep[i]

    def drive_base(self, module_id: str, site: Sequence[float], heading: float) -> float:
        """A module on a mobile base drives to one of its sites (world, m) and ``heading``
        (rad), from now; returns the drive's duration (s). ValueError for a module that has
        no mobile base, a place that is not its site, or a base that drives already."""
        duration = self._base(module_id).drive_to(site, heading, self.t)
        self._driving.add(self.index(module_id))
        return duration

    def stop_base(self, module_id: str) -> None:
        """A driving base stops where it is now (ValueError for a module without one)."""
        self._base(module_id).stop(self.t)
        self._drive_bases()

    def take_order(self, order: BaseDrive) -> None:
        """A base's vehicle takes an order: it stops where it is and, told to go, drives from
        there to the order's site (ValueError for a module without a base or a place that is
        not its site, as :meth:`drive_base`)."""
        self.stop_base(order.id)
        if order.go:
            self.drive_base(order.id, order.site, order.heading)

    def odometry(self, module_id: str) -> Odometry:
        """What a mobile base's odometry says (ValueError for a module without one)."""
        return self._base(module_id).odometry(module_id)

    def _base(self, module_id: str) -> MobileBase:
        base = self.mobile.get(self.index(module_id))
        if base is None:
            raise ValueError(f"module {module_id} has no mobile base ([modules.mobile])")
        return base

    def _drive_bases(self) -> None:
        """The driving bases' step: each base where its drive has it now; where one stops,
        the ground there tips it anew (seeded, within ``tilt_error``)."""
        for i in list(self._driving):
            base, pose = self.mobile[i], self.base_poses[i]
            arrived = base.step(self.t)
            tilt = pose.tilt if not arrived else ground_tilt(self.rig, i, base.site)
            self.base_poses[i] = dataclasses.replace(
                pose, base=(float(base.position[0]), float(base.position[1]),
                            float(base.position[2])), heading=base.heading, tilt=tilt)
            if not base.moving:  # arrived, or stopped on the way
                self._driving.discard(i)
        self._place()

    def cut_cable(self, module_id: str) -> None:
        """Injected fault: the cable breaks."""
        self.cut[self.index(module_id)] = True

    def drop_sensor(self, module_id: str, dropped: bool = True) -> None:
        """Injected fault: the module's load cell drops out (its channel reads NaN, as an
        analog input out of range does)."""
        self.dropped[self.index(module_id)] = dropped

    def stick_motor(self, module_id: str, stuck: bool = True) -> None:
        """Injected fault: the module's drum jams (it stops turning whatever the motor does;
        the drive does not know)."""
        self.jammed[self.index(module_id)] = stuck

    def stick_load_cell(self, module_id: str, stuck: bool = True) -> None:
        """Injected fault: the module's load cell reads, from now on, what it reads now."""
        i = self.index(module_id)
        if stuck:
            self._load_cell_faults[i] = (self.read(module_id).load_cell, 0.0, self.t)
        else:
            self._load_cell_faults.pop(i, None)

    def drift_load_cell(self, module_id: str, rate: float) -> None:
        """Injected fault: the module's load cell runs off from now at ``rate`` N/s (an
        amplifier's drift, a strain gauge coming unglued); 0 clears it."""
        i = self.index(module_id)
        if rate:
            self._load_cell_faults[i] = (None, rate, self.t)
        else:
            self._load_cell_faults.pop(i, None)

    def freeze_sensors(self, module_id: str, frozen: bool = True) -> None:
        """Injected fault: the module's readings stop changing."""
        i = self.index(module_id)
        if frozen:
            self._frozen[i] = self.read(module_id)
        else:
            self._frozen.pop(i, None)

    # ------------------------------------------------------------------ physics

    def geometry(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per cable: unit vector toward the exit point, lever arm ``R b``, length."""
        levers = self.attachments @ self.rotation.T
        spans = self.anchors - (self.position + levers)
        lengths = np.sqrt(np.add.reduce(spans * spans, 1))
        return spans / lengths[:, None], levers, lengths

    def _tensions(self, units: np.ndarray, levers: np.ndarray,
                  lengths: np.ndarray) -> np.ndarray:
        # the attachment points' velocity, v + omega x l, as one product with skew(omega)
        point_velocity = levers @ skew(self.omega).T + self.velocity
        lengthening = -np.add.reduce(units * point_velocity, 1)
        stretch = lengths - self.paid_out
        k = self.ea / np.maximum(self.paid_out, 1e-3)
        c = self._damping_factor * np.sqrt(k)
        tensions = np.maximum(k * stretch + c * (lengthening - self.speed), 0.0)
        return np.where((stretch > 0.0) & ~self.cut, tensions, 0.0)

    def _lag_factors(self, h: float) -> list[float]:
        """Each current loop's first-order step over ``h`` s (kept for the last ``h``)."""
        if self._lag[0] != h:
            self._lag = (h, [1.0 - math.exp(-h / lag) for lag in self.current_lag.tolist()])
        return self._lag[1]

    def cable_tensions(self) -> np.ndarray:
        """Each cable's tension now at its module (the load cell's): elastic plus damping when
        stretched, zero when slack or cut."""
        if self.hangs:
            step = _HangingStep(self)
            step.tensions(*step.geometry())
            return step.load_cells(None)
        return self._tensions(*self.geometry())

    def cable_shapes(self, points: int = 41) -> tuple[np.ndarray, np.ndarray]:
        """Each cable's most off its chord (m, across it; its shape sampled at ``points``
        points) and its end's turn off its chord at its exit point (rad): zero for straight
        cables."""
        n = len(self.ids)
        if self._hanging is None:
            return np.zeros(n), np.zeros(n)
        h, v = self._hanging
        sags = np.array([catenary.mid_span_sag(float(h[i]), float(v[i]),
                                               float(self.paid_out[i]), float(self.weight[i]),
                                               float(self.ea[i]), points)
                         for i in range(n)])
        turns = np.arccos(np.clip(np.einsum("ij,ij->i", self.geometry()[0], self._units),
                                  -1.0, 1.0))
        return sags, turns

    def step(self, dt: float) -> None:
        """Advance the world by ``dt`` seconds, in ``rig.sim.substeps`` substeps.

        The step is plain arithmetic on floats (:class:`_Step`): for a handful of cables,
        numpy's call overhead was most of its cost. The state stays in the arrays, read at
        the step's start and written at its end, so that whatever changes them between two
        steps (a fault, a test) is seen."""
        n = self.rig.sim.substeps
        kind = _HangingStep if self.hangs else \
            _ArrayStep if len(self.ids) >= VECTOR_FROM else _Step
        kind(self).run(dt / n, n)
        if self._creep:
            self._creep_bases(dt)
        if self._driving:
            self._drive_bases()

    # ------------------------------------------------------------------ outputs

    def read(self, module_id: str) -> Reading:
        """One module's sensor readings now, with noise and quantisation (every module's are
        sampled together, once per step: one noise draw and one vectorised pass)."""
        i = self.index(module_id)
        if i in self._frozen:
            return self._frozen[i]
        if self._sampled_t != self.t or not self._readings:
            self._sample()
        return self._readings[i]

    def _sample(self) -> None:
        n = len(self.ids)
        noise = self._rng.normal(0.0, self._noise, n).tolist()
        imu = self._rng.normal(0.0, self._imu_noise, (n, 3)).tolist() if self._imu_noise \
            else [(0.0, 0.0, 0.0)] * n
        carried = [i for i in self._driving if self.mobile[i].crew is not None]
        if carried:  # a base carried by hand shakes
            imu = [list(v) for v in imu]
            for i in carried:
                shake = self._rng.normal(0.0, CREW_SHAKE, 3).tolist()
                imu[i] = [imu[i][k] + shake[k] for k in range(3)]
        a, drum_step, bias, gain = self._angle_step, self._drum_step, self._bias, self._gain
        readings = []
        for (ux, uy, uz), tension, e, dropped, s, speed, radius, current, seq, rt, g, ge, p \
                in zip(self._units.tolist(), self.tensions.tolist(), noise,
                       self.dropped.tolist(), self.paid_out.tolist(), self.speed.tolist(),
                       self._radius, self.current.tolist(), self.command_seq.tolist(),
                       self._base_t, self._gravity, imu, self.base_poses, strict=True):
            # the encoders see the cable from the exit point toward the attachment (-u), in
            # the module's own frame
            (r0, r1, r2) = rt
            dx = -(r0[0] * ux + r0[1] * uy + r0[2] * uz)
            dy = -(r1[0] * ux + r1[1] * uy + r1[2] * uz)
            dz = -(r2[0] * ux + r2[1] * uy + r2[2] * uz)
            yaw = math.atan2(dy, dx)
            pitch = math.atan2(dz, math.hypot(dx, dy))
            readings.append(Reading(
                load_cell=math.nan if dropped else gain * tension + bias + e,
                yaw=round(yaw / a) * a, pitch=round(pitch / a) * a,
                drum_angle=round((s - p.length_zero) / radius / drum_step) * drum_step,
                drum_speed=speed / radius, current=current,
                imu_accel=(g[0] + ge[0], g[1] + ge[1], g[2] + ge[2]), command_seq=seq))
        for i, (stuck, rate, since) in self._load_cell_faults.items():
            r = readings[i]
            value = stuck if stuck is not None else r.load_cell + rate * (self.t - since)
            readings[i] = dataclasses.replace(r, load_cell=value)
        self._readings = readings
        self._sampled_t = self.t

    def quaternion(self) -> np.ndarray:
        """The payload's orientation as a unit quaternion (w, x, y, z)."""
        return matrix_to_quat(self.rotation)

    def energy(self) -> float:
        """Kinetic + gravitational + elastic energy of payload, cables and drums (J), the
        cables taken as straight (a hanging cable's own weight and sag are not counted)."""
        inertia_world = self.rotation @ self.inertia @ self.rotation.T
        kinetic = 0.5 * self.mass * float(self.velocity @ self.velocity)
        kinetic += 0.5 * float(self.omega @ inertia_world @ self.omega)
        kinetic += 0.5 * float(np.sum(self.m_eff * self.speed**2))
        potential = self.mass * GRAVITY * float(self.position[2])
        stretch = np.where(self.cut, 0.0, np.maximum(self.geometry()[2] - self.paid_out, 0.0))
        potential += float(np.sum(0.5 * self.ea / np.maximum(self.paid_out, 1e-3) * stretch**2))
        depth = self._floor - float(self.position[2])
        if depth > 0.0:
            potential += 0.5 * GROUND_STIFFNESS * depth**2
        return kinetic + potential



class _Step:
    """One :meth:`World.step` in plain floats: the world's arrays as lists, its substeps, and
    the lists written back. The physics is the module docstring's, term for term."""

    def __init__(self, w: World) -> None:
        self.w = w
        self.p = w.position.tolist()
        self.v = w.velocity.tolist()
        self.om = w.omega.tolist()
        self.r = w.rotation.tolist()
        # each cable's state: lists here, arrays in _ArrayStep
        self.s, self.speed, self.current, self.brake = (
            self._per_cable(a) for a in (w.paid_out, w.speed, w.current, w.brake))
        self.t = w.t

    @staticmethod
    def _per_cable(values: np.ndarray) -> Any:
        return values.tolist()

    def run(self, h: float, substeps: int) -> None:
        """``substeps`` substeps of ``h`` s, then the state back into the world."""
        w = self.w
        geometry = self.geometry()
        tensions: list[float] = []
        accel = w.accel.tolist()
        for _ in range(substeps):
            tensions = self.tensions(*geometry)
            self.winches(h, tensions)
            if w.fixed:
                self.p = [x + h * y for x, y in zip(self.p, self.v, strict=True)]
                self.t += h
            else:
                accel = self.payload(h, geometry[0], geometry[1], tensions)
            geometry = self.geometry()
        w.position, w.velocity = np.array(self.p), np.array(self.v)
        w.omega, w.rotation = np.array(self.om), np.array(self.r)
        w.paid_out, w.speed = np.array(self.s), np.array(self.speed)
        w.current, w.brake = np.array(self.current), np.array(self.brake, dtype=bool)
        w.tensions, w.t = self.load_cells(tensions), self.t
        if not w.fixed:
            w.accel = np.array(accel)
        w._units = self.directions(geometry)

    def load_cells(self, tensions: Any) -> np.ndarray:
        """What the load cells read after the step: each cable's tension at its module."""
        return np.array(tensions)

    def directions(self, geometry: tuple[Any, Any, Any]) -> np.ndarray:
        """What the direction encoders see after the step: each cable's unit vector from its
        attachment toward its exit point (at the exit point)."""
        return np.array(geometry[0])

    def geometry(self) -> tuple[list[list[float]], list[list[float]], list[float]]:
        """Per cable: unit vector toward the exit point, lever arm ``R b``, length."""
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self.r
        px, py, pz = self.p
        units, levers, lengths = [], [], []
        for (ax, ay, az), (bx, by, bz) in self.w._cables:
            lx = r00 * bx + r01 * by + r02 * bz
            ly = r10 * bx + r11 * by + r12 * bz
            lz = r20 * bx + r21 * by + r22 * bz
            dx, dy, dz = ax - px - lx, ay - py - ly, az - pz - lz
            length = math.sqrt(dx * dx + dy * dy + dz * dz)
            units.append([dx / length, dy / length, dz / length])
            levers.append([lx, ly, lz])
            lengths.append(length)
        return units, levers, lengths

    def tensions(self, units: list[list[float]], levers: list[list[float]],
                 lengths: list[float]) -> list[float]:
        """Each cable's tension: elastic plus damping when stretched, zero when slack."""
        w = self.w
        vx, vy, vz = self.v
        wx, wy, wz = self.om
        damping = w._damping_factor
        out = []
        for (ux, uy, uz), (lx, ly, lz), length, s, speed, ea, cut in zip(
                units, levers, lengths, self.s, self.speed, w._ea, w.cut.tolist(),
                strict=True):
            stretch = length - s
            if stretch <= 0.0 or cut:
                out.append(0.0)
                continue
            # the attachment point's velocity, v + omega x l, along the cable (lengthening)
            lengthening = -(ux * (vx + wy * lz - wz * ly) + uy * (vy + wz * lx - wx * lz) +
                            uz * (vz + wx * ly - wy * lx))
            k = ea / max(s, 1e-3)
            out.append(max(k * stretch + damping * math.sqrt(k) * (lengthening - speed), 0.0))
        return out

    def winches(self, h: float, tensions: list[float]) -> None:
        """Each drum under its cable's tension, its motor, its friction and its brake."""
        w = self.w
        late = self.t - w.command_timeout  # the drive's watchdog: a command older brakes
        lag = w._lag_factors(h)
        current, speed, paid_out, brake = self.current, self.speed, self.s, self.brake
        for i, (tension, cmd, limit, npa, m, band, coulomb, breakaway, viscous, commanded,
                jammed) in enumerate(zip(tensions, w.current_cmd.tolist(), w._limit, w._npa,
                                         w._m_eff, w._band, w._coulomb, w._breakaway,
                                         w._viscous, w.command_t.tolist(), w.jammed.tolist(),
                                         strict=True)):
            braked = brake[i] = brake[i] or commanded < late
            target = min(max(cmd, -limit), limit)
            current[i] += lag[i] * (target - current[i])
            drive = tension - npa * current[i]
            v = speed[i]
            if abs(v) < band:  # stuck: friction holds up to the breakaway force
                friction = -min(max(drive + m * v / h, -breakaway), breakaway)
            else:
                friction = -coulomb if v > 0.0 else coulomb
            friction -= viscous * v
            speed[i] = 0.0 if braked or jammed else v + h * (drive + friction) / m
            paid_out[i] = max(paid_out[i] + h * speed[i], 1e-3)

    def payload(self, h: float, units: list[list[float]], levers: list[list[float]],
                tensions: list[float]) -> list[float]:
        """The rigid payload under its cables, gravity, the external wrench, drag and the
        ground, one semi-implicit Euler substep; its acceleration."""
        w = self.w
        fx, fy, fz, mx, my, mz = self.cable_wrench(units, levers, tensions)
        ex, ey, ez, emx, emy, emz = w.external.tolist()
        gfx, gfy, gfz, gmx, gmy, gmz = self.ground()
        vx, vy, vz = self.v
        wx, wy, wz = self.om
        drag, spin_drag, mass = w.drag, w.angular_drag, w.mass
        fx += ex + gfx - drag * vx
        fy += ey + gfy - drag * vy
        fz += ez + gfz - mass * GRAVITY - drag * vz
        mx += emx + gmx - spin_drag * wx
        my += emy + gmy - spin_drag * wy
        mz += emz + gmz - spin_drag * wz
        if w.planar:
            fy = mx = mz = 0.0
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self.r
        # in the body frame: the gyroscopic term and the moment, then back to the world
        bx = r00 * wx + r10 * wy + r20 * wz
        by = r01 * wx + r11 * wy + r21 * wz
        bz = r02 * wx + r12 * wy + r22 * wz
        (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = w._inertia
        hx = i00 * bx + i01 * by + i02 * bz
        hy = i10 * bx + i11 * by + i12 * bz
        hz = i20 * bx + i21 * by + i22 * bz
        qx = r00 * mx + r10 * my + r20 * mz - (by * hz - bz * hy)
        qy = r01 * mx + r11 * my + r21 * mz - (bz * hx - bx * hz)
        qz = r02 * mx + r12 * my + r22 * mz - (bx * hy - by * hx)
        (j00, j01, j02), (j10, j11, j12), (j20, j21, j22) = w._inertia_inverse
        ax_ = j00 * qx + j01 * qy + j02 * qz
        ay_ = j10 * qx + j11 * qy + j12 * qz
        az_ = j20 * qx + j21 * qy + j22 * qz
        alpha = (r00 * ax_ + r01 * ay_ + r02 * az_, r10 * ax_ + r11 * ay_ + r12 * az_,
                 r20 * ax_ + r21 * ay_ + r22 * az_)
        accel = [fx / mass, fy / mass, fz / mass]
        # semi-implicit Euler: velocities first, then positions with the new velocities
        vx, vy, vz = vx + h * accel[0], vy + h * accel[1], vz + h * accel[2]
        wx, wy, wz = wx + h * alpha[0], wy + h * alpha[1], wz + h * alpha[2]
        if w.planar:
            vy = wx = wz = 0.0
        self.v, self.om = [vx, vy, vz], [wx, wy, wz]
        px, py, pz = self.p
        self.p = [px + h * vx, py + h * vy, pz + h * vz]
        if wx or wy or wz:
            self.r = _turn(h * wx, h * wy, h * wz, self.r)
        self.t += h
        return accel

    @staticmethod
    def cable_wrench(units: Any, levers: Any, tensions: Any) -> list[float]:
        """The cables' pull on the payload and its moment about the COM."""
        fx = fy = fz = mx = my = mz = 0.0
        for (ux, uy, uz), (lx, ly, lz), tension in zip(units, levers, tensions, strict=True):
            gx, gy, gz = ux * tension, uy * tension, uz * tension
            fx, fy, fz = fx + gx, fy + gy, fz + gz
            mx, my, mz = mx + ly * gz - lz * gy, my + lz * gx - lx * gz, mz + lx * gy - ly * gx
        return [fx, fy, fz, mx, my, mz]

    def ground(self) -> tuple[float, float, float, float, float, float]:
        """The floor's push, friction and moment on the payload (none above it): it stands
        level on a footprint (see :data:`GROUND_TILT`)."""
        w = self.w
        depth = w._floor - self.p[2]
        if not depth > 0.0:
            return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        vx, vy, vz = self.v
        wx, wy, wz = self.om
        normal = max(0.0, GROUND_STIFFNESS * depth - w._ground_damping * vz)
        holds = normal * w._foot  # the most moment the footprint takes before it tips
        stiffness = holds / GROUND_TILT
        damping = 2.0 * math.sqrt(stiffness * w._tilt_inertia)
        (_, _, r02), (_, _, r12), _ = self.r  # the payload's up, tipped toward x and y
        tx, ty = stiffness * r12 - damping * wx, -stiffness * r02 - damping * wy
        size = math.hypot(tx, ty)
        if size > holds:
            tx, ty = tx * holds / size, ty * holds / size
        twist = -GROUND_FRICTION * holds * math.tanh(wz * w._foot / GROUND_SLIP)
        return (-GROUND_FRICTION * normal * math.tanh(vx / GROUND_SLIP),
                -GROUND_FRICTION * normal * math.tanh(vy / GROUND_SLIP), normal, tx, ty, twist)


class _ArrayStep(_Step):
    """One :meth:`World.step` over arrays: :class:`_Step`'s physics, term for term, for many
    cables (from :data:`VECTOR_FROM`; its cost then barely grows with them)."""

    def __init__(self, w: World) -> None:
        super().__init__(w)
        self._breakaway = np.asarray(w._breakaway)

    @staticmethod
    def _per_cable(values: np.ndarray) -> Any:
        return values.copy()

    def geometry(self) -> tuple[Any, Any, Any]:
        levers = self.w.attachments @ np.asarray(self.r).T
        d = self.w.anchors - np.asarray(self.p) - levers
        lengths = np.sqrt(np.einsum("ij,ij->i", d, d))
        return d / lengths[:, None], levers, lengths

    def tensions(self, units: Any, levers: Any, lengths: Any) -> Any:
        w = self.w
        point = np.asarray(self.v) + np.cross(np.asarray(self.om), levers)
        lengthening = -np.einsum("ij,ij->i", units, point)
        k = w.ea / np.maximum(self.s, 1e-3)
        pull = np.maximum(k * (lengths - self.s) + w._damping_factor * np.sqrt(k)
                          * (lengthening - self.speed), 0.0)
        return np.where((lengths - self.s <= 0.0) | w.cut, 0.0, pull)

    def winches(self, h: float, tensions: Any) -> None:
        w = self.w
        self.brake = braked = self.brake | (w.command_t < self.t - w.command_timeout)
        target = np.clip(w.current_cmd, -w.current_limit, w.current_limit)
        self.current = self.current + np.asarray(w._lag_factors(h)) * (target - self.current)
        drive = tensions - w.newtons_per_amp * self.current
        v = self.speed
        stuck = np.abs(v) < w.stiction_band
        friction = np.where(stuck, -np.clip(drive + w.m_eff * v / h, -self._breakaway,
                                            self._breakaway),
                            np.where(v > 0.0, -w.coulomb, w.coulomb)) - w.viscous * v
        self.speed = np.where(braked | w.jammed, 0.0, v + h * (drive + friction) / w.m_eff)
        self.s = np.maximum(self.s + h * self.speed, 1e-3)

    @staticmethod
    def cable_wrench(units: Any, levers: Any, tensions: Any) -> list[float]:
        return _ArrayStep.wrench_of(units * tensions[:, None], levers)

    @staticmethod
    def wrench_of(pull: Any, levers: Any) -> list[float]:
        """The cables' ``pull`` (n x 3) on the payload and its moment about the COM."""
        return [*pull.sum(axis=0).tolist(), *np.cross(levers, pull).sum(axis=0).tolist()]


class _HangingStep(_ArrayStep):
    """One :meth:`World.step` over arrays with cables that hang (:mod:`schemas.catenary`):
    each substep follows every cable's end forces by a Newton step from the last, and the
    payload feels the attachment-end pulls, the drum the pulley-end tension, both with the
    damping along the chord; the load cells read the static catenaries' tensions."""

    def __init__(self, w: World) -> None:
        super().__init__(w)
        self._pull = np.zeros((len(w.ids), 3))
        self._tangent = np.array(w._units, dtype=float)
        self._static = np.zeros(len(w.ids))  # the static catenaries' pulley-end tensions

    def tensions(self, units: Any, levers: Any, lengths: Any) -> Any:
        w = self.w
        chord = units * lengths[:, None]  # attachment to exit point
        flat, across = catenary.level(chord)
        s = np.asarray(self.s)
        if w._hanging is None:
            h, v = catenary.end_forces(flat, chord[:, 2], s, w.weight, w.ea)
        else:
            h, v = catenary.track(flat, chord[:, 2], s, w.weight, w.ea, w._hanging)
            if not (np.all(np.isfinite(h)) and np.all(np.isfinite(v))):
                h, v = catenary.end_forces(flat, chord[:, 2], s, w.weight, w.ea)
        w._hanging = (h, v)
        pulley = np.where(w.cut, 0.0, np.hypot(h, v))
        # the damping, along the chord, acts between the drum and the payload: the shape
        # (and with it the load cell and the encoders) is the static catenary's
        point = np.asarray(self.v) + np.cross(np.asarray(self.om), levers)
        lengthening = -np.einsum("ij,ij->i", units, point)
        k = w.ea / np.maximum(s, 1e-3)
        damping = np.where(w.cut, 0.0, w._damping_factor * np.sqrt(k) * (lengthening - self.speed))
        damping = np.maximum(damping, -pulley)  # a cable never pushes
        tangent, pull = catenary.ends(across, h, v, w.weight * s)
        self._tangent = np.where(w.cut[:, None], units, tangent)  # a cut cable's: its chord
        self._pull = np.where(w.cut[:, None], 0.0, pull) + units * damping[:, None]
        self._static = pulley
        return pulley + damping

    def cable_wrench(self, units: Any, levers: Any, tensions: Any) -> list[float]:  # type: ignore[override]
        return self.wrench_of(self._pull, levers)

    def load_cells(self, tensions: Any) -> np.ndarray:
        return np.array(self._static)

    def directions(self, geometry: tuple[Any, Any, Any]) -> np.ndarray:
        return self._tangent.copy()


VECTOR_FROM = 40  # cables from which a world step runs over arrays, not plain floats


def _turn(x: float, y: float, z: float, r: list[list[float]]) -> list[list[float]]:
    """``rotation_vector_to_matrix((x, y, z)) @ r``, in floats."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = \
        rotation_vector_to_matrix((x, y, z)).tolist()
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r
    return [[a00 * r00 + a01 * r10 + a02 * r20, a00 * r01 + a01 * r11 + a02 * r21,
             a00 * r02 + a01 * r12 + a02 * r22],
            [a10 * r00 + a11 * r10 + a12 * r20, a10 * r01 + a11 * r11 + a12 * r21,
             a10 * r02 + a11 * r12 + a12 * r22],
            [a20 * r00 + a21 * r10 + a22 * r20, a20 * r01 + a21 * r11 + a22 * r21,
             a20 * r02 + a21 * r12 + a22 * r22]]
