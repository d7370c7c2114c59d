"""The rig's own operator commands, pure: where the modules stand (``place``), the
coordinator's cable verdicts (``reset``), the readings at rest (``rest``), and a module's
relocation (``relocate``), where the bases stand (``bases``) and a carry's plan made
(``carry``, issue 31). Each takes the coordinator's
core, the command and the time, and answers an OperatorReply; a bad one changes nothing."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from coordinator.commands import CommandError, positive_arg, vector_arg
from schemas.messages import CoordinatorMode, OperatorCommand, OperatorReply
from schemas.rig import CREW_TOLERANCE, Mobility

if TYPE_CHECKING:
    from coordinator.core import CoordinatorCore


def _modules(core: CoordinatorCore, command: OperatorCommand, default: str | None = None
             ) -> list[str]:
    named = command.args.get("modules", default)
    if not isinstance(named, str) or not named:
        raise CommandError("args.modules must be module ids separated by commas")
    modules = named.split(",")
    unknown = [m for m in modules if m not in core.rig.module_ids]
    if unknown:  # nothing is done unless every module named is the rig's
        raise CommandError(f"no module {', '.join(unknown)} in rig {core.rig.name}")
    return modules


def place(core: CoordinatorCore, command: OperatorCommand, now: float) -> OperatorReply:
    """``place`` {``modules``: "id,id,...", ``bases``: [[x, y, z], ...] (m, world),
    ``headings``: [rad, ...], ``length_offsets``: [m, ...], ``watch``: bool (default
    false)}: where those modules stand now and what their length readings lack
    (``co3mandr calibrate`` between its poses; all or none); ``watch``: the base poses are
    known now, the anchor watch starts (as ``[safety] anchor_watch``)."""
    a = command.args
    try:
        modules = _modules(core, command)
        watch = a.get("watch", False)
        if not isinstance(watch, bool):
            raise CommandError("args.watch must be true or false")
        try:
            problem = core.place(modules, np.asarray(a.get("bases"), dtype=float),
                                 np.asarray(a.get("headings"), dtype=float),
                                 np.asarray(a.get("length_offsets"), dtype=float), watch)
        except (TypeError, ValueError):
            raise CommandError(f"args.bases must be {len(modules)} [x, y, z] (m), "
                               f"args.headings and args.length_offsets {len(modules)} "
                               "numbers each") from None
        if problem:
            raise CommandError(problem)
    except CommandError as exc:
        return OperatorReply(ok=False, message=f"place: {exc}")
    return OperatorReply(ok=True, message=f"placed {', '.join(modules)}"
                         + ("; the anchor watch is on" if core.watching else ""))


def reset(core: CoordinatorCore, command: OperatorCommand, now: float) -> OperatorReply:
    """``reset`` {``modules``: "id,id,..." (default all)}: forget this coordinator's own
    broken-cable verdicts of those modules (each module resets its own faults)."""
    try:
        modules = _modules(core, command, ",".join(core.rig.module_ids))
    except CommandError as exc:
        return OperatorReply(ok=False, message=f"reset: {exc}")
    refused = [f"{m}: {why}" for m in modules if (why := core.reset(m))]
    if refused:
        return OperatorReply(ok=False, message="reset refused: " + "; ".join(refused))
    return OperatorReply(ok=True, message=f"reset {', '.join(modules)}")


def rest(core: CoordinatorCore, command: OperatorCommand, now: float) -> OperatorReply:
    """``rest``: each module's mean reading at rest before the lift
    (:meth:`coordinator.placement.RestPose.readings`)."""
    readings = core.rest.readings()
    return OperatorReply(ok=bool(readings), message=f"{len(readings)} modules read at rest"
                         if readings else "no readings at rest (the rig was at work when "
                         "this coordinator started)",
                         data={"modules": ",".join(readings),
                               "readings": [list(r) for r in readings.values()]})


RELOCATION_MARGIN = 20.0  # N: the least a relocation leaves each other cable inside its bounds


def relocate(core: CoordinatorCore, command: OperatorCommand, now: float) -> OperatorReply:
    """``relocate`` {``module``: id, ``to``: [x, y, z] (m, world: one of its sites),
    ``heading``: rad (default: the one it has), ``margin``: N (default
    :data:`RELOCATION_MARGIN`)}: move a module's base while the others hold the payload
    (issue 31): checked first along the whole way (:class:`RelocationCheck`), refused with the
    reason where the others cannot carry it; then its share ramps out, its base drives, its
    new base is estimated and its share ramps back in (:class:`Relocation`)."""
    from coordinator.relocation import Relocation, RelocationCheck
    from schemas.profiles import trapezoid_time

    a = command.args
    try:
        if core.mode is not CoordinatorMode.ACTIVE:
            raise CommandError(f"the coordinator is {core.mode}: a base moves only while the "
                               "payload is held")
        module_id = a.get("module")
        if not isinstance(module_id, str) or module_id not in core.rig.module_ids:
            raise CommandError(f"args.module must be a module of rig {core.rig.name}, got "
                               f"{module_id!r}")
        if core.glide is not None and not core.glide.over:
            raise CommandError("a glide is under way")
        r = core.relocation
        if r is not None and not (r.over and r.module_id == module_id):  # a stuck one retried
            raise CommandError(f"module {r.module_id}'s relocation is "
                               + ("stuck: relocate it again first" if r.over else "under way"))
        m, site = _mobile_site(core, module_id, a, "to")
        i = core.placement.index[module_id]
        heading = float(a.get("heading", float(core.placement.headings[i])))
        margin = positive_arg(a, "margin", "N") or RELOCATION_MARGIN
        base = core.placement.bases[i].copy()
        found = RelocationCheck(core.rig, core.reach.solver).check(
            module_id, core.placement.anchors, core.estimator.position,
            core.estimator.rotation, [base.tolist(), site.tolist()],
            float(core.placement.headings[i]),
            heading, margin, members=core.membership.active)
        if not found.ok:
            raise CommandError(f"refused: {found.reason}")
    except CommandError as exc:
        return OperatorReply(ok=False, message=f"relocate: {exc}")
    drive = trapezoid_time(float(np.linalg.norm(site - base)), m.speed, m.acceleration)
    core.begin(Relocation(core.rig, module_id, site.tolist(), heading, drive, now,
                         core.membership, core.placement, core.estimator))
    way = float(np.linalg.norm(site - base))
    moves = f"base drives {way:.2f} m in {drive:.1f} s" if m.vehicle != "crew" else \
        f"crew carries its base {way:.2f} m to ({', '.join(f'{v:.2f}' for v in site)}) m " \
        f"heading {math.degrees(heading):.1f} deg, within {CREW_TOLERANCE * 100:.0f} cm of " \
        "its mark, and leaves it still"
    return OperatorReply(ok=True, message=f"relocating {module_id}: its share ramps out, its "
                         f"{moves}, then its new base is found and it ramps back in "
                         f"(the others keep {found.headroom:.0f} N below their ceilings)",
                         data={"duration_s": drive + 2 * core.rig.safety.ramp_in,
                               "headroom": found.headroom, "relocation": core.relocations})


def _mobile_site(core: CoordinatorCore, module_id: str, args: dict[str, object], name: str
                 ) -> tuple[Mobility, np.ndarray]:
    """A member's mobile base and the site ``args[name]`` moves it to; CommandError saying
    what is wrong: no mobile base, not a member, not one of its sites."""
    mobility = core.rig.module(module_id).mobility
    if mobility is None:
        raise CommandError(f"module {module_id} has no mobile base ([modules.mobile])")
    if module_id not in core.membership.active:
        raise CommandError(f"module {module_id} is not a member")
    site = vector_arg(args, name, 3)
    if mobility.site_of(site) is None:
        raise CommandError(f"args.{name} must be one of module {module_id}'s sites: "
                           + "; ".join(str(list(s)) for s in mobility.sites))
    return mobility, site


SAME_WAY = 0.05  # m: how far apart a glide's bases' ways may be (each base is where it was
# found last, a few mm off its site; a stack's sites are one place)


def glide(core: CoordinatorCore, command: OperatorCommand, now: float) -> OperatorReply:
    """``glide`` {``modules``: [id, ...], ``sites``: [[x, y, z], ...] (one each), ``to``:
    [x, y, z] (the payload's goal), ``margin``: N (default 20)}: the modules' bases drive to
    their sites, every one the same way, while they carry, the payload going to ``to`` with
    them (:class:`coordinator.glide.Glide`). Checked first: every tension ``margin`` inside its
    bounds all along, the payload as it hangs (:meth:`CarryPlanner.glided`); refused, saying
    why, when not."""
    from coordinator.glide import Glide
    from coordinator.planner import CarryPlanner

    a = command.args
    try:
        if core.mode is not CoordinatorMode.ACTIVE:
            raise CommandError(f"the coordinator is {core.mode}: bases glide only while the "
                               "payload is held")
        if any(m is not None and not m.over for m in (core.relocation, core.glide)):
            raise CommandError("a relocation or a glide is under way")  # a stuck one is not
        modules = a.get("modules")
        if not isinstance(modules, list) or not modules or len(set(modules)) != len(modules):
            raise CommandError("args.modules must be a list of modules, each once")
        raw_sites = a.get("sites")
        if not isinstance(raw_sites, list) or len(raw_sites) != len(modules):
            raise CommandError("args.sites must be one [x, y, z] (m) per module")
        p = core.placement
        sites, ways = [], []
        for k, module_id in enumerate(modules):
            if module_id not in core.rig.module_ids:
                raise CommandError(f"args.modules[{k}] must be a module of rig "
                                   f"{core.rig.name}, got {module_id!r}")
            mobility, site = _mobile_site(core, module_id, {f"sites[{k}]": raw_sites[k]},
                                          f"sites[{k}]")
            if mobility.vehicle == "crew":
                raise CommandError(f"module {module_id}'s base is carried by hand: it is "
                                   "relocated out of the balance, it does not glide")
            sites.append(site)
            ways.append(site - p.bases[p.index[module_id]])
        if any(float(np.linalg.norm(w - ways[0])) > SAME_WAY for w in ways):
            raise CommandError(f"every base of a glide must drive the same way (within "
                               f"{SAME_WAY * 100:.0f} cm)")
        goal = vector_arg(a, "to", 3)
        margin = positive_arg(a, "margin", "N") or RELOCATION_MARGIN
        planner = CarryPlanner(core.rig, margin, core.reach.solver)
        where = {m: (p.bases[p.index[m]].copy(), float(p.headings[p.index[m]]))
                 for m in core.rig.module_ids}
        here = core.estimator.position.copy()
        headroom = planner.glided(where, modules, ways[0], lambda f: here + f * (goal - here),
                                  0.0, 1.0, core.estimator.rotation)
        if headroom is None:
            raise CommandError(f"refused: the modules cannot hold the payload all along the "
                               f"glide with {margin:g} N inside their bounds")
    except CommandError as exc:
        return OperatorReply(ok=False, message=f"glide: {exc}")
    g = Glide(core.rig, modules, [s.tolist() for s in sites], goal.tolist(), now,
              core.membership, p, core.estimator, core.director)
    core.begin(g)
    return OperatorReply(ok=True, message=f"gliding {', '.join(modules)}: their bases drive "
                         f"{float(np.linalg.norm(ways[0])):.2f} m in {g.drive_time:.1f} s "
                         f"while they carry, the payload with them (at least {headroom:.0f} N "
                         "below the ceilings)",
                         data={"duration_s": g.drive_time, "headroom": headroom,
                               "glide": core.glides})


def bases(core: CoordinatorCore, command: OperatorCommand, now: float) -> OperatorReply:
    """``bases``: where the coordinator has each module's base now (``modules``, ``bases``
    [[x, y, z], ...] m, ``headings`` [rad, ...]) and the payload (``position``): what a carry
    is planned from (``co3mandr carry``)."""
    p = core.placement
    return OperatorReply(ok=True, message=f"{len(core.rig.module_ids)} bases",
                         data={"modules": ",".join(core.rig.module_ids),
                               "bases": [[float(v) for v in b] for b in p.bases],
                               "headings": [float(h) for h in p.headings],
                               "position": [float(v) for v in core.estimator.position]})


def carry(core: CoordinatorCore, command: OperatorCommand, now: float) -> OperatorReply:
    """``carry`` {``steps``: [{``kind``: move|relocate|glide, ``to``: [x, y, z], ``module``,
    ``heading``, ``modules``, ``sites``}, ...], ``margin``: N (the plan's, default 40)}: make
    a carry's plan
    (:class:`coordinator.planner.CarryPlanner`'s, which ``co3mandr carry`` plans off the
    coordinator: a plan takes up to seconds), each step as its own command would, checked
    anew as it begins (:class:`coordinator.carry.Carry`); an e-stop holds it, another motion
    command ends it. Refused while one is under way."""
    from coordinator.carry import Carry
    from coordinator.commands import Commands
    from coordinator.plan import MARGIN, steps_from_args

    try:
        if core.mode is not CoordinatorMode.ACTIVE:
            raise CommandError(f"the coordinator is {core.mode}: a carry begins only while "
                               "the payload is held")
        if core.carry is not None and not core.carry.over:
            raise CommandError(f"a carry is under way ({core.carry.words()})")
        try:
            steps = steps_from_args(command.args.get("steps"), core.rig)
        except ValueError as exc:
            raise CommandError(str(exc)) from None
        margin = positive_arg(command.args, "margin", "N") or MARGIN
    except CommandError as exc:
        return OperatorReply(ok=False, message=f"carry: {exc}")
    motions = Commands(core)

    def execute(name: str, args: dict[str, object], at: float) -> OperatorReply:
        asked = OperatorCommand(name, args)
        return RIG_COMMANDS[name](core, asked, at) if name in RIG_COMMANDS else \
            motions.execute(asked, at)

    core.carry = Carry(steps, execute, margin)
    return OperatorReply(ok=True, message=f"carrying: {len(steps)} steps",
                         data={"steps": float(len(steps))})


RigCommand = Callable[["CoordinatorCore", OperatorCommand, float], OperatorReply]

RIG_COMMANDS: dict[str, RigCommand] = {"place": place, "reset": reset, "rest": rest,
                                       "relocate": relocate, "glide": glide, "bases": bases,
                                       "carry": carry}
"""The commands on the rig itself (not motions), which a standing-by coordinator answers too
(``relocate`` and ``carry`` refuse there: they move bases only while this coordinator holds
the payload)."""
