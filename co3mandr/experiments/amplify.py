"""E4, force amplification: a scripted operator walks the payload through +-X and +-Z by a
handle while the rig carries its weight."""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from co3mandr.bench.harness import Harness
from co3mandr.experiments.base import SLOWEST, Experiment, Progress, Result, Row, nothing
from schemas.rig import GRAVITY, Rig
from sim.operator import ScriptedOperator, walk

Record = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # t, force, position, moving


def operator_figures(forces: np.ndarray, weight: float) -> dict[str, float]:
    """E4's figures: the operator's largest and mean force, in N and % of the weight."""
    return {"operator_force_max_n": float(forces.max()),
            "operator_force_mean_n": float(forces.mean()),
            "operator_force_max_pct_weight": float(forces.max() / weight * 100.0),
            "operator_force_mean_pct_weight": float(forces.mean() / weight * 100.0)}


def _columns(record: list[tuple[float, float, np.ndarray, bool]]) -> Record:
    return (np.array([r[0] for r in record]), np.array([r[1] for r in record]),
            np.array([r[2] for r in record]), np.array([r[3] for r in record]))


def _amplify_fast(rig: Rig, moves: Sequence[Any], progress: Progress,
                  bus_latency_steps: int) -> Record:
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
    return _columns(record)




def _amplify_live(rig: Rig, moves: Sequence[Any], progress: Progress, work: Path) -> Record:
    """The operator as an outside actor on the sim's clock: it reads the true pose (200 Hz of
    simulated time, stamped with it) and pushes through the sim's disturbance key, as a
    person's hand would, its script timed by the pose's simulated time."""
    from co3mandr.rig.launch import LiveRig
    from schemas import keys
    from schemas.link import SimDisturbance

    work.mkdir(parents=True, exist_ok=True)
    record: list[tuple[float, float, np.ndarray, bool]] = []
    with LiveRig(Path(rig.source), work / "logs", clock="sim",
                 observe={"setpoints": False, "states": False, "history": 100}) as live:
        live.wait_lifted(timeout=40.0 / SLOWEST)
        progress(0.15)
        client, observer = live.client(), live.observer
        client.send("amplify")
        push = client.bridge.publisher(keys.sim_disturbance(live.rig.name))
        pose = observer.pose()
        assert pose is not None
        t0 = pose.t
        operator = ScriptedOperator(pose.position, moves, t0 + 0.5)
        total = operator.end - t0 + 1.0
        deadline = time.monotonic() + total / SLOWEST
        for _ in range(int(total / SLOWEST / 0.005) + 10):  # bounded; the sim's clock ends it
            pose = observer.pose()
            assert pose is not None
            now = pose.t
            if now - t0 > total or time.monotonic() > deadline:
                break
            force = operator.force(now, np.asarray(pose.position), np.asarray(pose.velocity))
            push.put(SimDisturbance(wrench=(*force.tolist(), 0.0, 0.0, 0.0)))
            record.append((now, float(np.linalg.norm(force)), np.asarray(pose.position),
                           bool(np.linalg.norm(operator.hand(now)[1]) > 1e-6)))
            progress(0.15 + 0.85 * (now - t0) / total)
            time.sleep(0.005)
        push.put(SimDisturbance(wrench=(0.0,) * 6))
        client.command("stop")
        if now - t0 <= total:
            raise RuntimeError(f"the live rig ran slower than {SLOWEST:g} of real time: "
                               f"{now - t0:.1f} of {total:.1f} s simulated")
    return _columns(record)


def run_amplify(rig: Rig, progress: Progress = nothing, distance: float = 0.5,
                height: float = 0.3, seconds: float = 3.0, live: bool = False,
                work: Path | None = None, bus_latency_steps: int = 0) -> Result:
    """E4: force amplification on; the operator's hand walks +-X and +-Z; the load cell in
    its handle measures what the operator pushes with."""
    moves = walk(distance, height, seconds)
    if live:
        if work is None:
            raise ValueError("a live run needs a folder for its files (work)")
        t, forces, positions, moving = _amplify_live(rig, moves, progress, work)
    else:
        t, forces, positions, moving = _amplify_fast(rig, moves, progress, bus_latency_steps)
    ours = operator_figures(forces[moving], rig.payload.mass * GRAVITY)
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


class Amplify(Experiment):
    """E4 (:func:`run_amplify`)."""

    name = "amplify"
    title = "E4 force amplification"
    note = "27.2 kg payload pulled +-X and +-Z by one operator"
    paper: ClassVar[dict[str, Any]] = {
        "operator_force_max_pct_weight": 39.4, "operator_force_mean_pct_weight": 14.5,
        "operator_force_max_n": 105.2, "operator_force_mean_n": 38.7, "mass_kg": 27.2,
        "note": note,
    }
    live = True

    def run(self, rig: Rig, progress: Progress = nothing, live: bool = False,
            work: Path | None = None) -> Result:
        return run_amplify(rig, progress, live=live, work=work)

    def rows(self, result: Result) -> list[Row]:
        o, p = result.ours, self.paper
        return [(f"operator force {what} (% weight)", o[f"operator_force_{what}_pct_weight"],
                 p[f"operator_force_{what}_pct_weight"]) for what in ("max", "mean")] + [
            (f"operator force {what} (N)", o[f"operator_force_{what}_n"],
             p[f"operator_force_{what}_n"]) for what in ("max", "mean")] + [
            ("payload (kg)", o["mass_kg"], p["mass_kg"])]

    def draw(self, result: Result, ax: Any, side: Any) -> None:
        s, o, p = result.series, result.ours, self.paper
        weight = o["mass_kg"] * GRAVITY
        ax.plot(s["t"], np.asarray(s["force"]) / weight * 100, label="operator force")
        ax.axhline(p["operator_force_max_pct_weight"], color="k", ls="--", lw=0.8,
                   label="paper: max 39.4 %")
        ax.axhline(p["operator_force_mean_pct_weight"], color="0.5", ls=":", lw=0.8,
                   label="paper: mean 14.5 %")
        ax.set(xlabel="time (s)", ylabel="operator force (% of the weight)")
        mine = [o["operator_force_max_pct_weight"], o["operator_force_mean_pct_weight"]]
        theirs = [p["operator_force_max_pct_weight"], p["operator_force_mean_pct_weight"]]
        side.bar(np.arange(2) - 0.2, mine, 0.4, label="ours")
        side.bar(np.arange(2) + 0.2, theirs, 0.4, color="0.7", label="paper")
        side.set(xticks=range(2), xticklabels=["max %", "mean %"])
