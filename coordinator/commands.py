"""Operator motion commands, pure: an OperatorCommand in, the coordinator's new wrench source
and an OperatorReply out (the rig's own commands: :mod:`coordinator.rig_commands`).

Each command's arguments (``OperatorCommand.args``, SI units) are checked before anything
changes: a bad command changes nothing and its reply says what was wrong. goto and path
targets are checked against the workspace box and the wrench-feasible workspace of the
members now (every pose along each move), before anything moves.

=========  ==============================================================================
command    arguments
=========  ==============================================================================
hold       none: keep the pose the reference is at
stop       none: decelerate at the acceleration limit, then hold
goto       ``position`` [x, y, z] m; ``rpy`` [roll, pitch, yaw] rad (default: keep the
           orientation); ``speed`` m/s (default and most: the rig's ``max_speed``).
           ``move`` is a synonym.
path       ``waypoints`` [[x, y, z] or [x, y, z, roll, pitch, yaw], ...] or ``square`` size m
           (centred on the reference, in ``plane`` "xz", "xy" or "yz"; default the rig's
           plane: xz for a planar rig, xy otherwise); ``speed`` m/s; ``loops`` (default 1)
jog        ``velocity`` [vx, vy, vz] m/s; ``angular_velocity`` [wx, wy, wz] rad/s (default 0);
           ``ttl_ms`` (default 300, at most 2000): the payload stops unless a new jog comes
           within it
amplify    ``on`` (default true); ``mass`` kg and ``damping`` N s/m of the admittance
           (default: the rig file's ``[amplify]``)
=========  ==============================================================================

The reply of an accepted command carries ``data.motion`` (the number the coordinator's status
reports as ``motion`` while it runs), ``data.duration_s`` (the time the motion is expected to
take; -1 when open-ended) and ``data.source``; a jog's also ``data.lapsed_ms``, how long
after its jog had lapsed a renewal came (0: in time; read on the coordinator's clock).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from coordinator.motion import Reference
from coordinator.sources import Admittance, Amplify, Hold, Jog, Path, Source, Stop
from schemas.frames import rpy_to_matrix
from schemas.messages import CoordinatorMode, OperatorCommand, OperatorReply

if TYPE_CHECKING:
    from coordinator.core import CoordinatorCore

MOTION_COMMANDS = ("hold", "stop", "goto", "move", "path", "jog", "amplify")
JOG_TTL_MS = 300.0
JOG_TTL_MAX_MS = 2000.0
MAX_LOOPS = 1000
PLANES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}


class CommandError(ValueError):
    """A command that cannot be carried out; its message says why."""


def vector_arg(args: dict[str, Any], name: str, n: int, default: Any = None) -> np.ndarray:
    """``args[name]``: a list of ``n`` numbers, as an array; CommandError saying what is wrong."""
    value = args.get(name, default)
    if value is None:
        raise CommandError(f"needs args.{name} = [{n} numbers]")
    if not isinstance(value, list) or len(value) != n or \
            not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
        raise CommandError(f"args.{name} must be a list of {n} numbers, got {value!r}")
    return np.asarray(value, dtype=float)


def positive_arg(args: dict[str, Any], name: str, unit: str, most: float | None = None
                 ) -> float | None:
    """``args[name]``: a number > 0 (at most ``most``), None when not given; CommandError
    saying what is wrong."""
    value = args.get(name)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0.0:
        raise CommandError(f"args.{name} must be a number > 0 {unit}, got {value!r}")
    if most is not None and value > most:
        raise CommandError(f"args.{name} = {value} {unit} is above the rig's limit of "
                           f"{most:g} {unit}")
    return float(value)


class Commands:
    """Carries out motion commands on one :class:`~coordinator.core.CoordinatorCore`."""

    def __init__(self, core: CoordinatorCore) -> None:
        self.core = core
        self.director = director = core.director
        rig = core.rig
        self.translations = director.box.axes
        self.rotations = director.rotation_axes.astype(bool)
        self.plane = "xz" if 1 not in rig.dof else "xy"
        self.lapsed_ms = 0.0  # how late the newest jog renewal came (0: in time)

    def execute(self, command: OperatorCommand, now: float) -> OperatorReply:
        """Carry out ``command`` at ``now`` (the core's clock) and answer it."""
        name = "goto" if command.command == "move" else command.command
        try:
            if name not in MOTION_COMMANDS:
                raise CommandError(f"unknown command {command.command!r}; use status, stats, "
                                   + ", ".join(MOTION_COMMANDS))
            self._ready()
            source, message = getattr(self, f"_{name}")(command.args, now)
        except CommandError as exc:
            return OperatorReply(ok=False, message=f"{command.command}: {exc}")
        data: dict[str, Any] = {
            "motion": float(self.director.motion), "source": source.name,
            "duration_s": source.duration if math.isfinite(source.duration) else -1.0}
        if name == "jog":
            data["lapsed_ms"] = self.lapsed_ms  # > 0: the renewal came late
        return OperatorReply(ok=True, message=message, data=data)

    # ------------------------------------------------------------------ checks

    def _ready(self) -> None:
        if self.core.watch.suspect:
            raise CommandError(f"{self.core.watch.reason}: the payload is held until its base "
                               f"is re-estimated")
        mode = self.core.mode
        if mode is not CoordinatorMode.ACTIVE:
            why = {CoordinatorMode.SAFE: "release the e-stop or restore the modules first",
                   CoordinatorMode.IDLE: "no module is a member",
                   CoordinatorMode.BACKUP: "another coordinator commands the rig",
                   CoordinatorMode.SET_DOWN: "it is setting the payload down (the members "
                                             "left cannot carry it): the e-stop stops it"}
            raise CommandError(f"the coordinator is {mode}: {why.get(mode, 'not ready')}")

    def _pose(self, values: np.ndarray, where: str, keep: np.ndarray) -> tuple[np.ndarray,
                                                                                np.ndarray]:
        """A position (3) or pose (6: position and rpy) on the controlled axes only."""
        position = values[:3]
        current = self.director.current_reference()
        if np.any(~self.translations & (np.abs(position - current.position) > 1e-6)):
            axis = "xyz"[int(np.argmax(~self.translations))]
            raise CommandError(f"{where}: the rig does not control {axis}; keep it at "
                               f"{current.position[int(np.argmax(~self.translations))]:.3f} m")
        if len(values) == 3:
            return position, keep
        rotation = rpy_to_matrix(values[3:])
        if not self.rotations.all() and not np.allclose(rotation, keep, atol=1e-6):
            raise CommandError(f"{where}: the rig does not control its orientation; leave "
                               "rpy out")
        return position, rotation

    def _check_moves(self, start: Reference, poses: list[tuple[np.ndarray, np.ndarray]]
                     ) -> None:
        """Every target, then every pose along the way to it, inside the workspace of the
        members now."""
        reach, members = self.core.reach, self.core.membership.active
        label = "waypoint {k}" if len(poses) > 1 else "the target"
        for k, (goal, goal_rotation) in enumerate(poses):
            problem = reach.problem(goal, goal_rotation, members)
            if problem:
                raise CommandError(f"{label.format(k=k)} {problem}")
        position, rotation = start.position, start.rotation
        for k, (goal, goal_rotation) in enumerate(poses):
            problem = reach.move_problem(position, rotation, goal, goal_rotation, members)
            if problem:
                raise CommandError(f"the way to {label.format(k=k)} passes {problem}")
            position, rotation = goal, goal_rotation

    # ------------------------------------------------------------------ the commands

    def _hold(self, args: dict[str, Any], now: float) -> tuple[Source, str]:
        ref = self.director.current_reference()
        source = self.director.switch(Hold(ref.position, ref.rotation), now)
        p = ref.position
        return source, f"holding at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m"

    def _stop(self, args: dict[str, Any], now: float) -> tuple[Source, str]:
        director = self.director
        source = director.switch(Stop(director.current_reference(), director.limits, now),
                                 now)
        return source, f"stopping within {source.duration:.2f} s, then holding"

    def _goto(self, args: dict[str, Any], now: float) -> tuple[Source, str]:
        director = self.director
        start = director.current_reference()
        values = vector_arg(args, "position", 3)
        if "rpy" in args:
            values = np.concatenate([values, vector_arg(args, "rpy", 3)])
        goal, rotation = self._pose(values, "args.position", start.rotation)
        speed = positive_arg(args, "speed", "m/s", director.limits.speed)
        self._check_moves(start, [(goal, rotation)])
        source = director.move_to((float(goal[0]), float(goal[1]), float(goal[2])), now, speed,
                              rotation)
        return source, (f"moving to ({goal[0]:.3f}, {goal[1]:.3f}, {goal[2]:.3f}) m in "
                        f"{source.duration:.1f} s")

    def _path(self, args: dict[str, Any], now: float) -> tuple[Source, str]:
        director = self.director
        start = director.current_reference()
        if ("square" in args) == ("waypoints" in args):
            raise CommandError("needs either args.square (size, m) or args.waypoints")
        if "square" in args:
            size = positive_arg(args, "square", "m")
            assert size is not None
            plane = args.get("plane", self.plane)
            if plane not in PLANES:
                raise CommandError(f"args.plane must be one of {', '.join(PLANES)}, "
                                   f"got {plane!r}")
            a, b = PLANES[plane]
            if not (self.translations[a] and self.translations[b]):
                raise CommandError(f"the rig does not control the {plane} plane")
            poses = []
            for da, db in ((-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5), (-0.5, -0.5)):
                corner = start.position.copy()
                corner[a] += da * size
                corner[b] += db * size
                poses.append((corner, start.rotation.copy()))
        else:
            raw = args["waypoints"]
            if not isinstance(raw, list) or not raw or not all(isinstance(w, list)
                                                               for w in raw):
                raise CommandError("args.waypoints must be a list of [x, y, z] or "
                                   "[x, y, z, roll, pitch, yaw] lists")
            poses = []
            rotation = start.rotation
            for k, w in enumerate(raw):
                if len(w) not in (3, 6):
                    raise CommandError(f"args.waypoints[{k}] must have 3 or 6 numbers, got "
                                       f"{len(w)}")
                position, rotation = self._pose(np.asarray(w, dtype=float),
                                                f"args.waypoints[{k}]", rotation)
                poses.append((position, rotation))
        loops = args.get("loops", 1)
        if isinstance(loops, bool) or not isinstance(loops, int | float) or \
                loops != int(loops) or not 1 <= loops <= MAX_LOOPS:
            raise CommandError(f"args.loops must be a whole number from 1 to {MAX_LOOPS}, "
                               f"got {loops!r}")
        speed = positive_arg(args, "speed", "m/s", director.limits.speed)
        self._check_moves(start, poses)
        if int(loops) > 1:  # the way back from the last waypoint to the first
            self._check_moves(Reference.at_rest(*poses[-1]), poses[:1])
        source = Path(start, poses, director.limits.with_speed(speed), now, int(loops))
        director.switch(source, now)
        director.goal, director.goal_rotation = poses[-1]
        return source, (f"following {len(poses)} waypoints x {int(loops)} in "
                        f"{source.duration:.1f} s")

    def _jog(self, args: dict[str, Any], now: float) -> tuple[Source, str]:
        director = self.director
        velocity = vector_arg(args, "velocity", 3)
        spin = vector_arg(args, "angular_velocity", 3, [0.0, 0.0, 0.0])
        for values, axes, label in ((velocity, self.translations, "velocity"),
                                    (spin, self.rotations, "angular_velocity")):
            if np.any(~axes & (values != 0.0)):
                raise CommandError(f"args.{label}: the rig does not control "
                                   f"{'xyz'[int(np.argmax(~axes & (values != 0.0)))]}")
        ttl_ms = args.get("ttl_ms", JOG_TTL_MS)
        if isinstance(ttl_ms, bool) or not isinstance(ttl_ms, int | float) or \
                not 0.0 < ttl_ms <= JOG_TTL_MAX_MS:
            raise CommandError(f"args.ttl_ms must be in (0, {JOG_TTL_MAX_MS:g}] ms, "
                               f"got {ttl_ms!r}")
        source = director.source
        self.lapsed_ms = 0.0
        if not isinstance(source, Jog):  # a renewal keeps the jog (and its motion number)
            source = Jog(director.current_reference(), director.limits, director.box,
                         director.rotation_axes)
            director.switch(source, now)
        elif now > source.expires:  # a renewal that came after its jog had lapsed
            self.lapsed_ms = (now - source.expires) * 1e3
        source.renew(velocity, spin, ttl_ms / 1000.0, now)
        late = f"; this renewal came {self.lapsed_ms:.0f} ms after the jog had lapsed (the " \
            "payload had begun to stop): renew more often, or look at the machine's load" \
            if self.lapsed_ms else ""
        return source, (f"jogging at {np.round(velocity, 3).tolist()} m/s for {ttl_ms:g} ms "
                        f"unless renewed{late}")

    def _amplify(self, args: dict[str, Any], now: float) -> tuple[Source, str]:
        director = self.director
        on = args.get("on", True)
        if not isinstance(on, bool):
            raise CommandError(f"args.on must be true or false, got {on!r}")
        settings = self.core.rig.amplify
        mass = positive_arg(args, "mass", "kg") or settings.mass
        damping = positive_arg(args, "damping", "N s/m") or settings.damping
        if not on:
            if not isinstance(director.source, Amplify):
                raise CommandError("force amplification is not on")
            return self._stop(args, now)
        source = director.switch(Amplify(director.current_reference(), director.limits,
                                         director.box,
                                         Admittance(mass, damping, settings.deadband)), now)
        return source, (f"force amplification on: virtual mass {mass:g} kg, damping "
                        f"{damping:g} N s/m")
