"""One module's logic, pure: modes and staleness rules, setpoint checks, the tension loop step.

Modes (docs/design.md): STANDBY holds the pretension ``Tmin`` (or, if its cable is already loaded
when the agent starts, keeps it locked so that a restarted module drops nothing) and waits;
ACTIVE tracks setpoints; HOLD keeps the last valid tension once the newest setpoint is older than
``hold_after``; SAFE locks the cable length once it is older than ``safe_after``, when the
coordinator's token goes, when the coordinator asks for it, or on an e-stop; FAULT on a sensor
or actuator fault. SAFE after a timeout is left when the live coordinator's setpoints flow again,
bumplessly from the tension the module holds; SAFE after an e-stop and FAULT need ``release``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from agents.controller import (
    SetpointGuard,
    TensionController,
    TensionGains,
    tension_from_current,
)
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
CABLE_SLACK = 3.0  # N (and under a tenth of the floor): a cable reading less is slack or broken
# (a taut cable's transients dip well under the floor: 10 N after a fast 80 -> 30 N step, 4.5 N
# in a lift on a loaded machine; a cut cable reads its load cell's noise, about 0.3 N)
CABLE_DROP = 20.0  # N: a sudden drop this large (and more than half) in one sample
CABLE_TAUT = 200  # samples (0.2 s at 1 kHz) a cable must carry the floor before it can "break"
NO_FRAME = "sensor: no frame"
NOT_FOLLOWING = "actuator: tension does not follow its command"


@dataclass(frozen=True, slots=True)
class Frame:
    """One reading of the module's hardware (the sim's SensorFrame or a drive's reply)."""

    load_cell: float  # N
    yaw: float  # rad, direction of the cable from its exit point
    pitch: float  # rad
    drum_angle: float  # rad; 0 = no cable paid out
    drum_speed: float  # rad/s
    current: float  # A
    t: float  # s, the hardware's own clock: the loop's time step comes from it
    fault: str = ""  # a fault the hardware reports (a drive's error, a silent bus)


@dataclass(frozen=True, slots=True)
class Command:
    """What the module tells its drive for one period."""

    current: float
    brake: bool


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


class AgentCore:
    """The modes, the setpoint guard and the tension loop of one module."""

    def __init__(self, rig: Rig, spec: ModuleSpec) -> None:
        self.rig = rig
        self.spec = spec
        c = rig.control
        gains = TensionGains(c.tension_kp, c.tension_ki, c.tension_kd, c.tension_filter)
        self.controller = TensionController(gains, spec.drive.newtons_per_amp(),
                                            spec.drive.current_limit)
        self.guard = SetpointGuard(spec.t_min, spec.t_max, spec.tension_rate_max)
        self._from_current = spec.tension_source == "current"  # no load cell
        self._cable_before: float | None = None
        self._cable_bad = 0  # samples in a row that look like a broken cable
        self._cable_taut = 0  # samples in a row it has carried the floor since it went ACTIVE
        self.mode = ModuleMode.STANDBY
        self.faults: list[str] = []
        self.seq = 0
        self._coordinators: set[int] = set()  # epochs of the live coordinator tokens
        self.reject_reason = ""
        self.estopped = False
        self.rejected = 0
        self._wanted = spec.t_min
        self._setpoint_t = -math.inf
        self._setpoint_seq = 0
        self._setpoint_mode = SetpointMode.ACTIVE
        self._commanded = False  # has a setpoint ever been followed
        self._locked_standby: bool | None = None
        self._last_t: float | None = None
        self._tension = 0.0
        self.announced = False  # a clean stop is coming: ramp me out
        self.leaving = False  # a clean stop: hand the load over and go slack
        self._leave_rate = 0.0
        self._frame_now: float | None = None  # when the last frame was stepped on
        self._frame: Frame | None = None
        self._off_since: float | None = None  # since when the tension is off its command

    # ------------------------------------------------------------------ inputs

    @property
    def coordinator_alive(self) -> bool:
        """Whether a coordinator holds the rig's token now."""
        return bool(self._coordinators)

    @property
    def commanding_epoch(self) -> int | None:
        """The epoch of the coordinator that holds the rig's token (the highest, should two
        ever hold one)."""
        return max(self._coordinators) if self._coordinators else None

    def on_setpoint(self, sp: TensionSetpoint, now: float) -> bool:
        """A setpoint for this module; False (counted, with the reason in ``reject_reason``)
        if it is refused. Only the coordinator whose token is alive now commands: a setpoint
        of any other epoch, higher or lower, changes nothing."""
        epoch = self.commanding_epoch
        if sp.id != self.spec.id:
            reason = f"a setpoint for module {sp.id}"
        elif epoch is None:
            reason = "no live coordinator"
        elif sp.epoch != epoch:
            reason = f"epoch {sp.epoch} is not the commanding coordinator's ({epoch})"
        else:
            reason = ""
        if reason:
            self.rejected += 1
            self.reject_reason = reason
            return False
        self._wanted = sp.tension
        self._setpoint_t = now
        self._setpoint_seq = sp.seq
        self._setpoint_mode = sp.mode
        return True

    def on_coordinator(self, epoch: int, alive: bool) -> None:
        """The token of the coordinator of ``epoch`` appeared or went."""
        if alive:
            self._coordinators.add(epoch)
        else:
            self._coordinators.discard(epoch)

    def on_estop(self, engage: bool) -> None:
        """E-stop: lock the cable. Its release (``engage`` False) is the explicit release of
        ``release``: the module then resumes only when the coordinator's setpoints flow."""
        if engage:
            self.estopped = True
        else:
            self.release()

    def release(self) -> None:
        """Explicit release of an e-stop or a fault."""
        self.estopped = False
        self.faults.clear()
        if self.mode in (ModuleMode.SAFE, ModuleMode.FAULT):
            self.mode = ModuleMode.SAFE  # resumes like a timeout: when setpoints flow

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
        """A sensor or actuator fault."""
        if reason not in self.faults:
            self.faults.append(reason)

    def no_frame(self, now: float, stamp: float = 0.0) -> ModuleState | None:
        """The hardware gave no frame: once none has come for ``frame_timeout`` s (after a
        first one), FAULT; returns the state to publish then (the last one, in FAULT), since
        states stop with the frames."""
        if self._frame_now is None or now - self._frame_now <= self.rig.safety.frame_timeout:
            return None
        self.fault(NO_FRAME)
        self.mode = ModuleMode.FAULT
        self.seq += 1
        return self.state(stamp)

    def _faults(self) -> tuple[str, ...]:
        return (*self.faults, LEAVING) if self.announced else tuple(self.faults)

    # ------------------------------------------------------------------ the loop

    def _next_mode(self, now: float) -> ModuleMode:
        if self.faults:
            return ModuleMode.FAULT
        if self.estopped:
            return ModuleMode.SAFE
        if not self._commanded:
            fresh = now - self._setpoint_t <= self.rig.safety.hold_after
            if fresh and self._setpoint_mode is SetpointMode.ACTIVE:
                return ModuleMode.ACTIVE
            return ModuleMode.STANDBY
        age = now - self._setpoint_t
        if not self.coordinator_alive or age > self.rig.safety.safe_after or \
                self._setpoint_mode is SetpointMode.SAFE:
            return ModuleMode.SAFE
        if self.mode in (ModuleMode.SAFE, ModuleMode.FAULT):
            # leave SAFE only on a fresh ACTIVE setpoint from the live coordinator
            return ModuleMode.ACTIVE if age <= self.rig.safety.hold_after else self.mode
        return ModuleMode.HOLD if age > self.rig.safety.hold_after else ModuleMode.ACTIVE

    def step(self, frame: Frame, now: float, stamp: float = 0.0) -> tuple[Command, ModuleState]:
        """One tension-loop period and the state after it (``now`` a monotonic clock;
        ``stamp`` the wall-clock time the state carries)."""
        command = self.update(frame, now)
        return command, self.state(stamp)

    def update(self, frame: Frame, now: float) -> Command:
        """One tension-loop period, on the arrival of a hardware frame: the drive's command
        (the state to publish is :meth:`state`, built only when it is published)."""
        # the hardware's clock, not the arrival time: frames that queue up behind a stall
        # arrive together but still lie 1 ms apart
        dt = 1.0 / self.rig.rates.tension if self._last_t is None else frame.t - self._last_t
        self._last_t = frame.t
        self._frame_now = now
        if not all(math.isfinite(x) for x in (frame.load_cell, frame.yaw, frame.pitch,
                                              frame.drum_angle, frame.current)):
            self.fault("sensor: non-finite reading")
        if frame.fault:
            self.fault(frame.fault)
        if self._from_current:
            drive = self.spec.drive
            tension = tension_from_current(drive, frame.current,
                                           frame.drum_speed * drive.drum_radius)
        else:
            tension = frame.load_cell
        tension = tension if math.isfinite(tension) else self._tension
        self._tension = tension
        previous = self.mode
        mode = self._next_mode(now)
        if mode is ModuleMode.ACTIVE and previous in (ModuleMode.SAFE, ModuleMode.FAULT,
                                                      ModuleMode.STANDBY):
            self.guard.start_from(tension)  # bumpless from what the module holds
            self.controller.reset()
            self._commanded = True
            self._cable_taut = 0
        self.mode = mode
        if mode is ModuleMode.STANDBY and self._locked_standby is None:
            self._locked_standby = tension > self.spec.t_min + LOADED_MARGIN
            self.guard.start_from(tension)
        if self.leaving and mode is not ModuleMode.FAULT:
            mode = self.mode = ModuleMode.STANDBY
            self.guard.tracked = max(self.guard.tracked - self._leave_rate * dt, 0.0)
            if self.guard.tracked > 0.0:
                command = Command(self.controller.step(self.guard.tracked, tension, dt), False)
            else:
                command = Command(current=0.0, brake=False)  # slack: the drum turns freely
        elif mode in (ModuleMode.SAFE, ModuleMode.FAULT) or \
                (mode is ModuleMode.STANDBY and self._locked_standby):
            self.guard.start_from(tension)
            self.controller.reset()
            command = Command(current=tension / self.spec.drive.newtons_per_amp(), brake=True)
        else:
            wanted = self.spec.t_min if mode is ModuleMode.STANDBY else self._wanted
            tracked = self.guard.track(wanted, dt)  # HOLD keeps the last valid setpoint
            current = self.controller.step(tracked, tension, dt)
            if frame.drum_speed * self.spec.drive.drum_radius < -self.rig.control.take_up_speed:
                # taking up slack too fast: no more pull than the cable carries, so that the
                # drum does not snap the cable taut
                current = min(current, max(tension, 0.0) / self.spec.drive.newtons_per_amp())
            command = Command(current, brake=False)
            if mode is not ModuleMode.STANDBY:
                self._watch_following(tracked, tension, frame.drum_speed, now)
                self._watch_cable(tracked, tension, frame.drum_speed)
        self.seq += 1
        self._frame = frame
        return command

    def _watch_cable(self, tracked: float, tension: float, drum_speed: float) -> None:
        """A broken cable, within two samples: a cable that carried the floor a while and
        suddenly reads slack (from over half the floor to under ``CABLE_SLACK`` and a tenth of
        the floor in one sample, and still so in the next) while the module tracks at least
        the floor; or a sudden drop (more than half and more than ``CABLE_DROP`` N in a sample,
        twice) while the cable runs out. A cable that goes slack slowly (a module held while
        the others moved the payload) is taken up again, not faulted."""
        floor = self.spec.t_min
        before = self._cable_before
        self._cable_before = tension
        if self._cable_taut < CABLE_TAUT:  # a cable breaks once it has carried the floor for a
            # while: not while it is taken up (a slack cable snapping taut bounces)
            self._cable_taut = self._cable_taut + 1 if tension >= floor else 0
            self._cable_bad = 0
            return
        slack = floor > 0.0 and tracked >= floor and tension < min(CABLE_SLACK, 0.1 * floor)
        snapped = slack and before is not None and (before >= 0.5 * floor or
                                                    self._cable_bad > 0)
        drop = before is not None and drum_speed > 0.0 and \
            before - tension > max(0.5 * before, CABLE_DROP)
        self._cable_bad = self._cable_bad + 1 if snapped or drop else 0
        if self._cable_bad >= 2:
            self.fault(f"cable: broken ({tension:.1f} N, floor {floor:.0f} N)")
            self.mode = ModuleMode.FAULT  # in this very state: the coordinator drops it now
        elif slack and not snapped:
            self._cable_taut = 0  # slack, but not snapped: to be taken up again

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
            faults=self._faults(), setpoint_seq=self._setpoint_seq, stamp=stamp,
            rejected=self.rejected, reject_reason=self.reject_reason)
        return state

    def length(self, frame: Frame, tension: float) -> float:
        """Exit point to attachment: the cable paid out, stretched by its tension."""
        paid_out = max(frame.drum_angle * self.spec.drive.drum_radius, 0.0)
        stretch = max(tension, 0.0) / self.spec.cable_ea
        return paid_out * (1.0 + stretch)
