"""One module's logic, pure: modes and staleness rules, setpoint checks, the tension loop step.

Modes (docs/design.md; the table is :data:`agents.modes.AGENT`): STANDBY holds the pretension
``Tmin`` (or, if its cable is already loaded when the agent starts, keeps it locked so that a
restarted module drops nothing) and waits; ACTIVE tracks setpoints; HOLD keeps the last valid
tension once the newest setpoint is older than ``hold_after``; SAFE locks the cable length once
it is older than ``safe_after``, when the coordinator's token goes, when the coordinator asks
for it, or on an e-stop; FAULT on a sensor or actuator fault. SAFE after a timeout is left when
the live coordinator's setpoints flow again, bumplessly from the tension the module holds; SAFE
after an e-stop once it is released; FAULT only by a fault reset (:meth:`AgentCore.reset`)
whose causes are gone.
"""

from __future__ import annotations

import math
import time

from agents.controller import (
    MOVE,
    MOVE_MIN,
    SetpointGuard,
    TensionController,
    TensionFromCurrent,
    TensionGains,
    Winch,
)
from agents.crew import Stillness
from agents.hardware import Command, Frame
from agents.modes import AGENT, DRIVEN, Action, Event
from schemas.detectors import CableWatch, LoadCellWatch, cable_fall_rate
from schemas.messages import (
    LEAVING,
    ModuleInfo,
    ModuleMode,
    ModuleState,
    SetpointMode,
    TensionSetpoint,
)
from schemas.rig import ModuleSpec, Rig

LOADED_MARGIN = 20.0
"""N above Tmin: a cable this loaded when the agent starts holds a payload (a restarted
module), so STANDBY keeps it locked instead of easing it to the pretension."""
EPOCH_AHEAD = 60.0
"""s: a coordinator token whose epoch (its start, in ms of the wall clock) lies further ahead
of this module's clock is not a coordinator's (a forged far-future epoch once locked every
module out of the real coordinator)."""
TAKEOVER_RACE = 1.0
"""s after a module chose its commanding coordinator during which a higher epoch still takes
over (two coordinators that started together: every module settles on the same one); after
it, a live coordinator is never taken over by a later token."""
NO_FRAME = "sensor: no frame"
NOT_FOLLOWING = "actuator: tension does not follow its command"
TILT_FILTER = 0.05  # s: the low-pass on the IMU's tilt (its noise, 0.03 deg a sample, to 0.003)


def module_info(rig: Rig, module_id: str, backend: str | None = None,
                stamp: float = 0.0) -> ModuleInfo:
    """The ModuleInfo an agent publishes for a module of the rig."""
    spec = rig.module(module_id)
    return ModuleInfo(id=spec.id, anchor=spec.anchor, attachment=spec.attachment,
                      t_min=spec.t_min, t_max=spec.t_max,
                      tension_rate_max=spec.tension_rate_max, backend=backend or spec.hardware,
                      stamp=stamp, tension_source=spec.tension_source)


def unit_vector(yaw: float, pitch: float) -> tuple[float, float, float]:
    """The unit vector ``u`` toward the exit point, from the direction the encoders measure
    (from the exit point toward the payload)."""
    cp = math.cos(pitch)
    return (-cp * math.cos(yaw), -cp * math.sin(yaw), -math.sin(pitch))


class CommandingCoordinator:
    """Which coordinator commands this module: the rule of docs/design.md (Agent modes and
    safety). A token whose epoch lies more than :data:`EPOCH_AHEAD` ahead of the module's
    wall clock is refused. With none commanding, the highest live epoch takes command; a
    higher one that appears within :data:`TAKEOVER_RACE` of that choice takes over (two
    coordinators that started together), a later one never while the commanding token lives:
    a standby takes over only once it is gone (the hand-over of ``coordinator run``). What a
    plain rig cannot tell apart (a forged token of a plausible epoch declared while none
    commands) is what ``--tls`` closes."""

    def __init__(self) -> None:
        self.live: set[int] = set()
        self.epoch: int | None = None
        self._chosen_at = -math.inf

    def on_token(self, epoch: int, alive: bool, now: float, wall: float) -> str:
        """A coordinator token appeared or went (``now`` monotonic, ``wall`` the wall clock
        in seconds); returns why it is refused ("" if it is not)."""
        if not alive:
            self.live.discard(epoch)
            if epoch == self.epoch:
                self.epoch = max(self.live) if self.live else None
                self._chosen_at = now
            return ""
        ahead = epoch / 1000.0 - wall
        if ahead > EPOCH_AHEAD:
            return (f"coordinator token of epoch {epoch} refused: {ahead:.3g} s ahead of this "
                    f"module's clock (at most {EPOCH_AHEAD:g} s)")
        self.live.add(epoch)
        if self.epoch is None:
            self.epoch, self._chosen_at = epoch, now
        elif epoch > self.epoch and now - self._chosen_at <= TAKEOVER_RACE:
            self.epoch = epoch
        return ""


class AgentCore:
    """The modes (:data:`agents.modes.AGENT`), the setpoint guard and the tension loop of one
    module."""

    def __init__(self, rig: Rig, spec: ModuleSpec) -> None:
        self.rig = rig
        self.spec = spec
        c = rig.control
        gains = TensionGains(c.tension_kp, c.tension_ki, c.tension_kd, c.tension_filter)
        d = spec.drive
        winch = Winch(d.friction_coulomb, d.friction_viscous, d.reflected_mass(),
                      c.tension_latency) if c.winch_feedforward else Winch()
        self.controller = TensionController(gains, d.newtons_per_amp(), d.current_limit, winch,
                                            rig.rates.tension)
        self.guard = SetpointGuard(spec.t_min, spec.t_max, spec.tension_rate_max,
                                   c.tension_accel_max if c.winch_feedforward else 0.0,
                                   move=max(MOVE * d.friction_coulomb, MOVE_MIN))
        # no load cell: the tension from the motor's current
        self._from_current = (TensionFromCurrent(spec.drive)
                              if spec.tension_source == "current" else None)
        # with one: the load cell checked against the motor's current (issue 34)
        self._current_check: TensionFromCurrent | None = None
        self.load_cell: LoadCellWatch | None = None
        if self._from_current is None:
            self._current_check = TensionFromCurrent(spec.drive)
            self.load_cell = LoadCellWatch(rig.safety.load_cell, spec.drive.friction_coulomb)
        self.cable = CableWatch(rig.safety.cable, spec.t_min)
        self.mode = ModuleMode.STANDBY
        self.faults: list[str] = []
        self.seq = 0
        self.commanding = CommandingCoordinator()
        self.reject_reason = ""
        self.rejected = 0
        # inputs the events are classified from (:meth:`event`)
        self.estopped = False  # latched until released
        self.leaving = False  # a clean stop's last step was taken: let down and go slack
        self.announced = False  # a clean stop is coming: ramp me out (a flag in the state)
        self._commanded = False  # a setpoint has been followed (TRACK or RESUME)
        self.wanted = spec.t_min  # N: what the last setpoint followed asked for
        self.setpoint_t = -math.inf  # when it came (the loop's clock)
        self.setpoint_seq = 0  # its seq
        self._setpoint_epoch: int | None = None
        self._setpoint_mode = SetpointMode.ACTIVE
        self._standby_locked = False  # a loaded cable at start: decided on the first frame
        self._last_t: float | None = None
        self._base_motion: tuple[tuple[float, float, float], float] | None = None
        self._tension = 0.0
        self._leave_rate = 0.0
        self._frame_now: float | None = None  # when the last frame was stepped on
        self._frame: Frame | None = None
        self._off_since: float | None = None  # since when the tension is off its command
        self.tilt = spec.tilt  # its base's tilt from its IMU, low-passed (the rig file's first)
        mobile = spec.mobility
        self.stillness = Stillness() if mobile is not None and mobile.vehicle == "crew" \
            else None  # a base carried by hand: its IMU says when it moves (issue 31)

    # ------------------------------------------------------------------ inputs

    @property
    def coordinator_alive(self) -> bool:
        """Whether a coordinator commands this module now."""
        return self.commanding.epoch is not None

    @property
    def commanding_epoch(self) -> int | None:
        """The epoch of the coordinator that commands this module (see
        :class:`CommandingCoordinator`)."""
        return self.commanding.epoch

    def on_setpoint(self, sp: TensionSetpoint, now: float) -> bool:
        """A setpoint for this module; False (counted, with the reason in ``reject_reason``)
        if it is refused. Only the commanding coordinator commands, and its ``seq`` strictly
        increases: a setpoint of any other epoch, or one not newer than the last followed (a
        replay, or one overtaken), changes nothing."""
        epoch = self.commanding_epoch
        if sp.id != self.spec.id:
            reason = f"a setpoint for module {sp.id}"
        elif epoch is None:
            reason = "no live coordinator"
        elif sp.epoch != epoch:
            reason = f"epoch {sp.epoch} is not the commanding coordinator's ({epoch})"
        elif sp.epoch == self._setpoint_epoch and sp.seq <= self.setpoint_seq:
            reason = f"seq {sp.seq} is not after {self.setpoint_seq} (a replay, or late)"
        else:
            reason = ""
        if reason:
            self.rejected += 1
            self.reject_reason = reason
            return False
        self.wanted = sp.tension
        self.setpoint_t = now
        self.setpoint_seq, self._setpoint_epoch = sp.seq, sp.epoch
        self._setpoint_mode = sp.mode
        return True

    def on_coordinator(self, epoch: int, alive: bool, now: float = 0.0,
                       wall: float | None = None) -> None:
        """The token of the coordinator of ``epoch`` appeared or went (``wall``: this
        module's wall clock, s; the time now if not given)."""
        reason = self.commanding.on_token(epoch, alive, now,
                                          time.time() if wall is None else wall)
        if reason:
            self.rejected += 1
            self.reject_reason = reason

    def on_estop(self, engage: bool) -> None:
        """An e-stop engages (locks the cable) or is released: released, the module resumes
        only when the coordinator's setpoints flow. A release clears no fault."""
        self.estopped = engage

    def reset(self, now: float) -> str:
        """The fault reset, a deliberate act of its own (ISO 13850, IEC 60204-1): FAULT ->
        SAFE, which resumes like a timeout, when the setpoints flow. Refused, with the
        reason, while a fault's cause is still there; "" once done (or with no fault)."""
        if self.mode is not ModuleMode.FAULT:
            return ""
        causes = self.persisting(now)
        if causes:
            return "reset refused: " + "; ".join(causes)
        self._enter(Event.RESET)
        return ""

    def persisting(self, now: float) -> list[str]:
        """The causes of this module's faults that are still there (``now`` on the clock
        of :meth:`update`)."""
        frame, out = self._frame, []
        if frame is None or self._frame_now is None or \
                now - self._frame_now > self.rig.safety.frame_timeout:
            out.append("no hardware frame")
        elif frame.fault:
            out.append(f"the hardware still reports {frame.fault!r}")
        elif not _finite(frame):
            out.append("a sensor still reads non-finite")
        slack = self.cable.still_slack(self._tension)
        if slack:
            out.append(slack)
        return out

    def announce_leave(self) -> None:
        """A clean stop, first step: say so in the state (``faults`` holds "leaving") and keep
        following setpoints while the coordinator ramps this module's share out."""
        self.announced = True

    def leave(self) -> None:
        """A clean stop, last step (the coordinator has dropped the module): ignore setpoints,
        let the tension down to zero over ``leave_time`` and then free the drum."""
        if not self.leaving:
            self.leaving = True
            self._leave_rate = max(self.guard.tracked, self._tension, 1.0) / \
                self.rig.safety.leave_time

    @property
    def left(self) -> bool:
        """True once a leaving module has let its tension down."""
        return self.leaving and self.guard.tracked <= 0.0

    def fault(self, reason: str) -> None:
        """A sensor or actuator fault (latched: FAULT at the next decision)."""
        if reason not in self.faults:
            self.faults.append(reason)

    def no_frame(self, now: float, stamp: float = 0.0) -> ModuleState | None:
        """The hardware gave no frame: once none has come for ``frame_timeout`` s (after a
        first one), FAULT; returns the state to publish then (the last one, in FAULT), since
        states stop with the frames. ``now`` on the clock of :meth:`update`'s."""
        if self._frame_now is None or now - self._frame_now <= self.rig.safety.frame_timeout:
            return None
        return self.frames_lost(stamp)

    def frames_lost(self, stamp: float = 0.0) -> ModuleState:
        """The hardware's frames have stopped for longer than the loop allows (its caller
        judged it, on the wall clock: a loop that steps on the sim's time cannot see its own
        clock stop): FAULT, and the state to publish."""
        self.fault(NO_FRAME)
        self._enter(Event.FAULT)
        self.seq += 1
        return self.state(stamp)

    def _faults(self) -> tuple[str, ...]:
        return (*self.faults, LEAVING) if self.announced else tuple(self.faults)

    # ------------------------------------------------------------------ the mode machine

    def event(self, now: float) -> Event:
        """What this step knows, as the first :class:`agents.modes.Event` that holds."""
        if self.faults:
            return Event.FAULT
        if self.leaving:
            return Event.LEAVE
        if self.estopped:
            return Event.ESTOP
        age = now - self.setpoint_t
        s = self.rig.safety
        if not self._commanded:
            fresh = age <= s.hold_after and self._setpoint_mode is SetpointMode.ACTIVE
            return Event.FRESH if fresh and self.coordinator_alive else Event.UNCOMMANDED
        if not self.coordinator_alive:
            return Event.COORDINATOR_GONE
        if self._setpoint_mode is SetpointMode.SAFE:
            return Event.SAFE_ASKED
        if age > s.safe_after:
            return Event.STALE
        if age > s.hold_after:
            return Event.LATE
        return Event.FRESH

    def _enter(self, event: Event) -> None:
        """Take the table's edge for ``event`` in this mode, if there is one: the one place
        a module's mode changes."""
        edge = AGENT.next(self.mode, event)
        if edge is None:
            return
        self.mode = ModuleMode(edge.target)
        if edge.action in (Action.TRACK, Action.RESUME):
            self.guard.start_from(self._tension)  # bumpless from what the module holds
            self.controller.reset()
            self._commanded = True
            if edge.action is Action.TRACK:
                self.cable.rearm()  # taken up anew: judged once taut again
        elif edge.action is Action.CLEAR:
            self.faults.clear()
            self.cable.clear()
            if self.load_cell is not None:
                self.load_cell.clear()
            self._off_since = None

    # ------------------------------------------------------------------ the loop

    def step(self, frame: Frame, now: float, stamp: float = 0.0) -> tuple[Command, ModuleState]:
        """One tension-loop period and the state after it (``now`` a monotonic clock;
        ``stamp`` the wall-clock time the state carries)."""
        command = self.update(frame, now)
        return command, self.state(stamp)

    def update(self, frame: Frame, now: float) -> Command:
        """One tension-loop period, on the arrival of a hardware frame: the mode machine
        decides, the detectors judge the sample (a fault they find takes FAULT in this very
        step), the mode's command goes to the drive (the state to publish is :meth:`state`,
        built only when it is published)."""
        # the hardware's clock, not the arrival time: frames that queue up behind a stall
        # arrive together but still lie 1 ms apart
        dt = 1.0 / self.rig.rates.tension if self._last_t is None else frame.t - self._last_t
        self._last_t = frame.t
        self._frame_now = now
        if not _finite(frame):
            self.fault("sensor: non-finite reading")
        if frame.fault:
            self.fault(frame.fault)
        if frame.tilt is not None:
            if self.stillness is not None:
                self.stillness.update(frame.tilt, frame.t)
            a = min(max(dt, 0.0) / TILT_FILTER, 1.0)
            self.tilt = (self.tilt[0] + a * (frame.tilt[0] - self.tilt[0]),
                         self.tilt[1] + a * (frame.tilt[1] - self.tilt[1]))
        if self._from_current is not None:
            tension = self._from_current.update(
                frame.current, frame.drum_speed * self.spec.drive.drum_radius, dt)
        else:
            tension = self.spec.tension_of(frame.load_cell)
        tension = tension if math.isfinite(tension) else self._tension
        self._tension = tension
        self._enter(self.event(now))
        driven = self.mode in DRIVEN
        if driven:
            self._watch_following(self.guard.tracked, tension, frame.drum_speed, now)
        cable_speed = frame.drum_speed * self.spec.drive.drum_radius
        verdict = self.cable.update(
            frame.t, tension, self.guard.tracked, frame.drum_speed > 0.0, driven,
            fall_rate=cable_fall_rate(self.spec.cable_ea, self.length(frame, tension),
                                      cable_speed, self.rig.control.max_speed))
        if verdict:
            self.fault(verdict)
        if self.load_cell is not None and self._current_check is not None:
            from_current = self._current_check.update(frame.current, cable_speed, dt)
            verdict = self.load_cell.update(frame.t, frame.load_cell, tension, from_current,
                                            driven)
            if verdict:
                self.fault(verdict)
        if self.faults:  # a fault the detectors found locks this very step
            self._enter(Event.FAULT)
        if self._frame is None:  # the first frame
            self._standby_locked = tension > self.spec.t_min + LOADED_MARGIN
            self.guard.start_from(tension)
        self.seq += 1
        self._frame = frame
        return self._command(frame, tension, dt)

    def _command(self, frame: Frame, tension: float, dt: float) -> Command:
        """What the mode does at the drive."""
        mode, npa = self.mode, self.spec.drive.newtons_per_amp()
        if mode is ModuleMode.STANDBY and self.leaving:
            self.guard.tracked = max(self.guard.tracked - self._leave_rate * dt, 0.0)
            if self.guard.tracked > 0.0:
                return Command(self.controller.step(self.guard.tracked, tension, dt), False)
            return Command(current=0.0, brake=False)  # slack: the drum turns freely
        if mode in (ModuleMode.SAFE, ModuleMode.FAULT) or \
                (mode is ModuleMode.STANDBY and self._standby_locked):
            self.guard.start_from(tension)
            self.controller.reset()
            return Command(current=tension / npa, brake=True)
        wanted = self.spec.t_min if mode is ModuleMode.STANDBY else self.wanted
        tracked = self.guard.track(wanted, dt)  # HOLD keeps the last valid setpoint
        # the plain loop has no drum term: no cable stiffness to work out on its hot path
        stiffness = self._stiffness(frame, tension) if self.rig.control.winch_feedforward \
            else 0.0
        current = self.controller.step(tracked, tension, dt, self.guard.rate, self.guard.accel,
                                       stiffness, wanted - tracked if self.guard.moving else 0.0,
                                       self.base_cable_speed(frame))
        if frame.drum_speed * self.spec.drive.drum_radius < -self.rig.control.take_up_speed:
            # taking up slack too fast: no more pull than the cable carries, so that the drum
            # does not snap the cable taut
            current = min(current, max(tension, 0.0) / npa)
        return Command(current, brake=False)

    def on_base_motion(self, velocity: tuple[float, float, float], heading: float) -> None:
        """Its base's velocity (world, m/s) and heading (rad), from its odometry: the drum
        pays out or takes in what the base's motion asks of the cable (issue 31)."""
        self._base_motion = None if not any(velocity) else (velocity, heading)

    def base_cable_speed(self, frame: Frame) -> float:
        """The cable speed (m/s, + paying out) its base's motion asks: the exit point's
        velocity along the cable, in the base's frame (0 while the base stands)."""
        if self._base_motion is None:
            return 0.0
        (vx, vy, vz), heading = self._base_motion
        c, s = math.cos(heading), math.sin(heading)
        u = unit_vector(frame.yaw, frame.pitch)
        return u[0] * (c * vx + s * vy) + u[1] * (-s * vx + c * vy) + u[2] * vz

    def _stiffness(self, frame: Frame, tension: float) -> float:
        """The cable's axial stiffness now (N/m): EA over the length it spans."""
        return self.spec.cable_ea / max(self.length(frame, tension), 0.05)

    def _watch_following(self, tracked: float, tension: float, drum_speed: float,
                         now: float) -> None:
        """An actuator fault: the tension stays off what it tracks while the drum does not
        turn (a jammed drum, a dead drive). Off while turning is taking up slack (the speed
        governor holds the pull back on purpose) or paying out: not a fault."""
        s, drive = self.rig.safety, self.spec.drive
        turning = abs(drum_speed * drive.drum_radius) > drive.stiction_band
        if turning or abs(tracked - tension) <= s.follow_error_max:
            self._off_since = None
        elif self._off_since is None:
            self._off_since = now
        elif now - self._off_since > s.follow_error_time:
            self.fault(NOT_FOLLOWING)

    def state(self, stamp: float = 0.0) -> ModuleState:
        """The module's state after the last :meth:`update`."""
        frame, tension = self._frame, self._tension
        assert frame is not None, "update() first"
        state = ModuleState(
            id=self.spec.id, seq=self.seq, mode=self.mode, tension=tension,
            tension_cmd=max(self.guard.tracked, 0.0),
            u=unit_vector(frame.yaw, frame.pitch), length=self.length(frame, tension),
            speed=frame.drum_speed * self.spec.drive.drum_radius, current=frame.current,
            faults=self._faults(), setpoint_seq=self.setpoint_seq, stamp=stamp,
            rejected=self.rejected, reject_reason=self.reject_reason, tilt=self.tilt)
        return state

    def length(self, frame: Frame, tension: float) -> float:
        """Exit point to attachment: the cable paid out (from the drum's zero, plus what its
        reading lacks: ``length_zero``), stretched by its tension."""
        paid_out = max(frame.drum_angle * self.spec.drive.drum_radius + self.spec.length_zero,
                       0.0)
        stretch = max(tension, 0.0) / self.spec.cable_ea
        return paid_out * (1.0 + stretch)


def _finite(frame: Frame) -> bool:
    """Whether every reading of a frame is finite (a sum of finite readings is finite)."""
    return math.isfinite(frame.load_cell + frame.yaw + frame.pitch + frame.drum_angle +
                         frame.current)
