"""The simulated world (docs/design.md) as a pure stepping model (no zenoh, no asyncio).

Payload: a rigid body (mass, inertia about its COM) under gravity, cable forces, an external
wrench and ground contact, optionally held to the x-z plane. Cable ``i`` runs from its exit point
``a_i`` to the attachment ``p + R b_i``; it is elastic with damping (``EA / L0`` per metre of
stretch) and goes slack when shorter than its unstretched length ``L0``: it never pushes.

Winch, in cable coordinates (``s`` = cable paid out, m; tension pulls it out, the motor reels it
in): ``m_eff s'' = T - F_motor - friction``, ``F_motor = kt i ratio / r``, ``m_eff`` the rotor and
drum inertia reflected to the cable; viscous plus Coulomb friction, with a stiction band inside
which friction holds the drum up to the Coulomb force; the motor current follows its command
through a first-order lag and is clamped to the current limit. A braked drum does not turn.
A drive whose command is older than ``command_timeout`` brakes, as a drive watchdog does.

Sensors: load cell (noise, bias), yaw/pitch encoders of the cable's direction at the exit point
(quantised to ``encoder_bits``), drum encoder (``drum_encoder_counts`` per turn; angle 0 = no
cable paid out), measured current, IMU acceleration of the payload.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from schemas.frames import matrix_to_quat, rotation_vector_to_matrix, skew
from schemas.rig import GRAVITY, Rig

GROUND_STIFFNESS = 2e5  # N/m, the floor the payload starts on
GROUND_FRICTION = 0.6  # Coulomb coefficient against sliding on the floor
GROUND_SLIP = 0.01  # m/s, the speed over which floor friction builds up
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
        self.ids = rig.module_ids
        self.anchors = rig.anchors()
        self.attachments = rig.attachments_from_com()
        self.position = np.asarray(rig.sim.start_position, dtype=float)
        if self.position[2] <= self.ground_z:  # resting on the floor: start at equilibrium
            self.position[2] = self.ground_z - self.mass * GRAVITY / GROUND_STIFFNESS
        self.velocity = np.zeros(3)
        self.rotation = np.eye(3)
        self.omega = np.zeros(3)
        self.external = np.zeros(6)
        self.fixed = False  # the payload is held by hand or tied down (see place_payload)
        self.accel = np.zeros(3)
        self.drag, self.angular_drag = DRAG, ANGULAR_DRAG
        drives = [m.drive for m in rig.modules]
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
        self.tensions = np.zeros(n)
        self._cable_mass = self.mass / max(n, 1)  # the mass each cable's damping acts on
        self._damping_factor = 2.0 * rig.sim.cable_damping_ratio * math.sqrt(self._cable_mass)
        self._inertia_inv = np.linalg.inv(self.inertia)
        self._units = self.geometry()[0]  # cable directions after the last step
        self._bias = rig.sim.load_cell_bias
        self._noise = rig.sim.load_cell_noise
        self._angle_step = 2.0 * math.pi / 2**rig.sim.encoder_bits
        self._drum_step = 2.0 * math.pi / rig.sim.drum_encoder_counts
        self._frozen: dict[int, Reading] = {}
        self._readings: list[Reading] = []
        self._sampled_t = math.nan

    # ------------------------------------------------------------------ inputs

    def index(self, module_id: str) -> int:
        """Position of a module in the rig; KeyError naming it if unknown."""
        try:
            return self.ids.index(module_id)
        except ValueError:
            raise KeyError(f"no module {module_id!r} in rig {self.rig.name}") from None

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

    def place_payload(self, position: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Hold the payload by hand: from now on it is where it is put and moves only at the
        given velocity (none: tied to the ground); the cables and winches still act. The
        paper's E1 ties a cable to the ground, its E2 pulls the cable out and in by hand."""
        self.fixed = True
        self.position = np.asarray(position, dtype=float).copy()
        self.velocity = np.zeros(3) if velocity is None else np.asarray(velocity, float).copy()
        self.omega = np.zeros(3)
        self.accel = np.zeros(3)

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

    def cable_tensions(self) -> np.ndarray:
        """Each cable's tension now: elastic plus damping when stretched, zero when slack."""
        return self._tensions(*self.geometry())

    def step(self, dt: float) -> None:
        """Advance the world by ``dt`` seconds."""
        n = self.rig.sim.substeps
        h = dt / n
        geometry = self.geometry()
        for _ in range(n):
            geometry = self._substep(h, geometry)
        self._units = geometry[0]

    def _substep(self, h: float, geometry: tuple[np.ndarray, np.ndarray, np.ndarray]
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One substep from the cables' geometry now; returns the geometry after it."""
        units, levers, lengths = geometry
        tensions = self._tensions(units, levers, lengths)
        self.tensions = tensions
        self._step_winches(h, tensions)
        if self.fixed:
            self.position = self.position + h * self.velocity
            self.t += h
            return self.geometry()
        forces = units * tensions[:, None]
        force = np.add.reduce(forces, 0) + self.external[:3] + self._ground_force()
        force[2] -= self.mass * GRAVITY
        force -= self.drag * self.velocity
        m = (levers.T @ forces).tolist()  # the sum of l x f is its antisymmetric part
        moment = np.array([m[1][2] - m[2][1], m[2][0] - m[0][2], m[0][1] - m[1][0]])
        moment += self.external[3:]
        moment -= self.angular_drag * self.omega
        if self.planar:
            force[1] = 0.0
            moment[0] = moment[2] = 0.0
        r = self.rotation
        wx, wy, wz = body = (r.T @ self.omega).tolist()  # the gyroscopic term, body frame
        hx, hy, hz = (self.inertia @ body).tolist()
        gyro = np.array([wy * hz - wz * hy, wz * hx - wx * hz, wx * hy - wy * hx])
        alpha = r @ (self._inertia_inv @ (r.T @ moment - gyro))
        self.accel = force / self.mass
        # semi-implicit Euler: velocities first, then positions with the new velocities
        self.velocity = self.velocity + h * self.accel
        self.omega = self.omega + h * alpha
        if self.planar:
            self.velocity[1] = 0.0
            self.omega[0] = self.omega[2] = 0.0
        self.position = self.position + h * self.velocity
        if self.omega.any():
            self.rotation = rotation_vector_to_matrix(h * self.omega) @ self.rotation
        self.t += h
        return self.geometry()

    def _ground_force(self) -> np.ndarray:
        depth = self.ground_z - self.position[2]
        if not depth > 0.0:
            return np.zeros(3)
        c = 2.0 * math.sqrt(GROUND_STIFFNESS * self.mass)
        normal = max(0.0, GROUND_STIFFNESS * depth - c * self.velocity[2])
        slide = self.velocity[:2]
        friction = -GROUND_FRICTION * normal * np.tanh(slide / GROUND_SLIP)
        return np.array([friction[0], friction[1], normal])

    def _step_winches(self, h: float, tensions: np.ndarray) -> None:
        self.brake |= self.t - self.command_t > self.command_timeout  # the drive's watchdog
        limit = self.current_limit
        target = np.minimum(np.maximum(self.current_cmd, -limit), limit)
        self.current += (1.0 - np.exp(-h / self.current_lag)) * (target - self.current)
        drive = tensions - self.newtons_per_amp * self.current
        m = self.m_eff
        stuck = np.abs(self.speed) < self.stiction_band
        # stuck: friction holds up to its Coulomb force whatever brings the drum to rest
        held = -np.minimum(np.maximum(drive + m * self.speed / h, -self.coulomb), self.coulomb)
        friction = np.where(stuck, held, -self.coulomb * np.sign(self.speed))
        friction -= self.viscous * self.speed
        speed = self.speed + h * (drive + friction) / m
        self.speed = np.where(self.brake | self.jammed, 0.0, speed)
        self.paid_out = np.maximum(self.paid_out + h * self.speed, 1e-3)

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
        d = -self._units  # from the exit point toward the attachment, as the encoders see it
        yaw = np.arctan2(d[:, 1], d[:, 0])
        pitch = np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1]))
        load = self.tensions + self._bias + self._rng.normal(0.0, self._noise, len(self.ids))
        load[self.dropped] = math.nan
        a = self._angle_step
        ax, ay, az = self.accel.tolist()
        accel = (ax, ay, az + GRAVITY)
        self._readings = [
            Reading(load_cell=lc, yaw=y, pitch=p, drum_angle=drum, drum_speed=speed,
                    current=current, imu_accel=accel, command_seq=seq)
            for lc, y, p, drum, speed, current, seq in zip(
                load.tolist(), (np.round(yaw / a) * a).tolist(),
                (np.round(pitch / a) * a).tolist(),
                (np.round(self.paid_out / self.radius / self._drum_step) *
                 self._drum_step).tolist(),
                (self.speed / self.radius).tolist(), self.current.tolist(),
                self.command_seq.tolist(), strict=True)]
        self._sampled_t = self.t

    def quaternion(self) -> np.ndarray:
        """The payload's orientation as a unit quaternion (w, x, y, z)."""
        return matrix_to_quat(self.rotation)

    def energy(self) -> float:
        """Kinetic + gravitational + elastic energy of payload, cables and drums (J)."""
        inertia_world = self.rotation @ self.inertia @ self.rotation.T
        kinetic = 0.5 * self.mass * float(self.velocity @ self.velocity)
        kinetic += 0.5 * float(self.omega @ inertia_world @ self.omega)
        kinetic += 0.5 * float(np.sum(self.m_eff * self.speed**2))
        potential = self.mass * GRAVITY * float(self.position[2])
        stretch = np.where(self.cut, 0.0, np.maximum(self.geometry()[2] - self.paid_out, 0.0))
        potential += float(np.sum(0.5 * self.ea / np.maximum(self.paid_out, 1e-3) * stretch**2))
        depth = self.ground_z - float(self.position[2])
        if depth > 0.0:
            potential += 0.5 * GROUND_STIFFNESS * depth**2
        return kinetic + potential

