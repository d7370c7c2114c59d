"""E3, scaling: the same 1 m square with the upper two modules, then with all four."""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from co3mandr.bench.harness import Harness
from co3mandr.experiments.base import Experiment, Progress, Result, Row, nothing
from co3mandr.experiments.live import subset, subset_file
from schemas.rig import Rig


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


def upper_two(rig: Rig) -> tuple[str, ...]:
    """The two modules with the highest anchors, one per side (the paper's upper two)."""
    left = [m for m in rig.modules if m.anchor[0] < 0.0]
    right = [m for m in rig.modules if m.anchor[0] > 0.0]
    if not left or not right:
        raise ValueError(f"rig {rig.name} has no modules on both sides of x = 0")
    return (max(left, key=lambda m: m.anchor[2]).id, max(right, key=lambda m: m.anchor[2]).id)


Square = tuple[dict[str, float], np.ndarray, np.ndarray]  # figures, path, corners


def _square_fast(rig: Rig, size: float, speed: float, progress: Progress) -> Square:
    h = Harness(rig, latency_steps=2)
    for k in range(8):
        h.run(1.0)
        progress(0.15 * (k + 1) / 8)
    if not h.coordinator.arrived(h.t):
        raise RuntimeError(f"{rig.name}: the payload did not reach its hold pose")
    reply = h.command("path", square=size, speed=speed)
    if not reply.ok:
        raise RuntimeError(f"{rig.name}: {reply.message}")
    center = h.coordinator.director.current_reference().position.copy()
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


def _square_live(rig: Rig, modules: Sequence[str], size: float, speed: float,
                 progress: Progress, work: Path) -> Square:
    from co3mandr.rig.launch import LiveRig

    work.mkdir(parents=True, exist_ok=True)
    with LiveRig(subset_file(rig, modules, work), work / "logs", clock="sim",
                 observe={"setpoints": False, "states": False}) as live:
        live.wait_lifted(timeout=120.0)
        progress(0.15)
        client = live.client()
        observer = live.observer
        status = observer.latest_status()
        assert status is not None
        center = np.asarray(status.target)
        reply = client.send("path", {"square": size, "speed": speed})
        t0 = time.monotonic()
        outcome = client.follow_reply(reply)
        if not outcome.ok:
            raise RuntimeError(f"the live square failed: {outcome.message}")
        poses = observer.since(observer.poses, t0)
        p = np.array([s.message.position for s in poses])
        tensions = np.array([s.message.tensions for s in poses])
        progress(1.0)
    corners = square_corners(center, size, (0, 2))
    return path_figures(p, tensions, corners), p, corners


def run_scaling(rig: Rig, progress: Progress = nothing, size: float = 1.0,
                speed: float | None = None, live: bool = False, work: Path | None = None
                ) -> Result:
    """E3: the same square with the upper two modules, then with all of them."""
    speed = speed or rig.control.max_speed
    two = upper_two(rig)
    runs: dict[str, Any] = {}
    paths: dict[str, Any] = {}
    for k, (label, modules) in enumerate((("two", two), ("four", rig.module_ids))):
        def part(f: float, k: int = k) -> None:
            progress((k + f) / 2)
        if live:
            if work is None:
                raise ValueError("a live run needs a folder for its files (work)")
            figures, p, corners = _square_live(rig, modules, size, speed, part, work)
        else:
            figures, p, corners = _square_fast(subset(rig, modules), size, speed, part)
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


class Scaling(Experiment):
    """E3 (:func:`run_scaling`)."""

    name = "scaling"
    title = "E3 scaling: two modules, then four"
    note = ("max path error 13.7 cm in a 4 x 2 m workspace; mean tension with four modules "
            "half of that with two; max-tension ratio about 0.75")
    paper: ClassVar[dict[str, Any]] = {
        "two": {"max_path_error_m": None, "mean_tension_n": None, "max_tension_n": None},
        "four": {"max_path_error_m": None, "mean_tension_n": None, "max_tension_n": None},
        "max_path_error_m": 0.137, "mean_tension_ratio": 0.5, "max_tension_ratio": 0.75,
        "note": note,
    }
    live = True

    def run(self, rig: Rig, progress: Progress = nothing, live: bool = False,
            work: Path | None = None) -> Result:
        return run_scaling(rig, progress, live=live, work=work)

    def rows(self, result: Result) -> list[Row]:
        o, p = result.ours, self.paper
        return [("max path error, two modules (m)", o["two"]["max_path_error_m"], None),
                ("max path error, four modules (m)", o["four"]["max_path_error_m"], None),
                ("max path error (m)", o["max_path_error_m"], p["max_path_error_m"]),
                ("mean tension, two (N)", o["two"]["mean_tension_n"], None),
                ("mean tension, four (N)", o["four"]["mean_tension_n"], None),
                ("mean tension ratio four/two", o["mean_tension_ratio"], p["mean_tension_ratio"]),
                ("max tension ratio four/two", o["max_tension_ratio"], p["max_tension_ratio"])]

    def draw(self, result: Result, ax: Any, side: Any) -> None:
        s, o, p = result.series, result.ours, self.paper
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
