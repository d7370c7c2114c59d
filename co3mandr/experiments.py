"""The paper's four experiments, reproduced in simulation (``co3mandr experiment``).

Each experiment steps the same agent and coordinator code as the processes. By default it runs
in one process on a simulated clock (deterministic, faster than real time: the
:class:`~co3mandr.harness.Harness`); ``live`` runs scaling and amplify through the multi-process
rig over zenoh instead, in real time. Each writes ``report.md``, ``figures.json`` and a PNG
(matplotlib, Agg backend) under ``DIR/<name>/``.

- step (E1): one module, its cable tied to the ground, 30 N then steps of 50-200 N;
- backdrive (E2): constant tensions 0-200 N while the cable is pulled out and in by hand;
- scaling (E3): a 1 m square with the upper two modules, then with all four;
- amplify (E4): a scripted operator walks the payload through +-X and +-Z by a handle.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.core import AgentCore
from co3mandr.harness import Harness, read_frame
from schemas.messages import TensionSetpoint
from schemas.rig import GRAVITY, Rig
from sim.operator import ScriptedOperator, walk
from sim.world import World

NAMES = ("step", "backdrive", "scaling", "amplify")
LIVE = ("scaling", "amplify")
Progress = Callable[[float], None]  # fraction done, 0..1

PAPER: dict[str, dict[str, Any]] = {
    "step": {
        "steps": [{"step_n": n, "rise_s": 0.075, "settle_s": 0.1 if n == 50 else None,
                   "overshoot_pct": 0.0 if n == 50 else None} for n in (50, 100, 150, 200)],
        "note": "rise under 75 ms for every step (an upper bound); the 50 N step settles under "
                "100 ms with virtually no overshoot; larger steps overshoot (not given)",
    },
    "backdrive": {
        "tension_error_rms_n": None, "stiction_band_n": 10.0,
        "note": "the error stays within about +-10 N (the stiction band), does not grow with "
                "the tension, and slopes down against the cable's speed",
    },
    "scaling": {
        "two": {"max_path_error_m": None, "mean_tension_n": None, "max_tension_n": None},
        "four": {"max_path_error_m": None, "mean_tension_n": None, "max_tension_n": None},
        "max_path_error_m": 0.137, "mean_tension_ratio": 0.5, "max_tension_ratio": 0.75,
        "note": "max path error 13.7 cm in a 4 x 2 m workspace; mean tension with four modules "
                "half of that with two; max-tension ratio about 0.75",
    },
    "amplify": {
        "operator_force_max_pct_weight": 39.4, "operator_force_mean_pct_weight": 14.5,
        "operator_force_max_n": 105.2, "operator_force_mean_n": 38.7, "mass_kg": 27.2,
        "note": "27.2 kg payload pulled +-X and +-Z by one operator",
    },
}


@dataclass
class Result:
    """One experiment's figures (``ours``), the paper's, and the series its plot draws."""

    name: str
    rig: str
    live: bool
    ours: dict[str, Any]
    series: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def figures(self) -> dict[str, Any]:
        """The content of ``figures.json``."""
        return {"experiment": self.name, "rig": self.rig, "live": self.live,
                "ours": self.ours, "paper": PAPER[self.name]}


def _nothing(_: float) -> None:
    return None


# --------------------------------------------------------------------------- E1 step


def step_metrics(t: np.ndarray, tension: np.ndarray, start: float, step: float
                 ) -> dict[str, float]:
    """Rise (10-90 %), settling (into +-5 % of the step for good) and overshoot (% of the
    step) of one step response; ``t`` from the step's command."""
    rel = (tension - start) / step
    above10 = np.flatnonzero(rel >= 0.1)
    above90 = np.flatnonzero(rel >= 0.9)
    rise = float(t[above90[0]] - t[above10[0]]) if above90.size and above10.size else math.nan
    outside = np.flatnonzero(np.abs(rel - 1.0) > 0.05)
    settle = float(t[outside[-1] + 1]) if outside.size and outside[-1] + 1 < len(t) else \
        (0.0 if not outside.size else math.nan)
    overshoot = max(float(rel.max() - 1.0), 0.0) * 100.0
    return {"step_n": step, "rise_s": rise, "settle_s": settle, "overshoot_pct": overshoot}


def run_step(rig: Rig, progress: Progress = _nothing, module: str | None = None,
             latency_steps: int = 2) -> Result:
    """E1: one module, its cable tied to the ground, 30 N then each step for 0.8 s."""
    module_id = module or rig.module_ids[0]
    dt = 1.0 / rig.rates.sim
    world = World(rig, seed=1)
    world.place_payload(world.position)  # tied to the ground
    core = AgentCore(rig, rig.module(module_id))
    core.on_coordinator(1, True)
    i = rig.module_ids.index(module_id)
    base = 30.0
    steps = (50.0, 100.0, 150.0, 200.0)
    hold, response = round(0.7 / dt), round(0.8 / dt)
    traces, figures = [], []
    in_flight: list[tuple[float, bool]] = []
    t, seq = 0.0, 0
    for n, step in enumerate(steps):
        tensions = []
        for k in range(hold + response):
            wanted = base if k < hold else base + step
            seq += 1
            core.on_setpoint(TensionSetpoint(id=module_id, seq=seq, epoch=1, tension=wanted,
                                             ttl_ms=6.0), t)
            world.step(dt)
            t += dt
            command, _ = core.step(read_frame(world, module_id), t)
            in_flight.append((command.current, command.brake))
            if len(in_flight) > latency_steps:
                current, brake = in_flight.pop(0)
                world.command(module_id, current, brake)
            if k >= hold:
                tensions.append(float(world.tensions[i]))
        series_t = np.arange(len(tensions)) * dt
        figures.append(step_metrics(series_t, np.asarray(tensions), base, step))
        traces.append({"step_n": step, "t": series_t[:400].tolist(),
                       "tension": tensions[:400]})
        progress((n + 1) / len(steps))
    return Result("step", rig.name, False, {"steps": figures, "module": module_id,
                                            "tension_rate_max": rig.module(module_id)
                                            .tension_rate_max},
                  {"traces": traces},
                  [f"module {module_id}; the rig's motor model and tension-rate limit "
                   f"({rig.module(module_id).tension_rate_max:g} N/s); {latency_steps} ms from "
                   "a frame to its command"])


# --------------------------------------------------------------------------- E2 backdrive


def run_backdrive(rig: Rig, progress: Progress = _nothing, module: str | None = None,
                  stroke: float = 0.15, period: float = 4.0, cycles: int = 2) -> Result:
    """E2: each constant tension (0-200 N) while a hand pulls the cable out and in by
    ``stroke`` m (a sine of ``period`` s, ``cycles`` times): the error against the speed."""
    module_id = module or rig.module_ids[0]
    spec = rig.module(module_id)
    free = dataclasses.replace(rig, modules=tuple(
        dataclasses.replace(m, t_min=0.0) if m.id == module_id else m for m in rig.modules))
    dt = 1.0 / rig.rates.sim
    i = rig.module_ids.index(module_id)
    rms, errors, speeds, commanded = {}, [], [], []
    levels = (0.0, 50.0, 100.0, 150.0, 200.0)
    for n, wanted in enumerate(levels):
        world = World(free, seed=2)
        home = world.position.copy()
        toward = world._geometry()[0][i]  # the cable's direction from the payload
        core = AgentCore(free, free.module(module_id))
        core.on_coordinator(1, True)
        t, errs = 0.0, []
        settle = 1.0
        total = settle + period * cycles
        for seq in range(1, round(total / dt) + 1):
            phase = max(t - settle, 0.0) * 2.0 * math.pi / period
            offset = stroke * math.sin(phase) if t > settle else 0.0
            rate = stroke * 2.0 * math.pi / period * math.cos(phase) if t > settle else 0.0
            world.place_payload(home + toward * offset, toward * rate)
            core.on_setpoint(TensionSetpoint(id=module_id, seq=seq, epoch=1, tension=wanted,
                                             ttl_ms=6.0), t)
            world.step(dt)
            t += dt
            command, _ = core.step(read_frame(world, module_id), t)
            world.command(module_id, command.current, command.brake)
            if t > settle + 0.25:
                error = float(world.tensions[i]) - wanted
                errs.append(error)
                errors.append(error)
                speeds.append(float(world.speed[i]))
                commanded.append(wanted)
        rms[f"{wanted:g}"] = float(np.sqrt(np.mean(np.square(errs))))
        progress((n + 1) / len(levels))
    band = float(np.percentile(np.abs(errors), 95))
    keep = slice(None, None, 10)
    return Result("backdrive", rig.name, False, {
        "tension_error_rms_n": rms, "stiction_band_n": band, "module": module_id,
        "stroke_m": stroke, "peak_speed_m_s": stroke * 2.0 * math.pi / period,
    }, {"speed": speeds[keep], "error": errors[keep], "commanded": commanded[keep]},
        [f"module {module_id}, its tension floor lowered to 0 N for the 0 N level; the hand "
         f"moves the attachment {stroke * 100:.0f} cm along the cable and back "
         f"({period:g} s period); stiction band = the 95th percentile of abs(error) "
         f"(Coulomb friction of the rig file: {spec.drive.friction_coulomb:g} N)"])


# --------------------------------------------------------------------------- E3 scaling


def square_error(points: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Each point's distance to the closed polyline through ``corners``."""
    best = np.full(len(points), np.inf)
    for a, b in zip(corners, np.roll(corners, -1, axis=0), strict=True):
        ab = b - a
        s = np.clip(((points - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(points - (a + s[:, None] * ab), axis=1))
    return best


def square_corners(center: np.ndarray, size: float, axes: tuple[int, int]) -> np.ndarray:
    """The corners of the path command's square, in its order."""
    out = []
    for da, db in ((-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)):
        c = center.copy()
        c[axes[0]] += da * size
        c[axes[1]] += db * size
        out.append(c)
    return np.array(out)


def path_figures(positions: np.ndarray, tensions: np.ndarray, corners: np.ndarray,
                 near: float = 0.02) -> dict[str, float]:
    """E3's figures over the square (from when the payload first comes within ``near`` of
    the first corner): the largest distance to it, the mean and the largest tension."""
    reached = np.flatnonzero(np.linalg.norm(positions - corners[0], axis=1) < near)
    start = int(reached[0]) if reached.size else 0
    on = positions[start:]
    return {"max_path_error_m": float(square_error(on, corners).max()),
            "mean_tension_n": float(tensions[start:].mean()),
            "max_tension_n": float(tensions[start:].max()), "samples": float(len(on))}


def _subset(rig: Rig, modules: Sequence[str]) -> Rig:
    return dataclasses.replace(rig, modules=tuple(rig.module(m) for m in modules))


def _upper_two(rig: Rig) -> tuple[str, ...]:
    """The two modules with the highest anchors, one per side (the paper's upper two)."""
    left = [m for m in rig.modules if m.anchor[0] < 0.0]
    right = [m for m in rig.modules if m.anchor[0] > 0.0]
    if not left or not right:
        raise ValueError(f"rig {rig.name} has no modules on both sides of x = 0")
    return (max(left, key=lambda m: m.anchor[2]).id, max(right, key=lambda m: m.anchor[2]).id)


def _square_fast(rig: Rig, size: float, speed: float, progress: Progress
                 ) -> tuple[dict[str, float], np.ndarray, np.ndarray]:
    h = Harness(rig, latency_steps=2)
    for k in range(8):
        h.run(1.0)
        progress(0.15 * (k + 1) / 8)
    if not h.coordinator.arrived(h.t):
        raise RuntimeError(f"{rig.name}: the payload did not reach its hold pose")
    reply = h.command("path", square=size, speed=speed)
    if not reply.ok:
        raise RuntimeError(f"{rig.name}: {reply.message}")
    center = h.coordinator.current_reference().position.copy()
    duration = float(reply.data["duration_s"])
    positions, tensions = [], []
    steps = round((duration + 1.0) / 0.01)
    for k in range(steps):
        h.run(0.01)
        positions.append(h.world.position.copy())
        tensions.append(h.world.tensions.copy())
        if k % 100 == 0:
            progress(0.15 + 0.85 * k / steps)
    corners = square_corners(center, size, (0, 2))
    p = np.array(positions)
    return path_figures(p, np.array(tensions), corners), p, corners


def run_scaling(rig: Rig, progress: Progress = _nothing, size: float = 1.0,
                speed: float | None = None, live: bool = False, work: Path | None = None
                ) -> Result:
    """E3: the same square with the upper two modules, then with all of them."""
    speed = speed or rig.control.max_speed
    two = _upper_two(rig)
    runs: dict[str, Any] = {}
    paths: dict[str, Any] = {}
    for k, (label, modules) in enumerate((("two", two), ("four", rig.module_ids))):
        def part(f: float, k: int = k) -> None:
            progress((k + f) / 2)
        if live:
            figures, p, corners = _square_live(rig, modules, size, speed, part, work)
        else:
            figures, p, corners = _square_fast(_subset(rig, modules), size, speed, part)
        runs[label] = figures
        paths[label] = {"x": p[::20, 0].tolist(), "z": p[::20, 2].tolist()}
        closed = np.vstack([corners, corners[:1]])
        paths["square"] = {"x": closed[:, 0].tolist(), "z": closed[:, 2].tolist()}
    ours = {"two": runs["two"], "four": runs["four"],
            "max_path_error_m": max(runs["two"]["max_path_error_m"],
                                    runs["four"]["max_path_error_m"]),
            "mean_tension_ratio": runs["four"]["mean_tension_n"] / runs["two"]["mean_tension_n"],
            "max_tension_ratio": runs["four"]["max_tension_n"] / runs["two"]["max_tension_n"],
            "size_m": size, "speed_m_s": speed, "modules_two": list(two)}
    return Result("scaling", rig.name, live, ours, paths,
                  [f"a {size:g} m square centred on the hold pose at {speed:g} m/s; the two-module "
                   f"rig has only {', '.join(two)} (the others' cables detached); tensions are "
                   "the simulated cables' true ones, over the square only"])


# --------------------------------------------------------------------------- E4 amplify


def operator_figures(forces: np.ndarray, weight: float) -> dict[str, float]:
    """E4's figures: the operator's largest and mean force, in N and % of the weight."""
    return {"operator_force_max_n": float(forces.max()),
            "operator_force_mean_n": float(forces.mean()),
            "operator_force_max_pct_weight": float(forces.max() / weight * 100.0),
            "operator_force_mean_pct_weight": float(forces.mean() / weight * 100.0)}


def run_amplify(rig: Rig, progress: Progress = _nothing, distance: float = 0.5,
                height: float = 0.3, seconds: float = 3.0, live: bool = False,
                work: Path | None = None, bus_latency_steps: int = 0) -> Result:
    """E4: force amplification on; the operator's hand walks +-X and +-Z; the load cell in
    its handle measures what the operator pushes with."""
    moves = walk(distance, height, seconds)
    if live:
        t, forces, positions, moving = _amplify_live(rig, moves, progress, work)
    else:
        h = Harness(rig, latency_steps=2, bus_latency_steps=bus_latency_steps)
        for k in range(8):
            h.run(1.0)
            progress(0.15 * (k + 1) / 8)
        reply = h.command("amplify")
        if not reply.ok:
            raise RuntimeError(reply.message)
        operator = ScriptedOperator(h.world.position, moves, h.t + 0.5)
        record: list[tuple[float, float, np.ndarray, bool]] = []

        def push(hh: Harness) -> None:
            force = operator.force(hh.t, hh.world.position, hh.world.velocity)
            hh.world.set_external_wrench(np.concatenate([force, np.zeros(3)]))
            record.append((hh.t, float(np.linalg.norm(force)), hh.world.position.copy(),
                           bool(np.linalg.norm(operator.hand(hh.t)[1]) > 1e-6)))

        h.before_step.append(push)
        total = operator.end - h.t + 1.0
        for k in range(round(total / 0.1)):
            h.run(0.1)
            progress(0.15 + 0.85 * k * 0.1 / total)
        t = np.array([r[0] for r in record])
        forces = np.array([r[1] for r in record])
        positions = np.array([r[2] for r in record])
        moving = np.array([r[3] for r in record])
    weight = rig.payload.mass * GRAVITY
    ours = operator_figures(forces[moving], weight)
    ours.update({"mass_kg": rig.payload.mass, "virtual_mass_kg": rig.amplify.mass,
                 "damping_ns_m": rig.amplify.damping,
                 "x_range_m": float(np.ptp(positions[:, 0])),
                 "z_range_m": float(np.ptp(positions[:, 2]))})
    keep = slice(None, None, 20)
    return Result("amplify", rig.name, live, ours, {
        "t": (t - t[0])[keep].tolist(), "force": forces[keep].tolist(),
        "x": positions[keep, 0].tolist(), "z": positions[keep, 2].tolist()},
        [f"the hand walks {distance:g} m along +-X and {height:g} m along +-Z, {seconds:g} s per "
         "move, through a 400 N/m arm; figures over the moves (not the pauses); admittance "
         f"{rig.amplify.mass:g} kg, {rig.amplify.damping:g} N s/m"])


# --------------------------------------------------------------------------- live runs


def _live_rig_file(rig: Rig, modules: Sequence[str], work: Path) -> Path:
    """The rig file with only ``modules`` (the others' cables detached), for the processes."""
    import tomllib

    data = tomllib.loads(Path(rig.source).read_text(encoding="utf-8"))
    data["modules"] = [m for m in data["modules"] if m["id"] in modules]
    path = work / f"{rig.name}-{len(modules)}.toml"
    path.write_text(dump_toml(data), encoding="utf-8")
    return path


def start_live_rig(rig_file: Path, work: Path, isolated: tuple[str, Any] | None = None,
                   tls: Path | None = None) -> Any:
    """The rig's processes, and a client on the session they connect to (the hub, as the
    launcher's). ``isolated``: (module, :class:`co3mandr.netns.Namespace`): that module's
    agent runs in the namespace, reaching the hub over its ``net`` link and the sim over its
    ``bus`` link (the rig's ``procs.agent_options[module]`` restart it there). ``tls``: a
    secured rig over QUIC with these certificates (the hub as ``router``)."""
    from co3mandr.client import RigClient
    from co3mandr.launch import RigProcesses, free_port
    from runtime.bridge import open_bridge
    from runtime.security import Security
    from runtime.session import endpoint
    from schemas.rig import load_rig

    rig = load_rig(rig_file)
    port = free_port()
    procs = RigProcesses(rig_file, port, work / "logs",
                         link_host=isolated[1].bus[0] if isolated else "127.0.0.1", tls=tls)
    listen = [procs.hub]
    if isolated is not None:
        module_id, ns = isolated
        listen.append(endpoint(free_port(), ns.net[0], protocol=procs.protocol_zenoh))
        procs.agent_options[module_id] = {"netns": ns.name, "host": ns.net[1],
                                          "hub": listen[-1]}
    security = Security(tls, "router", rig) if tls is not None else None
    client = RigClient(rig.name, [], open_bridge(listen, [], security=security))
    procs.start_sim()
    for module_id in rig.module_ids:
        procs.start_agent(module_id)
    procs.start_coordinator()
    return rig, procs, client


def _wait_lifted(client: Any, modules: Sequence[str], timeout: float = 40.0) -> None:
    """Until the payload is at the hold pose with every one of ``modules`` a member (a module
    joining late, under load, would change the tensions in the middle of a run)."""
    for _ in range(int(timeout / 0.2)):
        s = client.observer.latest_status()
        if (s is not None and s.arrived and s.source == "goto"
                and set(modules) <= set(s.members)):
            return
        time.sleep(0.2)
    raise RuntimeError(f"the live rig did not lift its payload to the hold pose with all of "
                       f"{', '.join(modules)}")


def _square_live(rig: Rig, modules: Sequence[str], size: float, speed: float,
                 progress: Progress, work: Path | None
                 ) -> tuple[dict[str, float], np.ndarray, np.ndarray]:
    from co3mandr.observe import RigObserver

    assert work is not None
    work.mkdir(parents=True, exist_ok=True)
    live_rig, procs, client = start_live_rig(_live_rig_file(rig, modules, work), work)
    try:
        observer = RigObserver(client.bridge, live_rig.name, setpoints=False, states=False)
        _wait_lifted(client, modules)
        progress(0.15)
        center = np.asarray(client.observer.latest_status().target)
        reply = client.command("path", {"square": size, "speed": speed})
        if not reply.ok:
            raise RuntimeError(reply.message)
        t0 = time.monotonic()
        outcome = client.follow(int(reply.data["motion"]), float(reply.data["duration_s"]))
        if not outcome.ok:
            raise RuntimeError(f"the live square failed: {outcome.message}")
        poses = observer.since(observer.poses, t0)
        p = np.array([s.message.position for s in poses])  # type: ignore[attr-defined]
        tensions = np.array([s.message.tensions for s in poses])  # type: ignore[attr-defined]
        progress(1.0)
    finally:
        client.close()
        procs.stop_all()
    corners = square_corners(center, size, (0, 2))
    return path_figures(p, tensions, corners), p, corners


def _amplify_live(rig: Rig, moves: Sequence[Any], progress: Progress, work: Path | None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The operator as an outside actor: it reads the true pose (200 Hz) and pushes through
    the sim's disturbance key, as a person's hand would."""
    from co3mandr.observe import RigObserver
    from schemas import keys
    from schemas.messages import SimDisturbance

    assert work is not None
    work.mkdir(parents=True, exist_ok=True)
    live_rig, procs, client = start_live_rig(Path(rig.source), work)
    try:
        observer = RigObserver(client.bridge, live_rig.name, setpoints=False, states=False,
                               history=100)
        _wait_lifted(client, live_rig.module_ids)
        progress(0.15)
        reply = client.command("amplify")
        if not reply.ok:
            raise RuntimeError(reply.message)
        push = client.bridge.publisher(keys.sim_disturbance(live_rig.name))
        pose = observer.pose()
        assert pose is not None
        t0 = time.monotonic()
        operator = ScriptedOperator(pose.position, moves, t0 + 0.5)
        record = []
        total = operator.end - t0 + 1.0
        for _ in range(int(total / 0.005) * 4 + 10):  # bounded; the clock ends it
            now = time.monotonic()
            if now - t0 > total:
                break
            pose = observer.pose()
            assert pose is not None
            force = operator.force(now, np.asarray(pose.position), np.asarray(pose.velocity))
            push.put(SimDisturbance(wrench=(*force.tolist(), 0.0, 0.0, 0.0)))
            record.append((now, float(np.linalg.norm(force)), np.asarray(pose.position),
                           bool(np.linalg.norm(operator.hand(now)[1]) > 1e-6)))
            progress(0.15 + 0.85 * (now - t0) / total)
            time.sleep(0.005)
        push.put(SimDisturbance(wrench=(0.0,) * 6))
        client.command("stop")
    finally:
        client.close()
        procs.stop_all()
    return (np.array([r[0] for r in record]), np.array([r[1] for r in record]),
            np.array([r[2] for r in record]), np.array([r[3] for r in record]))


def dump_toml(data: dict[str, Any]) -> str:
    """TOML text of a rig file's data (tables, arrays of tables, numbers, strings, lists)."""
    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int | float):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        raise TypeError(f"cannot write {type(v).__name__} to TOML")

    lines = [f"{k} = {value(v)}" for k, v in data.items()
             if not isinstance(v, dict) and not (isinstance(v, list) and v
                                                 and isinstance(v[0], dict))]
    for k, v in data.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + [f"{kk} = {value(vv)}" for kk, vv in v.items()]
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                lines += ["", f"[[{k}]]"] + [f"{kk} = {value(vv)}" for kk, vv in item.items()]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- reports


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.4g}"
    return str(value)


def _rows(result: Result) -> list[tuple[str, Any, Any]]:
    """(figure, ours, paper) rows of the report's table."""
    o, p = result.ours, PAPER[result.name]
    if result.name == "step":
        rows = []
        for mine, theirs in zip(o["steps"], p["steps"], strict=True):
            n = int(mine["step_n"])
            rows += [(f"{n} N step: rise 10-90 % (s)", mine["rise_s"], f"< {theirs['rise_s']}"),
                     (f"{n} N step: settling +-5 % (s)", mine["settle_s"],
                      f"< {theirs['settle_s']}" if theirs["settle_s"] else None),
                     (f"{n} N step: overshoot (%)", mine["overshoot_pct"],
                      "virtually none" if theirs["overshoot_pct"] == 0.0 else "overshoots")]
        return rows
    if result.name == "backdrive":
        return [(f"error RMS at {k} N (N)", v, "within +-10") for k, v in
                o["tension_error_rms_n"].items()] + [
            ("stiction band, 95 % of abs(error) (N)", o["stiction_band_n"], p["stiction_band_n"])]
    if result.name == "scaling":
        return [("max path error, two modules (m)", o["two"]["max_path_error_m"], None),
                ("max path error, four modules (m)", o["four"]["max_path_error_m"], None),
                ("max path error (m)", o["max_path_error_m"], p["max_path_error_m"]),
                ("mean tension, two (N)", o["two"]["mean_tension_n"], None),
                ("mean tension, four (N)", o["four"]["mean_tension_n"], None),
                ("mean tension ratio four/two", o["mean_tension_ratio"], p["mean_tension_ratio"]),
                ("max tension ratio four/two", o["max_tension_ratio"], p["max_tension_ratio"])]
    return [("operator force max (% weight)", o["operator_force_max_pct_weight"],
             p["operator_force_max_pct_weight"]),
            ("operator force mean (% weight)", o["operator_force_mean_pct_weight"],
             p["operator_force_mean_pct_weight"]),
            ("operator force max (N)", o["operator_force_max_n"], p["operator_force_max_n"]),
            ("operator force mean (N)", o["operator_force_mean_n"], p["operator_force_mean_n"]),
            ("payload (kg)", o["mass_kg"], p["mass_kg"])]


TITLES = {"step": "E1 step response", "backdrive": "E2 backdrivability",
          "scaling": "E3 scaling: two modules, then four", "amplify": "E4 force amplification"}


def report_markdown(result: Result) -> str:
    """``report.md``: what ran, our figures beside the paper's, the plot."""
    mode = ("live: the multi-process rig over zenoh, in real time" if result.live else
            "fast: agents, coordinator and world stepped in one process on a simulated clock")
    lines = [f"# {TITLES[result.name]} (rig {result.rig})", "", f"Mode: {mode}.", "",
             "| figure | ours | paper |", "|---|---|---|"]
    lines += [f"| {name} | {_fmt(ours)} | {_fmt(paper)} |" for name, ours, paper in
              _rows(result)]
    lines += ["", f"Paper: {PAPER[result.name]['note']}.", ""]
    lines += [f"- {note}" for note in result.notes]
    lines += ["", f"![{result.name}]({result.name}.png)", ""]
    return "\n".join(lines)


def plot(result: Result, path: Path) -> None:
    """The experiment's figure: ours on the left, the paper's figures beside it."""
    from co3mandr.plotting import pyplot, save

    fig, (ax, side) = pyplot().subplots(1, 2, figsize=(12, 4.5),
                                        gridspec_kw={"width_ratios": [2, 1]})
    s, o, p = result.series, result.ours, PAPER[result.name]
    if result.name == "step":
        for trace in s["traces"]:
            ax.plot(np.asarray(trace["t"]) * 1000, trace["tension"],
                    label=f"30 -> {30 + trace['step_n']:g} N")
        ax.axvline(75, color="k", ls="--", lw=0.8, label="paper: rise < 75 ms")
        ax.set(xlabel="time from the step (ms)", ylabel="cable tension (N)")
        steps = [st["step_n"] for st in o["steps"]]
        side.bar(np.arange(len(steps)) - 0.2, [st["rise_s"] * 1000 for st in o["steps"]], 0.4,
                 label="ours: rise")
        side.bar(np.arange(len(steps)) + 0.2, [75] * len(steps), 0.4, color="0.7",
                 label="paper: bound")
        side.set(xticks=range(len(steps)), xticklabels=[f"{n:g} N" for n in steps],
                 ylabel="rise time (ms)")
    elif result.name == "backdrive":
        sc = ax.scatter(s["speed"], s["error"], c=s["commanded"], s=3, cmap="viridis")
        fig.colorbar(sc, ax=ax, label="commanded tension (N)")
        for y in (-10, 10):
            ax.axhline(y, color="k", ls="--", lw=0.8,
                       label="paper: +-10 N stiction band" if y > 0 else None)
        ax.set(xlabel="cable speed (m/s, + paying out)", ylabel="tension error (N)")
        levels = list(o["tension_error_rms_n"])
        side.bar(range(len(levels)), list(o["tension_error_rms_n"].values()),
                 label="ours: RMS error")
        side.axhline(10, color="0.5", ls="--", label="paper: +-10 N band")
        side.set(xticks=range(len(levels)), xticklabels=[f"{lv} N" for lv in levels],
                 ylabel="error (N)")
    elif result.name == "scaling":
        ax.plot(s["square"]["x"], s["square"]["z"], "k--", lw=1, label="commanded square")
        ax.plot(s["two"]["x"], s["two"]["z"], label="two modules")
        ax.plot(s["four"]["x"], s["four"]["z"], label="four modules")
        ax.set(xlabel="x (m)", ylabel="z (m)", aspect="equal")
        names = ["max error (m x 10)", "mean ratio", "max ratio"]
        mine = [o["max_path_error_m"] * 10, o["mean_tension_ratio"], o["max_tension_ratio"]]
        theirs = [p["max_path_error_m"] * 10, p["mean_tension_ratio"], p["max_tension_ratio"]]
        side.bar(np.arange(3) - 0.2, mine, 0.4, label="ours")
        side.bar(np.arange(3) + 0.2, theirs, 0.4, color="0.7", label="paper")
        side.set(xticks=range(3), xticklabels=names)
    else:
        weight = o["mass_kg"] * GRAVITY
        ax.plot(s["t"], np.asarray(s["force"]) / weight * 100, label="operator force")
        ax.axhline(p["operator_force_max_pct_weight"], color="k", ls="--", lw=0.8,
                   label="paper: max 39.4 %")
        ax.axhline(p["operator_force_mean_pct_weight"], color="0.5", ls=":", lw=0.8,
                   label="paper: mean 14.5 %")
        ax.set(xlabel="time (s)", ylabel="operator force (% of the weight)")
        names = ["max %", "mean %"]
        side.bar(np.arange(2) - 0.2, [o["operator_force_max_pct_weight"],
                                      o["operator_force_mean_pct_weight"]], 0.4, label="ours")
        side.bar(np.arange(2) + 0.2, [p["operator_force_max_pct_weight"],
                                      p["operator_force_mean_pct_weight"]], 0.4, color="0.7",
                 label="paper")
        side.set(xticks=range(2), xticklabels=names)
    ax.set_title(f"{TITLES[result.name]}: ours ({'live' if result.live else 'fast'})")
    side.set_title("ours beside the paper's figures")
    ax.legend(fontsize=8)
    side.legend(fontsize=8)
    save(fig, path)


def write(result: Result, out: Path) -> Path:
    """Write ``report.md``, ``figures.json`` and ``<name>.png`` under ``out/<name>/``."""
    folder = out / result.name
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "figures.json").write_text(json.dumps(result.figures(), indent=2) + "\n",
                                         encoding="utf-8")
    (folder / "report.md").write_text(report_markdown(result), encoding="utf-8")
    plot(result, folder / f"{result.name}.png")
    return folder


def run(name: str, rig: Rig, out: Path, live: bool = False,
        progress: Progress = _nothing) -> Result:
    """Run one experiment (``live`` only for scaling and amplify) and write its outputs."""
    work = out / name / "live"
    if name == "step":
        result = run_step(rig, progress)
    elif name == "backdrive":
        result = run_backdrive(rig, progress)
    elif name == "scaling":
        result = run_scaling(rig, progress, live=live, work=work)
    elif name == "amplify":
        result = run_amplify(rig, progress, live=live, work=work)
    else:
        raise ValueError(f"unknown experiment {name!r}; use {', '.join(NAMES)} or all")
    write(result, out)
    return result
