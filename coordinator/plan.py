"""A carry's plan as data (issue 31), pure: its steps (a payload move, a relocation, a glide),
printed, and carried in a ``carry`` command's arguments; made by :mod:`coordinator.planner`,
carried out by :mod:`coordinator.carry`."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from schemas.rig import Rig

MARGIN = 40.0  # N: the default least margin of every tension inside its bounds


@dataclass(frozen=True, slots=True)
class Step:
    """One step of a carry: a payload ``move`` to ``to`` (its COM, world m); a ``relocate``
    of ``module`` to its site ``to`` turning to ``heading`` (rad); or a ``glide``: the bases
    of ``modules`` drive to ``sites`` (one each) while they carry, the payload going to ``to``
    with them. ``headroom``: the least any tension keeps below its ceiling over the step
    (N); ``time``: its expected duration (s)."""

    kind: str
    to: tuple[float, float, float]
    headroom: float
    time: float
    module: str = ""
    heading: float = 0.0
    modules: tuple[str, ...] = ()
    sites: tuple[tuple[float, float, float], ...] = ()

    def words(self) -> str:
        """The step as a line of the printed plan."""
        where = ", ".join(f"{v:.2f}" for v in self.to)
        if self.kind == "move":
            what = f"move the payload to ({where}) m"
        elif self.kind == "relocate":
            what = f"relocate {self.module} to ({where}) m"
        else:
            what = f"glide {', '.join(self.modules)} to x = " + \
                ", ".join(f"{s[0]:.2f}" for s in self.sites) + \
                f" m, the payload with them to ({where}) m"
        return f"{what}: {self.time:.1f} s, {self.headroom:.0f} N below the ceilings"

    def args(self) -> dict[str, Any]:
        """The step as an OperatorCommand argument (``carry``'s ``steps``)."""
        out: dict[str, Any] = {"kind": self.kind, "to": list(self.to)}
        if self.kind == "relocate":
            out.update(module=self.module, heading=self.heading)
        elif self.kind == "glide":
            out.update(modules=list(self.modules), sites=[list(s) for s in self.sites])
        return out


@dataclass(frozen=True, slots=True)
class Plan:
    """A carry's plan: its steps, or (``ok`` False) why none exists: ``reason`` names the
    first step that cannot be made (the steps before it are given)."""

    steps: tuple[Step, ...]
    ok: bool
    reason: str = ""
    margin: float = MARGIN  # N: what it kept every tension inside its bounds

    @property
    def time(self) -> float:
        """Its expected duration, s."""
        return sum(s.time for s in self.steps)

    @property
    def relocations(self) -> int:
        """How many relocations it makes."""
        return sum(s.kind == "relocate" for s in self.steps)

    @property
    def glides(self) -> int:
        """How many glides it makes."""
        return sum(s.kind == "glide" for s in self.steps)

    @property
    def headroom(self) -> float:
        """The least headroom below the ceilings over all its steps, N."""
        return min((s.headroom for s in self.steps), default=math.inf)

    def lines(self) -> list[str]:
        """The plan as printed: each step, then its totals (or why it stops)."""
        out = [f"{k + 1:3d}. {s.words()}" for k, s in enumerate(self.steps)]
        if self.ok:
            glides = f"{self.glides} glides, " if self.glides else ""
            out.append(f"{len(self.steps)} steps, {self.relocations} relocations, {glides}"
                       f"{self.time:.0f} s, at least {self.headroom:.0f} N below the ceilings")
        else:
            out.append(f"no plan: {self.reason}")
        return out


def steps_from_args(raw: Any, rig: Rig) -> tuple[Step, ...]:
    """A plan's steps from a ``carry`` command's ``steps`` (:meth:`Step.args` of each);
    ValueError saying which step is wrong and how."""
    if not isinstance(raw, list) or not raw:
        raise ValueError("args.steps must be a list of steps ({kind, to[, module, heading]"
                         "[, modules, sites]})")
    out = []
    for k, step in enumerate(raw):
        where = f"args.steps[{k}]"
        if not isinstance(step, dict) or step.get("kind") not in ("move", "relocate", "glide"):
            raise ValueError(f"{where} must have kind move, relocate or glide")
        to = _point(step.get("to"), f"{where}.to")
        if step["kind"] == "move":
            out.append(Step("move", to, 0.0, 0.0))
            continue
        if step["kind"] == "glide":
            modules, sites = step.get("modules"), step.get("sites")
            if not isinstance(modules, list) or not modules or not all(
                    m in rig.module_ids and rig.module(str(m)).mobility is not None
                    for m in modules):
                raise ValueError(f"{where}.modules must be mobile modules of rig {rig.name}, "
                                 f"got {modules!r}")
            if not isinstance(sites, list) or len(sites) != len(modules):
                raise ValueError(f"{where}.sites must be one [x, y, z] (m) per module")
            out.append(Step("glide", to, 0.0, 0.0, modules=tuple(str(m) for m in modules),
                            sites=tuple(_point(p, f"{where}.sites[{i}]")
                                        for i, p in enumerate(sites))))
            continue
        module = step.get("module")
        heading = step.get("heading", 0.0)
        if module not in rig.module_ids or rig.module(str(module)).mobility is None:
            raise ValueError(f"{where}.module must be a mobile module of rig {rig.name}, "
                             f"got {module!r}")
        if not isinstance(heading, int | float) or not math.isfinite(heading):
            raise ValueError(f"{where}.heading must be a number (rad)")
        out.append(Step("relocate", to, 0.0, 0.0, str(module), float(heading)))
    return tuple(out)


def _point(raw: Any, where: str) -> tuple[float, float, float]:
    """A point [x, y, z] (m) of a command's arguments; ValueError naming ``where``."""
    if not isinstance(raw, list) or len(raw) != 3 or not all(
            isinstance(v, int | float) and math.isfinite(v) for v in raw):
        raise ValueError(f"{where} must be [x, y, z] (m)")
    return (float(raw[0]), float(raw[1]), float(raw[2]))
