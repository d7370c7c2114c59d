"""``co3mandr view``: the rig live in Foxglove, over Foxglove's WebSocket protocol (served
with the foxglove-sdk).

Channels: ``/co3mandr/scene`` (a ``foxglove.SceneUpdate`` in the ``world`` frame: the frame's
posts, the modules (where the coordinator has their exit points now: a moving base's as it
drives, issue 31), each cable from its exit point to its attachment coloured by its tension
against ``[Tmin, Tmax]``, the payload at its estimated pose and, translucent, at its target, the
operator's external force as an arrow while amplify is on, the workspace box),
``/co3mandr/tensions`` (each module's measured and commanded tension and its mode),
``/co3mandr/status`` (the coordinator's mode, source, QP rate, cycle and solve times, pose
error). :func:`scene` and :func:`panels` are pure: the rig and what the wire said in, plain
maps out; :func:`to_scene_update` makes the SDK's message of the scene.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from schemas import keys
from schemas.frames import quat_to_matrix
from schemas.messages import CoordinatorStatus, ModuleState, ModuleStates
from schemas.rig import Rig

RATE = 20.0  # Hz of scene and panel updates
FORCE_SCALE = 0.02  # m of arrow per N of external force
FRAME = "world"
GREY = (0.6, 0.6, 0.6, 1.0)


@dataclass
class Seen:
    """What the wire said last: the coordinator's status and each module's state."""

    status: CoordinatorStatus | None = None
    states: dict[str, ModuleState] = field(default_factory=dict)


def tension_color(tension: float, t_min: float, t_max: float) -> tuple[float, float, float, float]:
    """Green at ``Tmin``, through yellow, to red at ``Tmax`` (RGBA); outside, the end's."""
    f = 0.0 if t_max <= t_min else min(max((tension - t_min) / (t_max - t_min), 0.0), 1.0)
    return (min(1.0, 2.0 * f), min(1.0, 2.0 * (1.0 - f)), 0.1, 1.0)


def _pose(position: Any, quaternion: Any = (1.0, 0.0, 0.0, 0.0)) -> dict[str, Any]:
    w, x, y, z = (float(v) for v in quaternion)
    px, py, pz = (float(v) for v in position)
    return {"position": {"x": px, "y": py, "z": pz},
            "orientation": {"x": x, "y": y, "z": z, "w": w}}


def _point(p: Any) -> dict[str, float]:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def _color(c: tuple[float, float, float, float]) -> dict[str, float]:
    return {"r": c[0], "g": c[1], "b": c[2], "a": c[3]}


def _arrow_rotation(direction: np.ndarray) -> tuple[float, float, float, float]:
    """The quaternion (w, x, y, z) turning +x onto ``direction`` (a Foxglove arrow's axis)."""
    d = direction / np.linalg.norm(direction)
    axis = np.cross([1.0, 0.0, 0.0], d)
    s, c = float(np.linalg.norm(axis)), float(d[0])
    if s < 1e-9:
        return (1.0, 0.0, 0.0, 0.0) if c > 0 else (0.0, 0.0, 0.0, 1.0)
    half = math.atan2(s, c) / 2.0
    axis = axis / s * math.sin(half)
    return (math.cos(half), float(axis[0]), float(axis[1]), float(axis[2]))


def payload_size(rig: Rig) -> np.ndarray:
    """The payload drawn as the box around its attachment points (at least 10 cm a side)."""
    points = np.array([m.attachment for m in rig.modules])
    return np.maximum(np.ptp(points, axis=0), 0.1)


def scene(rig: Rig, seen: Seen) -> list[dict[str, Any]]:
    """The scene's entities (``foxglove.SceneEntity`` fields as plain maps)."""
    status = seen.status
    position = np.asarray(status.position if status else rig.control.hold_position)
    quaternion = status.quaternion if status else (1.0, 0.0, 0.0, 0.0)
    rotation = quat_to_matrix(np.asarray(quaternion))
    size = _point(payload_size(rig))
    members = dict(zip(status.members, status.tensions, strict=True)) if status else {}
    placed = {i: np.asarray(status.anchors[3 * k:3 * k + 3]) for k, i in
              enumerate(status.members)} if status and status.anchors else {}
    frame_lines, cables, texts, cubes = [], [], [], []
    for m in rig.modules:
        anchor = placed.get(m.id, np.asarray(m.anchor))  # a moving base's where it is now
        frame_lines += [_point((anchor[0], anchor[1], 0.0)), _point(anchor)]
        cubes.append({"pose": _pose(anchor), "size": {"x": 0.08, "y": 0.08, "z": 0.08},
                      "color": _color((0.2, 0.3, 0.8, 1.0))})
        state = seen.states.get(m.id)
        tension = state.tension if state is not None else members.get(m.id, math.nan)
        end = position + rotation @ np.asarray(m.attachment)
        in_rig = m.id in members and math.isfinite(tension)
        color = tension_color(tension, m.t_min, m.t_max) if in_rig else GREY
        cables.append({"type": "LINE_STRIP", "thickness": 0.01 if in_rig else 0.004,
                       "points": [_point(anchor), _point(end)], "color": _color(color)})
        mode = str(state.mode) if state is not None else "-"
        label = f"{m.id} {tension:.0f} N {mode}" if math.isfinite(tension) else f"{m.id} {mode}"
        texts.append({"pose": _pose(anchor + np.array([0.0, 0.0, 0.12])), "billboard": True,
                      "font_size": 14.0, "scale_invariant": True,
                      "color": _color((1.0, 1.0, 1.0, 1.0)), "text": label})
    entities = [
        {"id": "frame", "frame_id": FRAME, "cubes": cubes, "texts": texts,
         "lines": [{"type": "LINE_LIST", "thickness": 0.02, "points": frame_lines,
                    "color": _color((0.5, 0.5, 0.55, 1.0))}, _box_lines(rig)]},
        {"id": "cables", "frame_id": FRAME, "lines": cables},
        {"id": "payload", "frame_id": FRAME,
         "cubes": [{"pose": _pose(position, quaternion), "size": size,
                    "color": _color((0.85, 0.55, 0.2, 1.0))}]},
    ]
    if status is not None:
        entities.append({"id": "target", "frame_id": FRAME, "cubes": [{
            "pose": _pose(status.target, status.target_quaternion), "size": size,
            "color": _color((0.3, 0.9, 0.3, 0.25))}]})
        force = np.asarray(status.external[:3])
        arrows = []
        if status.source == "amplify" and float(np.linalg.norm(force)) > 1e-6:
            arrows.append({"pose": _pose(position, _arrow_rotation(force)),
                           "shaft_length": float(np.linalg.norm(force)) * FORCE_SCALE,
                           "shaft_diameter": 0.02, "head_length": 0.06, "head_diameter": 0.05,
                           "color": _color((0.9, 0.2, 0.9, 1.0))})
        entities.append({"id": "external", "frame_id": FRAME, "arrows": arrows})
    return entities


def _box_lines(rig: Rig) -> dict[str, Any]:
    lo, hi = rig.workspace.lo, rig.workspace.hi
    corners = [(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    edges = [(a, b) for a in range(8) for b in range(a + 1, 8)
             if sum(corners[a][k] != corners[b][k] for k in range(3)) == 1]
    return {"type": "LINE_LIST", "thickness": 0.004, "color": _color((0.3, 0.9, 0.3, 0.5)),
            "points": [_point(corners[i]) for edge in edges for i in edge]}


def panels(rig: Rig, seen: Seen) -> tuple[dict[str, Any], dict[str, Any]]:
    """The ``/co3mandr/tensions`` and ``/co3mandr/status`` messages (for plot panels:
    ``/co3mandr/tensions.modules[:]{id=="left-up"}.tension``)."""
    status = seen.status
    commanded = dict(zip(status.members, status.tensions, strict=True)) if status else {}
    modules = []
    for m in rig.modules:
        state = seen.states.get(m.id)
        modules.append({"id": m.id, "tension": state.tension if state else None,
                        "commanded": commanded.get(m.id), "t_min": m.t_min, "t_max": m.t_max,
                        "mode": str(state.mode) if state else None,
                        "member": m.id in commanded})
    summary: dict[str, Any] = {"mode": None}
    if status is not None:
        summary = {"mode": str(status.mode), "source": status.source,
                   "qp_hz": status.qp_hz, "cycle_us": status.cycle_us,
                   "solve_us": status.solve_us, "pose_error_m": status.pose_error,
                   "members": list(status.members), "out": list(status.out),
                   "position": list(status.position), "target": list(status.target),
                   "external": list(status.external)}
    return {"modules": modules}, summary


def to_scene_update(entities: list[dict[str, Any]]) -> Any:
    """The foxglove-sdk ``SceneUpdate`` of :func:`scene`'s entities."""
    from foxglove import messages as fm

    def pose(p: dict[str, Any]) -> Any:
        return fm.Pose(position=fm.Vector3(**p["position"]),
                       orientation=fm.Quaternion(**p["orientation"]))

    def color(c: dict[str, float]) -> Any:
        return fm.Color(**c)

    def line(d: dict[str, Any]) -> Any:
        kind = {"LINE_STRIP": fm.LinePrimitiveLineType.LineStrip,
                "LINE_LIST": fm.LinePrimitiveLineType.LineList}[d["type"]]
        return fm.LinePrimitive(type=kind, thickness=d["thickness"], scale_invariant=False,
                                points=[fm.Point3(**p) for p in d["points"]],
                                color=color(d["color"]))

    out = []
    for e in entities:
        out.append(fm.SceneEntity(
            frame_id=e["frame_id"], id=e["id"],
            cubes=[fm.CubePrimitive(pose=pose(c["pose"]), size=fm.Vector3(**c["size"]),
                                    color=color(c["color"])) for c in e.get("cubes", [])],
            lines=[line(ln) for ln in e.get("lines", [])],
            texts=[fm.TextPrimitive(pose=pose(t["pose"]), billboard=t["billboard"],
                                    font_size=t["font_size"],
                                    scale_invariant=t["scale_invariant"],
                                    color=color(t["color"]), text=t["text"])
                   for t in e.get("texts", [])],
            arrows=[fm.ArrowPrimitive(pose=pose(a["pose"]), shaft_length=a["shaft_length"],
                                      shaft_diameter=a["shaft_diameter"],
                                      head_length=a["head_length"],
                                      head_diameter=a["head_diameter"], color=color(a["color"]))
                    for a in e.get("arrows", [])]))
    return fm.SceneUpdate(entities=out)


class View:
    """A Foxglove WebSocket server of one rig, fed from a zenoh session: zenoh's thread keeps
    the newest raw status and state of each module; :meth:`update` decodes them and logs the
    scene and the panels (at :data:`RATE`, from :func:`run_view`)."""

    def __init__(self, rig: Rig, session: Any, port: int, host: str = "127.0.0.1") -> None:
        import foxglove
        from foxglove.channels import SceneUpdateChannel

        self.rig = rig
        self.updates = 0
        self._latest: dict[str, bytes] = {}
        self._lock = threading.Lock()
        self._context = foxglove.Context()
        self.server = foxglove.start_server(name=f"co3mandr {rig.name}", host=host, port=port,
                                            context=self._context)
        self._scene = SceneUpdateChannel("/co3mandr/scene", context=self._context)
        self._tensions = foxglove.Channel("/co3mandr/tensions", context=self._context)
        self._status = foxglove.Channel("/co3mandr/status", context=self._context)
        self._subscribers = [
            session.declare_subscriber(keys.coordinator_status(rig.name), self._keep),
            session.declare_subscriber(keys.module_state(rig.name), self._keep),
            session.declare_subscriber(keys.computer_states(rig.name), self._keep)]

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return int(self.server.port)

    def _keep(self, sample: Any) -> None:
        self._latest[str(sample.key_expr)] = sample.payload.to_bytes()

    def seen(self) -> Seen:
        """The newest status and states, decoded (what does not decode is left out)."""
        from schemas.errors import SchemaError

        out = Seen()
        for key, payload in list(self._latest.items()):
            try:
                if key.endswith("/coordinator/status"):
                    out.status = CoordinatorStatus.decode(payload)
                elif key.endswith("/states"):  # a module computer's batch
                    out.states.update((s.id, s) for s in ModuleStates.decode(payload).states)
                else:
                    state = ModuleState.decode(payload)
                    out.states[state.id] = state
            except SchemaError:
                continue
        return out

    def update(self) -> None:
        """Log the scene and the panels once."""
        seen = self.seen()
        self._scene.log(to_scene_update(scene(self.rig, seen)))
        tensions, status = panels(self.rig, seen)
        self._tensions.log(tensions)
        self._status.log(status)
        self.updates += 1

    def close(self) -> None:
        """Stop serving."""
        for subscriber in self._subscribers:
            subscriber.undeclare()
        self.server.stop()


def run_view(view: View, stop: threading.Event, duration: float | None = None) -> None:
    """Update the view at :data:`RATE` until ``stop`` or ``duration`` s."""
    start = time.monotonic()
    while not stop.wait(1.0 / RATE):
        view.update()
        if duration is not None and time.monotonic() - start >= duration:
            break
