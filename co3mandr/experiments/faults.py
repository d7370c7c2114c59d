"""``co3mandr experiment faults``: fault scenarios against the multi-process rig, with figures.

On one launched rig, in turn: the coordinator frozen (SIGSTOP) for 30 ms, 300 ms and 3 s; one
agent frozen for the same; a forged setpoint from an outside client (an epoch of 2**62); that
agent's network link cut for 3 s (where this machine lets us put it in a network namespace
of its own, :mod:`co3mandr.rig.netns`; the report says why not otherwise); the agent killed (and
restarted); a cable cut (over ``co3mandr/<rig>/sim/fault``). The rig runs secured over QUIC
(certificates made for the run), as it would across machines: over TCP a silently dead link
stalls every session for up to 10 s (see :mod:`co3mandr.rig.launch`). For each: when
it was detected (the first sign on the wire: a module in HOLD or SAFE, dropped, refusing, or in
FAULT), the payload's largest displacement (the sim's true pose), the largest cable tension,
and whether the rig recovered (ACTIVE with the expected members, the payload back within
2 cm). Writes ``DIR/faults/report.md`` and ``DIR/faults/figures.json``.
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from co3mandr.rig.launch import LiveRig
from co3mandr.rig.netns import Namespace, NamespaceError, namespace
from co3mandr.rig.observe import RigObserver
from schemas import keys
from schemas.link import FaultKind, SimFault
from schemas.messages import ModuleMode, TensionSetpoint
from schemas.rig import Rig

VICTIM = "right-low"  # the module the module-level faults hit (the rig's last one)
SETTLE = 40.0  # s for the rig to lift, or to recover
AFTER = 2.0  # s after a fault's end over which its figures are still taken
QUIET = 1.0  # s at rest before each fault
RECOVER_FROM = 0.3
"""s after a fault's end from which a status may show the rig recovered: the modules' and the
coordinator's timeouts (lost_after 0.1 s, the states' quarantine 0.2 s after a stall) have
acted by then, so that a status that still lists a module about to leave does not count."""


@dataclass
class Scenario:
    """One fault's figures."""

    name: str
    fault: str
    detected_ms: float
    max_displacement_m: float
    max_tension_n: float
    recovered: bool
    standing: str = ""  # not recovered: the coordinator's last status (mode, members, out)


class _Rig:
    """The launched rig and an observer of its wire (``ns``: the victim's agent runs in it)."""

    def __init__(self, rig_file: Path, work: Path, ns: Namespace | None) -> None:
        from co3mandr.bringup.certs import make_certs
        from schemas.rigfile import load_rig

        self.ns = ns
        certs = work / "tls"
        if not (certs / "ca.pem").exists():
            make_certs(load_rig(rig_file), certs)
        self.live = LiveRig(rig_file, work / "logs", tls=certs,
                            isolated=(VICTIM, ns) if ns is not None else None).start()
        self.rig, self.procs, self.bus = self.live.rig, self.live.procs, self.live.open()
        self.observer: RigObserver = self.live.observer

    def position(self) -> np.ndarray:
        pose = self.observer.pose()
        return np.asarray(pose.position) if pose is not None else np.full(3, math.nan)

    def settled(self, members: tuple[str, ...], target: np.ndarray,
                after: float = -math.inf) -> bool:
        """ACTIVE with ``members``, in a status that arrived after ``after`` (monotonic: a
        fault's end, so that no status from before it counts), the payload within 2 cm."""
        seen = self.observer.status[-1] if self.observer.status else None
        if seen is None or seen.mono <= after:
            return False
        s = seen.message
        return (s is not None and s.mode == "ACTIVE" and set(s.members) == set(members)
                and float(np.linalg.norm(self.position() - target)) < 0.02)

    def standing(self) -> str:
        """The coordinator's last status in a line: its mode, members, and who is out why."""
        s = self.observer.latest_status()
        if s is None:
            return "no status"
        return f"{s.mode} with {', '.join(s.members) or 'none'}; out: {'; '.join(s.out) or '-'}"

    def wait(self, predicate: Callable[[], bool], timeout: float) -> bool:
        return self.observer.wait_until(predicate, timeout)

    def first(self, since: float, sign: Callable[[Any], bool], table: Any) -> float:
        """Monotonic time of the first message since ``since`` that shows ``sign``."""
        queues = table.values() if isinstance(table, dict) else [table]
        times = [s.mono for q in queues for s in list(q) if s.mono >= since and sign(s.message)]
        return min(times) if times else math.nan

    def figures(self, since: float, origin: np.ndarray) -> tuple[float, float]:
        poses = self.observer.since(self.observer.poses, since)
        moved = max((float(np.linalg.norm(np.asarray(p.message.position) - origin))
                     for p in poses), default=math.nan)
        tension = max((s.message.tension for q in self.observer.states.values()
                       for s in list(q) if s.mono >= since), default=math.nan)
        return moved, tension

    def close(self) -> list[str]:
        return self.live.stop()


def run_faults(rig_file: str | Path, out: Path, progress: Callable[[float], None] = lambda _: None
               ) -> list[Scenario]:
    """Run every scenario on one launched rig; write the report; the figures."""
    folder = out / "faults"
    folder.mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as stack:
        skipped: list[str] = []
        try:
            ns: Namespace | None = stack.enter_context(namespace())
        except NamespaceError as exc:
            ns = None
            skipped.append(f"network link of {VICTIM} cut: skipped ({exc})")
        return _run(_Rig(Path(rig_file), folder, ns), folder, progress, skipped)


def _run(r: _Rig, folder: Path, progress: Callable[[float], None], skipped: list[str]
         ) -> list[Scenario]:
    rig: Rig = r.rig
    ids = rig.module_ids
    target = np.asarray(rig.control.hold_position)
    results: list[Scenario] = []
    plan: list[tuple[str, str, Callable[[], None], Callable[[Any], bool], Any]] = []

    def freeze(name: str, seconds: float) -> Callable[[], None]:
        def act() -> None:
            process = r.procs.children[name].process
            process.send_signal(signal.SIGSTOP)
            time.sleep(seconds)
            process.send_signal(signal.SIGCONT)
        return act

    def not_active(m: Any) -> bool:
        return m.mode in (ModuleMode.HOLD, ModuleMode.SAFE)

    for seconds in (0.03, 0.3, 3.0):
        plan.append((f"coordinator frozen {seconds * 1000:.0f} ms", "SIGSTOP, then SIGCONT",
                     freeze("coordinator", seconds), not_active, r.observer.states))
    def dropped(s: Any) -> bool:
        return VICTIM not in s.members

    for seconds in (0.03, 0.3, 3.0):
        plan.append((f"agent {VICTIM} frozen {seconds * 1000:.0f} ms", "SIGSTOP, then SIGCONT",
                     freeze(f"agent-{VICTIM}", seconds), dropped, r.observer.status))

    def forge() -> None:
        publisher = r.bus.publisher(keys.module_setpoint(rig.name, VICTIM))
        for seq in range(1, 11):
            publisher.put(TensionSetpoint(id=VICTIM, seq=10**9 + seq, epoch=2**62,
                                          tension=rig.module(VICTIM).t_max))
            time.sleep(0.01)

    baseline = {"rejected": 0}

    def refused(m: Any) -> bool:
        return bool(m.id == VICTIM and (m.rejected or 0) > baseline["rejected"])

    plan.append(("forged setpoint", "epoch 2**62 at Tmax from an outside client", forge,
                 refused, r.observer.states))

    if r.ns is not None:
        ns = r.ns

        def unplug() -> None:
            ns.cut(up=False)
            time.sleep(3.0)
            ns.cut(up=True)

        plan.append((f"network link of {VICTIM} cut 3 s", "its veth link down, then up",
                     unplug, dropped, r.observer.status))

    def kill() -> None:
        r.procs.signal(f"agent-{VICTIM}", signal.SIGKILL)
        r.procs.poll()
        time.sleep(2.0)
        r.procs.start_agent(VICTIM)

    plan.append((f"agent {VICTIM} killed", "SIGKILL, restarted 2 s later", kill, dropped,
                 r.observer.status))

    def cut() -> None:
        r.bus.publisher(keys.sim_fault(rig.name)).put(
            SimFault(module=VICTIM, fault=FaultKind.CUT_CABLE))

    def broken(m: Any) -> bool:
        return bool(m.id == VICTIM and m.mode is ModuleMode.FAULT)

    plan.append((f"cable of {VICTIM} cut", "sim fault cut-cable", cut, broken,
                 r.observer.states))
    try:
        if not r.wait(lambda: r.settled(ids, target), SETTLE):
            raise RuntimeError("the rig did not lift its payload to the hold pose")
        time.sleep(QUIET)
        for k, (name, fault, act, sign, table) in enumerate(plan):
            state = r.observer.latest_state(VICTIM)
            baseline["rejected"] = (state.rejected or 0) if state is not None else 0
            origin = r.position()
            t0 = time.monotonic()
            act()
            ended = time.monotonic()
            # a cut cable's module stays out (its cable is gone)
            members = tuple(m for m in ids if m != VICTIM) if name.startswith("cable") else ids
            recovered = r.wait(lambda m=members, o=origin, e=ended:  # type: ignore[misc]
                               r.settled(m, o, e + RECOVER_FROM), SETTLE)
            time.sleep(max(0.0, ended + AFTER - time.monotonic()))
            detected = r.first(t0, sign, table)
            moved, tension = r.figures(t0, origin)
            results.append(Scenario(name, fault, (detected - t0) * 1000.0, moved, tension,
                                    recovered, "" if recovered else r.standing()))
            progress((k + 1) / len(plan))
            time.sleep(QUIET)  # the next fault starts from a payload at rest
    finally:
        skipped += [f"the rig's stop: {problem}" for problem in r.close()]
    write_report(rig, results, folder, skipped)
    return results


def write_report(rig: Rig, results: list[Scenario], folder: Path,
                 skipped: Sequence[str] = ()) -> None:
    """``report.md`` and ``figures.json``."""
    (folder / "figures.json").write_text(json.dumps({
        "experiment": "faults", "rig": rig.name, "live": True,
        "scenarios": [asdict(s) for s in results], "skipped": list(skipped)}, indent=2) + "\n",
        encoding="utf-8")
    lines = [f"# Fault scenarios (rig {rig.name})", "",
             "On the multi-process rig over zenoh, secured (mutual TLS over QUIC, access "
             "control), one after the other. Detected: the first "
             "sign on the wire (a module in HOLD or SAFE, the module dropped, its refusal "
             "counted, or its FAULT), from the fault's start. Displacement: the sim's true "
             "pose. Recovered: ACTIVE with the expected members, the payload within 2 cm, in a "
             f"status from {RECOVER_FROM:g} s after the fault's end.", "",
             "| scenario | fault | detected (ms) | largest displacement (mm) | largest tension "
             "(N) | recovered |", "|---|---|---|---|---|---|"]
    for s in results:
        lines.append(f"| {s.name} | {s.fault} | "
                     f"{'-' if math.isnan(s.detected_ms) else f'{s.detected_ms:.0f}'} | "
                     f"{s.max_displacement_m * 1000:.1f} | {s.max_tension_n:.0f} | "
                     f"{'yes' if s.recovered else f'NO ({s.standing})'} |")
    lines += [f"| {why} | | | | | |" for why in skipped]
    lines += ["", "A 30 ms freeze of the coordinator is inside the modules' HOLD (3 QP periods "
              "= 6 ms, then HOLD; SAFE only after 100 ms): detected as HOLD. The cut cable's "
              "module stays out (its cable is gone); the three others hold.", ""]
    (folder / "report.md").write_text("\n".join(lines), encoding="utf-8")
