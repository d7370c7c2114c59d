"""An operator's client of a running rig: send OperatorCommands to the coordinator's command
queryable and follow its status (the CLI's goto, path, jog, amplify, hold, stop, and teleop).

From a lab's script::

    with RigClient("paper-planar4", ["tcp/127.0.0.1:7447"]) as rig:
        print(rig.goto([0.5, 0.0, 1.2]))  # Outcome(ok=True, message='arrived', ...)
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from co3mandr.rig.observe import RigObserver
from runtime.bridge import Bridge, open_bridge
from runtime.security import Security
from schemas import keys
from schemas.errors import SchemaError
from schemas.messages import CoordinatorStatus, EStop, OperatorCommand, OperatorReply
from schemas.rig import Rig

if TYPE_CHECKING:
    from coordinator.plan import Plan

WAIT_MARGIN = 15.0  # s a --wait allows beyond the motion's expected duration
JOG_TTL_MS = 300.0  # a jog's life unless renewed
JOG_RENEW = 0.1  # s between two renewals of a jog
SLOWEST = 0.05  # the lowest real-time factor of a rig on the sim's clock a follow waits for
SILENT = 2.0  # s without a coordinator status: it went silent
SILENT_SIM = 0.5  # s of the rig's time without one, on the sim's clock (its wall seconds are
# the real-time factor's inverse: a rig at 0.1 of real time says its 20 Hz status twice a second)


class ClientError(RuntimeError):
    """The rig did not answer, or answered something that is not an OperatorReply."""


class Refused(ClientError):
    """The coordinator answered and refused the command (its reply's message says why)."""


@dataclass(frozen=True, slots=True)
class Outcome:
    """How a followed motion ended."""

    ok: bool
    message: str
    position_error: float = math.nan
    orientation_error: float = math.nan


class RigClient:
    """A zenoh client session to one rig (``connect``: its endpoints; client mode, so that a
    query sent right after opening is answered), or ``bridge``, a session of the caller's
    (the client closes it); ``security``: a secured rig's certificate and access control."""

    def __init__(self, rig: str, connect: list[str], bridge: Bridge | None = None,
                 security: Security | None = None) -> None:


        self.rig = rig
        self.connect = connect
        self.role = security.role if security else None
        self.bridge = bridge or open_bridge([], connect, mode="client", security=security)
        self.observer = RigObserver(self.bridge, rig, states=False, setpoints=False,
                                    poses=False, history=200)
        self._estop = self.bridge.publisher(keys.estop(rig))

    def close(self) -> None:
        """End the session."""
        self.bridge.close()

    def __enter__(self) -> RigClient:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def command(self, name: str, args: dict[str, Any] | None = None,
                timeout: float = 3.0) -> OperatorReply:
        """Send one command and return the coordinator's reply (ClientError if none)."""
        payload = OperatorCommand(name, args or {}, time.time()).encode()
        replies = self.bridge.query(keys.coordinator_cmd(self.rig, name), payload, timeout)
        if not replies:
            denied = "" if self.role is None else \
                f"; or the rig's access control does not let {self.role} send it"
            raise ClientError(f"no coordinator of rig {self.rig} answered {name!r} within "
                              f"{timeout:.1f} s (connected to {', '.join(self.connect)}"
                              f"{denied})")
        try:
            return OperatorReply.decode(replies[0])
        except SchemaError as exc:
            raise ClientError(f"the coordinator's reply to {name!r} is not valid: {exc}") \
                from None

    def status(self, timeout: float = 3.0) -> CoordinatorStatus | None:
        """The newest coordinator status (waiting up to ``timeout`` s for a first one)."""
        seen = self.observer.next_status(-math.inf, timeout)
        return seen.message if seen is not None else None

    def estop(self, engage: bool, reason: str = "") -> None:
        """Engage or release the rig's e-stop (sent three times: a lost packet must not
        lose an e-stop; repeats are harmless)."""
        message = EStop(engage=engage, source="co3mandr-client", reason=reason,
                        stamp=time.time())
        for _ in range(3):
            self._estop.put(message)
            time.sleep(0.02)

    def reset(self, modules: Sequence[str], timeout: float = 2.0) -> list[OperatorReply]:
        """The fault reset of ``modules``: each module's own (its FAULT to SAFE, refused while
        a cause persists), then the coordinator's (its own broken-cable verdicts); one reply
        each, a module that does not answer as a refusal that says so."""
        out = []
        for module_id in modules:
            replies = self.bridge.query(keys.module_reset(self.rig, module_id), b"", timeout)
            try:
                out.append(OperatorReply.decode(replies[0]) if replies else OperatorReply(
                    ok=False, message=f"{module_id}: no answer within {timeout:.1f} s"))
            except SchemaError as exc:
                out.append(OperatorReply(ok=False, message=f"{module_id}: {exc}"))
        try:
            out.append(self.command("reset", {"modules": ",".join(modules)}, timeout))
        except ClientError as exc:
            out.append(OperatorReply(ok=False, message=str(exc)))
        return out

    def send(self, name: str, args: dict[str, Any] | None = None) -> OperatorReply:
        """:meth:`command`, and :class:`Refused` unless the coordinator accepted it."""
        reply = self.command(name, args)
        if not reply.ok:
            raise Refused(f"refused: {reply.message}")
        return reply

    def follow_reply(self, reply: OperatorReply, timeout: float | None = None) -> Outcome:
        """Follow the motion an accepted command started (its reply names it)."""
        return self.follow(int(reply.data.get("motion", 0)),
                           max(float(reply.data.get("duration_s", 0.0)), 0.0), timeout)

    def goto(self, position: Sequence[float], rpy: Sequence[float] | None = None,
             speed: float | None = None, wait: bool = True,
             timeout: float | None = None) -> Outcome:
        """Move the payload's COM in a straight line to ``position`` (m; and to ``rpy``, rad,
        on a 6-DoF rig) and, with ``wait``, follow it until it arrives."""
        args: dict[str, Any] = {"position": [float(v) for v in position]}
        if rpy is not None:
            args["rpy"] = [float(v) for v in rpy]
        if speed is not None:
            args["speed"] = float(speed)
        reply = self.send("goto", args)
        return self.follow_reply(reply, timeout) if wait else Outcome(True, reply.message)

    def jog(self, velocity: Sequence[float], seconds: float,
            angular_velocity: Sequence[float] | None = None, ttl_ms: float = JOG_TTL_MS,
            on_start: Callable[[OperatorReply], None] | None = None,
            on_late: Callable[[str], None] | None = None) -> CoordinatorStatus | None:
        """Jog at ``velocity`` (m/s) for ``seconds``: renewed every :data:`JOG_RENEW` s (each
        jog lasts its ``ttl_ms`` unless renewed, so the payload stops if this client dies),
        then stop; the newest status once stopped. :class:`Refused` if a renewal is;
        ``on_late(words)`` for a renewal that came after its jog had lapsed (the payload then
        crawls: see :func:`late_renewal`)."""
        command: dict[str, Any] = {"velocity": [float(v) for v in velocity], "ttl_ms": ttl_ms}
        if angular_velocity is not None:
            command["angular_velocity"] = [float(v) for v in angular_velocity]
        end = time.monotonic() + seconds
        for n in range(int(seconds / JOG_RENEW) + 2):
            reply = self.send("jog", command)
            if n == 0 and on_start is not None:
                on_start(reply)
            late = late_renewal(reply)
            if late and on_late is not None:
                on_late(late)
            if time.monotonic() + JOG_RENEW >= end:
                break
            time.sleep(JOG_RENEW)
        self.command("stop")
        return self.status(1.0)

    def follow(self, motion: int, duration: float, timeout: float | None = None,
               poll: float = 0.05) -> Outcome:
        """Follow motion number ``motion`` until the payload has arrived (within the rig's
        tolerances), the motion fails (SAFE, replaced by another command, the coordinator
        silent) or ``timeout`` s pass (default: its duration plus a margin, the duration on
        the rig's own time if it runs on the sim's clock)."""
        limit = (duration + WAIT_MARGIN) if timeout is None else timeout

        def judge(s: CoordinatorStatus) -> Outcome | None:
            if s.mode == "SET_DOWN":
                return Outcome(False, f"the coordinator is setting the payload down: "
                                      f"{s.set_down}", s.pose_error, s.orientation_error)
            if s.motion > motion:
                return Outcome(False, f"motion {motion} was replaced by motion {s.motion} "
                                      f"({s.source})", s.pose_error, s.orientation_error)
            if s.motion == motion and s.mode == "SAFE":
                return Outcome(False, "the coordinator went SAFE (e-stop, or the modules "
                                      "cannot hold the payload)", s.pose_error,
                               s.orientation_error)
            if s.motion == motion and s.arrived:
                return Outcome(True, "arrived", s.pose_error, s.orientation_error)
            return None

        outcome = self.watch_status(limit, judge, poll)
        if outcome is not None:
            return outcome
        s = self.observer.latest_status()
        return Outcome(False, f"timed out after {limit:.0f} s of the rig's time" +
                       (" (on the sim's clock)" if s is not None and s.clock == "sim" else ""),
                       s.pose_error if s is not None else math.nan,
                       s.orientation_error if s is not None else math.nan)

    def relocate(self, module: str, to: Sequence[float], heading: float | None = None,
                 margin: float | None = None, wait: bool = True,
                 timeout: float | None = None,
                 on_phase: Callable[[str], None] | None = None,
                 on_accept: Callable[[OperatorReply], None] | None = None) -> Outcome:
        """Move ``module``'s base to its site ``to`` (m, world; turning to ``heading``, rad)
        while the others hold the payload (issue 31); with ``wait``, follow it phase by phase
        (each new one to ``on_phase``) until it is over: ok once its base is placed anew and
        its share ramped back in, not ok if it is stuck or the coordinator goes silent.
        :class:`Refused` with the coordinator's reason if it cannot be done; ``on_accept``:
        the coordinator's reply once accepted."""
        args: dict[str, Any] = {"module": module, "to": [float(v) for v in to]}
        if heading is not None:
            args["heading"] = float(heading)
        if margin is not None:
            args["margin"] = float(margin)
        reply = self.send("relocate", args)
        if on_accept is not None:
            on_accept(reply)
        if not wait:
            return Outcome(True, reply.message)
        return self.follow_relocation(int(reply.data.get("relocation", 0)), module,
                                      float(reply.data.get("duration_s", 0.0)), timeout,
                                      on_phase)

    def follow_relocation(self, number: int, module: str, duration: float,
                          timeout: float | None = None,
                          on_phase: Callable[[str], None] | None = None,
                          poll: float = 0.05) -> Outcome:
        """Follow relocation ``number`` (of ``module``) to its end (see :meth:`relocate`);
        ``timeout``: of the rig's time (default: its ``duration`` and a margin; an e-stop's
        hold counts)."""
        limit = (duration + WAIT_MARGIN) if timeout is None else timeout
        phase = ""

        def judge(s: CoordinatorStatus) -> Outcome | None:
            nonlocal phase
            if s.relocation > number:
                return Outcome(False, f"relocation {number} was followed by another")
            if s.relocation != number:
                return None
            now_phase = s.phase if s.relocating == module else "over"
            if now_phase != phase and on_phase is not None:
                on_phase(now_phase)
            phase = now_phase
            if phase == "over":
                return Outcome(True, f"{module} relocated")
            if phase == "stuck":
                return Outcome(False, f"{module} is stuck (its base did not arrive, or was "
                                      "not found within its bound, in its time): it stays "
                                      "at its floor, the payload held")
            return None

        outcome = self.watch_status(limit, judge, poll)
        if outcome is not None:
            return outcome
        return Outcome(False, f"timed out after {limit:.0f} s of the rig's time in phase "
                              f"{phase or 'unknown'}")

    def carry_plan(self, rig: Rig, goal: Sequence[float], margin: float | None = None,
                   budget: float | None = None, glide: bool = False) -> Plan:
        """The plan of a carry to ``goal`` (its COM, world m) from where the coordinator has
        the payload and the bases now (its ``bases`` command), made here: a plan takes up to
        seconds, which the coordinator's cycle has not got (:class:`CarryPlanner`; ``glide``:
        by glides, its modules driving while they carry, not by relocations)."""
        from coordinator.plan import MARGIN
        from coordinator.planner import PLAN_BUDGET, CarryPlanner

        reply = self.command("bases")
        if not reply.ok:
            raise Refused(f"refused: {reply.message}")
        d = reply.data
        modules = str(d.get("modules", "")).split(",")
        bases = {m: (b, h) for m, b, h in zip(modules, d.get("bases", []), d.get("headings", []),
                                              strict=False)}
        planner = CarryPlanner(rig, MARGIN if margin is None else margin, glide=glide)
        return planner.plan(d.get("position", [0.0, 0.0, 0.0]), goal, bases,
                            budget=PLAN_BUDGET if budget is None else budget)

    def follow_carry(self, expected: float, timeout: float | None = None,
                     on_step: Callable[[str], None] | None = None,
                     poll: float = 0.05) -> Outcome:
        """Follow the carry under way until it is done or fails (each new step's words to
        ``on_step``); ``timeout``: of the rig's time (default: its ``expected`` duration and a
        margin; an e-stop's hold counts)."""
        limit = (expected + 4 * WAIT_MARGIN) if timeout is None else timeout
        words = ""

        def judge(s: CoordinatorStatus) -> Outcome | None:
            nonlocal words
            if s.carry != words and s.carry:
                words = s.carry
                if on_step is not None:
                    on_step(words)
            if words.startswith(("done", "failed")):
                return Outcome(words.startswith("done"), words, s.pose_error,
                               s.orientation_error)
            return None

        outcome = self.watch_status(limit, judge, poll)
        if outcome is not None:
            return outcome
        return Outcome(False, f"timed out after {limit:.0f} s of the rig's time ({words})")

    def watch_status(self, limit: float, judge: Callable[[CoordinatorStatus], Outcome | None],
                     poll: float = 0.05) -> Outcome | None:
        """Judge the coordinator's newest status every ``poll`` s until ``judge`` gives an
        outcome, the coordinator goes silent (judged by its sim's real-time factor on the
        sim's clock) or ``limit`` s of the rig's time pass (None)."""
        start, last_seen, factor = self.observer.rig_time(), time.monotonic(), 1.0
        for _ in range(int(limit / SLOWEST / poll) + 2):
            seen = self.observer.status[-1] if self.observer.status else None
            if seen is not None:
                s: CoordinatorStatus = seen.message
                last_seen = max(last_seen, seen.mono)
                if s.clock == "sim" and s.realtime_factor > 0.0:
                    factor = max(min(s.realtime_factor, 1.0), SLOWEST)
                outcome = judge(s)
                if outcome is not None:
                    return outcome
            if time.monotonic() - last_seen > max(SILENT, SILENT_SIM / factor):
                return Outcome(False, "the coordinator went silent")
            now = self.observer.rig_time()
            start = now if start is None else start
            if now is not None and start is not None and now - start >= limit:
                return None
            time.sleep(poll)
        return None


def late_renewal(reply: OperatorReply) -> str:
    """In words, how late a jog renewal came, from the coordinator's reply ("" in time)."""
    lapsed = float(reply.data.get("lapsed_ms", 0.0) or 0.0)
    if lapsed <= 0.0:
        return ""
    return (f"a jog renewal came {lapsed:.0f} ms after its jog had lapsed: the payload slows "
            "between renewals (this machine or its network is behind: see the status line)")


def read_waypoints(path: str) -> list[list[float]]:
    """Waypoints from a CSV file: one pose per row, ``x, y, z`` (m) or ``x, y, z, roll, pitch,
    yaw`` (m, rad); a first row of column names is skipped, as are blank lines and ``#``
    comments. ValueError naming the file and line of a bad row."""
    import csv

    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    except OSError as exc:
        raise ValueError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    out: list[list[float]] = []
    for number, row in enumerate(rows, start=1):
        cells = [c.strip() for c in row]
        if not any(cells) or cells[0].startswith("#"):
            continue
        try:
            values = [float(c) for c in cells if c]
        except ValueError:
            if not out and number == next(i for i, r in enumerate(rows, 1) if any(r)):
                continue  # the header
            raise ValueError(f"{path}:{number}: not numbers: {','.join(row)}") from None
        if len(values) not in (3, 6) or not all(math.isfinite(v) for v in values):
            raise ValueError(f"{path}:{number}: expected 3 (x, y, z) or 6 (x, y, z, roll, "
                             f"pitch, yaw) finite numbers, got {len(values)}")
        out.append(values)
    if not out:
        raise ValueError(f"{path}: no waypoints")
    return out
