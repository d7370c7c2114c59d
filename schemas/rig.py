"""The rig description, pure: the payload, the modules, the control and safety settings and
the sim's, as the rig file gives them (:class:`Rig` and its parts).

A rig file is read by :func:`schemas.rigfile.load_rig` (its tables by
:mod:`schemas.tables`); every problem is a :class:`~schemas.errors.RigError` that names the
file, the field and what is wrong.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from schemas.catenary import Cable
from schemas.detectors import CableRules, LoadCellRules
from schemas.frames import base_rotation, exit_point
from schemas.units import GRAVITY

DOF_NAMES = ("x", "y", "z", "rx", "ry", "rz")
"""Rows of the structure matrix: forces along x, y, z, then moments about x, y, z."""

DOF_PRESETS: dict[str, tuple[int, ...]] = {
    "planar-xz": (0, 2),  # the paper's rig: planar x and z
    "point-xyz": (0, 1, 2),  # a point mass
    "6dof": (0, 1, 2, 3, 4, 5),  # a full rigid body
}

SITE_TOLERANCE = 1e-3  # m: a place within this of a mobile base's site is that site
CREW_TOLERANCE = 0.05  # m: how near its site's mark a crew sets a base down by hand (the
# ``crew`` vehicle: the crew is told it with each order)


@dataclass(frozen=True, slots=True)
class Payload:
    """The payload: mass (kg), inertia about its COM (kg m^2) and COM, in the payload frame;
    ``home_position`` (of the COM, world frame) and ``home_rpy``: where it rests when the rig
    starts, the pose estimator's first guess (default: the hold pose)."""

    mass: float
    inertia: tuple[tuple[float, float, float], ...]
    com: tuple[float, float, float]
    home_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    home_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def gravity_wrench(self) -> np.ndarray:
        """The wrench that holds the payload against gravity: +m g along +z, about the COM."""
        return np.array([0.0, 0.0, self.mass * GRAVITY, 0.0, 0.0, 0.0])


@dataclass(frozen=True, slots=True)
class Drive:
    """A module's winch: drum, belt and motor (torque constant, rotor inertia, limits, friction).

    Friction is given at the cable: Coulomb (N) outside a stiction band (m/s), viscous (N s/m);
    inside the band the drum sticks until the pull on it exceeds the breakaway force (N; by
    default, and never less than, the Coulomb force).
    """

    drum_radius: float
    belt_ratio: float
    torque_constant: float
    rotor_inertia: float
    drum_inertia: float
    current_limit: float
    current_lag: float
    friction_coulomb: float
    friction_viscous: float
    stiction_band: float
    friction_breakaway: float = 0.0  # N: what holds a stuck drum (at least the Coulomb force)

    def __post_init__(self) -> None:
        if self.friction_breakaway < self.friction_coulomb:
            object.__setattr__(self, "friction_breakaway", self.friction_coulomb)

    def newtons_per_amp(self) -> float:
        """Cable tension produced per amp of motor current."""
        return self.torque_constant * self.belt_ratio / self.drum_radius

    def reflected_mass(self) -> float:
        """Rotor and drum inertia seen at the cable, kg."""
        return (self.rotor_inertia * (self.belt_ratio / self.drum_radius) ** 2
                + self.drum_inertia / self.drum_radius**2)


@dataclass(frozen=True, slots=True)
class Mobility:
    """A module on a mobile base (issue 31): it drives on the ground at most ``speed`` (m/s)
    with at most ``acceleration`` (m/s^2), from site to site in straight lines; ``sites`` are
    the base positions it may stand at (world, m), the rig file's base among them;
    ``vehicle``: the backend its agent drives it by (:mod:`agents.vehicle`: ``sim``, ``crew``
    for a base its crew carries by hand, or a lab's own)."""

    speed: float
    acceleration: float
    sites: tuple[tuple[float, float, float], ...] = ()
    vehicle: str = "sim"

    def site_of(self, point: Sequence[float] | np.ndarray) -> int | None:
        """The index of the site ``point`` (world, m) is, within :data:`SITE_TOLERANCE`;
        None for a place that is none of its sites."""
        for k, site in enumerate(self.sites):
            if math.dist(site, point) <= SITE_TOLERANCE:
                return k
        return None


@dataclass(frozen=True, slots=True)
class ModuleSpec:
    """One winch module: its cable exit point (``anchor``, world frame), its ``attachment``
    (payload frame), tension limits (N), tension rate limit (N/s), drive, its cable (the axial
    stiffness ``cable_ea``, E*A, N: it stretches by tension / EA per metre; ``cable_mass``, its
    mass per metre, kg/m: 0 is a weightless straight cable, more hangs as an elastic catenary,
    :mod:`schemas.catenary`) and its hardware backend with that backend's options.

    Where it stands (its base pose): ``base`` (world, m), ``heading`` (rad, about z) and the
    ``tilt`` (roll, pitch, rad) of the ground under it; its cable exits at ``exit`` in its own
    frame (:func:`schemas.frames.base_rotation`), so that ``anchor = base + R exit``, and its
    direction encoders measure in that frame. ``length_zero`` (m): what its drum's cable
    length reading lacks (the drum's unknown zero, found by ``co3mandr calibrate``).
    ``mobility``: how its base moves, where it stands on a mobile base (None: it stays where
    it was set down)."""

    id: str
    anchor: tuple[float, float, float]
    attachment: tuple[float, float, float]
    t_min: float
    t_max: float
    tension_rate_max: float
    drive: Drive
    hardware: str
    hardware_options: Mapping[str, Any] = field(default_factory=dict)
    cable_ea: float = 5e4
    tension_source: str = "load-cell"  # or "current": estimated from the motor current
    computer: str = ""  # the module computer it shares with others (a stack), if any
    load_cell_offset: float = 0.0  # N: what the load cell reads at zero tension
    load_cell_scale: float = 1.0  # its reading per newton of tension
    # the winch as bought: the drive without the module's identified settings
    # (schemas.rigfile.IDENTIFIED); the sim's true winch is drawn around it (None: the drive)
    datasheet: Drive | None = None
    base: tuple[float, float, float] | None = None  # None: the base is the exit point
    heading: float = 0.0
    tilt: tuple[float, float] = (0.0, 0.0)
    exit: tuple[float, float, float] = (0.0, 0.0, 0.0)
    length_zero: float = 0.0
    mobility: Mobility | None = None
    cable_mass: float = 0.0
    encoder_bits: int = 12  # what its direction encoders resolve (2 pi / 2^bits a step)

    @property
    def cable(self) -> Cable:
        """Its cable's make (:class:`schemas.catenary.Cable`)."""
        return Cable(self.cable_mass, self.cable_ea)

    def tension_of(self, reading: float) -> float:
        """The tension (N) a reading of this module's load cell means (its calibration)."""
        return (reading - self.load_cell_offset) / self.load_cell_scale

    @property
    def base_position(self) -> tuple[float, float, float]:
        """Where the module's base stands (world, m)."""
        return self.anchor if self.base is None else self.base

    def rotation(self, tilt: Sequence[float] | None = None) -> np.ndarray:
        """Its base's orientation (its heading, and ``tilt`` or else the rig file's)."""
        return base_rotation(self.heading, self.tilt if tilt is None else tilt)

    def moved_to(self, base: Sequence[float], heading: float, tilt: Sequence[float],
               length_zero: float | None = None) -> ModuleSpec:
        """The module standing at another base pose (its anchor moved with it)."""
        b = (float(base[0]), float(base[1]), float(base[2]))
        t = (float(tilt[0]), float(tilt[1]))
        anchor = exit_point(b, base_rotation(heading, t), self.exit)
        return dataclasses.replace(
            self, base=b, heading=float(heading), tilt=t,
            anchor=(float(anchor[0]), float(anchor[1]), float(anchor[2])),
            length_zero=self.length_zero if length_zero is None else float(length_zero))


@dataclass(frozen=True, slots=True)
class QPSettings:
    """The tension QP: backend name, weights and the feasibility tolerance of the residual."""

    backend: str
    wrench_weights: tuple[float, ...]  # six, one per DOF_NAMES entry
    tension_weight: float
    residual_abs: float
    residual_rel: float


@dataclass(frozen=True, slots=True)
class Rates:
    """Loop rates, Hz."""

    qp: float
    tension: float
    state: float
    status: float
    sim: float
    pose: float


@dataclass(frozen=True, slots=True)
class Safety:
    """Staleness rules of docs/design.md (Modes and safety) and the guards around them.

    HOLD after ``hold_after`` s without a fresh setpoint, SAFE after ``safe_after``; a module
    whose state is older than ``lost_after`` leaves; a joining module is ramped in over
    ``ramp_in``. ``frame_timeout``: an agent without hardware frames for this long is in FAULT
    (the VM stalls up to ~0.12 s; the drive's own watchdog has braked it after ``safe_after``).
    ``setpoint_step_max``: the coordinator's largest change between two setpoints of a module
    (N). ``tension_headroom``: the share of each module's range ``[Tmin, Tmax]`` the cycle's
    setpoints keep under ``Tmax``, for its tension loop's overshoot (a pose error after a
    cable breaks asks the rest for all they have: past ``Tmax`` by up to 6 % otherwise,
    issue 34); what the members can carry (the workspace, a set-down) is judged on the whole
    range. ``mocap_timeout``: motion capture older than this falls back to forward kinematics.
    ``leave_time``: a stopped module lets what is left of its tension down over this long.
    ``follow_error_max`` (N) and ``follow_error_time`` (s): a module whose measured tension
    stays further than that from what it tracks, for longer than that, has an actuator fault
    (a jammed drum, a dead drive). ``cable``: the broken-cable detector's thresholds (the
    table's ``cable_*``, :class:`schemas.detectors.CableRules`), one detector for the agent
    and the coordinator. ``load_cell``: the agent's check of its load cell against its
    motor's current (``load_cell_*``, :class:`schemas.detectors.LoadCellRules`).
    ``anchor_watch``: the coordinator holds the payload for a module
    whose base moves, and re-estimates it (:mod:`coordinator.anchorwatch`); for a rig whose
    base poses are known to millimetres (``co3mandr calibrate`` turns it on in the rig file it
    writes): against a tape measure's, every module would seem to have moved.
    ``align_at_rest``: where the readings at rest before the lift (the payload at its
    ``home_position``, the world frame's pose) disagree with the base poses beyond the
    sensors' noise, the coordinator lifts on the base poses and length zeros that agree with
    them and with the rig file's as closely as they allow (a rest-only
    :func:`coordinator.calibration.calibrate`): a tape-measured rig's forward kinematics is
    then exact where the payload rests, and off near it only by the second order of the
    tape's error. ``sag`` (m) and ``sag_angle`` (rad): each cable's floor is raised to the
    least tension that keeps its mid-span sag, and its ends' turn off its chord, under them
    (None: no bound; :func:`schemas.catenary.sag_floor`; only a cable with weight sags).
    """

    hold_after: float
    safe_after: float
    lost_after: float
    ramp_in: float
    frame_timeout: float = 0.5
    setpoint_step_max: float = 15.0
    tension_headroom: float = 0.1
    mocap_timeout: float = 0.1
    leave_time: float = 0.2
    follow_error_max: float = 80.0
    follow_error_time: float = 0.3
    cable: CableRules = field(default_factory=CableRules)
    load_cell: LoadCellRules = field(default_factory=LoadCellRules)
    anchor_watch: bool = False
    align_at_rest: bool = True
    sag: float | None = None
    sag_angle: float | None = None


@dataclass(frozen=True, slots=True)
class Control:
    """Gains of the nested loops and the task.

    Tension loop (at the cable, in newtons per newton of error): the motor is asked for
    ``T_cmd + kp e + ki int(e) - kd dT/dt``, converted to current by the drive constants.
    Cartesian PID: ``W = gravity + kp e + ki int(e) - kd v`` with per-axis gains.
    ``take_up_speed`` (m/s): reeling in faster than this, a module pulls no harder than its
    cable carries, so that the drum does not snap a slack cable taut. ``winch_feedforward``
    (default on): the winch-aware terms of :class:`agents.controller.TensionController` (its
    friction, drum and dead-time terms and the guard's S-curve); off, the paper's plain loop.
    """

    tension_kp: float
    tension_ki: float
    tension_kd: float
    tension_filter: float
    tension_accel_max: float
    tension_latency: float
    winch_feedforward: bool
    pose_kp: tuple[float, ...]
    pose_ki: tuple[float, ...]
    pose_kd: tuple[float, ...]
    pose_integral_limit: float
    hold_position: tuple[float, float, float]
    hold_rpy: tuple[float, float, float]
    lift_speed: float
    pose_source: str
    take_up_speed: float = 0.3
    swing_damping: float = 0.0
    max_speed: float = 0.25
    max_acceleration: float = 0.5
    max_angular_speed: float = math.radians(20.0)
    max_angular_acceleration: float = math.radians(40.0)
    position_tolerance: float = 0.01
    orientation_tolerance: float = math.radians(0.5)


@dataclass(frozen=True, slots=True)
class Workspace:
    """Where operator commands may send the payload's COM: a box in the world frame (m), on
    the axes the rig controls. Targets inside it are still refused where the modules could
    not hold the payload (the wrench-feasible workspace, checked per command)."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class AmplifySettings:
    """Force amplification's admittance: ``mass dv/dt + damping v = F_ext`` once the
    estimated external force exceeds ``deadband``; ``filter`` (Hz) low-passes the estimate."""

    mass: float = 15.0
    damping: float = 150.0
    deadband: float = 3.0
    filter: float = 5.0


@dataclass(frozen=True, slots=True)
class SimSettings:
    """The simulated world: cable elasticity, sensors, ground and the payload's start pose.

    ``cable_ea`` (N): the simulated cables' true axial stiffness; None means each module's own
    ``cable_ea`` (what the controller assumes), a value models a cable other than assumed;
    ``cable_mass`` (kg/m) likewise their true mass per metre (a cable with weight hangs as an
    elastic catenary).
    The true winches and load cells may differ from the rig file's, as a real module's do:
    each load cell reads ``load_cell_scale`` times the tension plus ``load_cell_bias``; each
    winch's friction (Coulomb, breakaway, viscous, stiction band), torque constant, current
    lag and rotor inertia is the rig file's times its own factor drawn from ``1 +-
    winch_spread`` (seeded by ``winch_seed`` and the module's place), the friction then times
    ``friction_scale``. Where each module truly stands (:func:`sim.world.true_base_poses`):
    the rig file's base pose off by up to ``base_error`` (m, in any direction),
    ``heading_error`` and ``tilt_error`` (rad), its drum's length reading short by up to
    ``length_zero_error`` (m), seeded by ``placement_seed``; its IMU reads gravity with
    ``imu_noise`` (m/s^2, per axis). A module on a mobile base (``[modules.mobile]``) counts
    its way with odometry off by up to ``odometry_error`` of the distance and turning by up to
    ``odometry_drift`` (rad) per metre driven, each its own, seeded; where it stops, the
    ground tips it anew by up to ``tilt_error``."""

    cable_ea: float | None
    cable_damping_ratio: float
    load_cell_noise: float
    load_cell_bias: float
    encoder_bits: int
    drum_encoder_counts: int
    substeps: int
    start_position: tuple[float, float, float]
    ground_z: float
    planar: bool
    load_cell_scale: float = 1.0
    winch_spread: float = 0.0
    winch_seed: int = 0
    friction_scale: float = 1.0
    base_error: float = 0.0
    heading_error: float = 0.0
    tilt_error: float = 0.0
    length_zero_error: float = 0.0
    placement_seed: int = 0
    imu_noise: float = 0.005
    odometry_error: float = 0.02
    odometry_drift: float = 0.005
    cable_mass: float | None = None


@dataclass(frozen=True, slots=True)
class Rig:
    """A whole rig. ``dof`` are the controlled rows of the structure matrix (indices into
    ``DOF_NAMES``)."""

    name: str
    dof: tuple[int, ...]
    payload: Payload
    modules: tuple[ModuleSpec, ...]
    qp: QPSettings
    rates: Rates
    safety: Safety
    control: Control
    sim: SimSettings
    workspace: Workspace
    amplify: AmplifySettings
    source: str = "<rig>"

    def module(self, module_id: str) -> ModuleSpec:
        """The module named ``module_id``; KeyError naming the rig if there is none."""
        for spec in self.modules:
            if spec.id == module_id:
                return spec
        known = ", ".join(m.id for m in self.modules)
        raise KeyError(f"rig {self.name!r} has no module {module_id!r} (it has {known})")

    @property
    def module_ids(self) -> tuple[str, ...]:
        """Ids of every module, in file order."""
        return tuple(m.id for m in self.modules)

    def attachments_from_com(self) -> np.ndarray:
        """n x 3 attachment points relative to the payload's COM, in the payload frame."""
        com = np.asarray(self.payload.com)
        return np.array([m.attachment for m in self.modules], dtype=float) - com

    def anchors(self) -> np.ndarray:
        """n x 3 cable exit points, world frame."""
        return np.array([m.anchor for m in self.modules], dtype=float)
