"""Reading a rig file: ``load_rig(path)`` reads and validates a TOML file into a
:class:`~schemas.rig.Rig`, each section by a reader of its own over a
:class:`~schemas.tables.Table`; every problem is a :class:`~schemas.errors.RigError` that names
the file, the field (``modules[2] (left-up).t_max``) and what is wrong. Quantities are SI
numbers or strings with a unit (``"250 mm"``); see :mod:`schemas.units`.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from schemas.detectors import CableRules, LoadCellRules
from schemas.errors import RigError
from schemas.fields import ID_PATTERN
from schemas.frames import base_rotation, exit_point, rpy_to_matrix
from schemas.rig import (
    DOF_NAMES,
    DOF_PRESETS,
    AmplifySettings,
    Control,
    Drive,
    Mobility,
    ModuleSpec,
    Payload,
    QPSettings,
    Rates,
    Rig,
    Safety,
    SimSettings,
    Workspace,
)
from schemas.tables import MISSING, Setting, Table
from schemas.units import parse_quantity


def load_rig(path: str | Path) -> Rig:
    """Read and validate a rig file; RigError naming the file, the field and the problem."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise RigError(source, "", f"cannot be read ({exc.strerror or exc})") from None
    return parse_rig(text, source)


def parse_rig(text: str, source: str = "<rig>") -> Rig:
    """Validate the TOML text of a rig file (``source`` names it in errors)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RigError(source, "", f"is not valid TOML ({exc})") from None
    return rig_from_dict(data, source)


COMPUTED_DEFAULTS = {
    ("payload", "home_position"): "control.hold_position",
    ("payload", "home_rpy"): "control.hold_rpy",
    ("modules", "computer"): "its own id (a computer of its own)",
    ("sim", "start_position"): "payload.home_position",
    ("sim", "cable_ea"): "each module's own cable_ea",
    ("sim", "cable_mass"): "each module's own cable mass",
    ("safety", "cable_sag"): "no bound",
    ("safety", "cable_sag_angle"): "no bound",
    ("workspace", "min"): "the anchors' box, down to the home and hold poses",
    ("workspace", "max"): "the anchors' box",
}
"""The defaults that follow from other settings, in words (the loader computes them)."""


def rig_settings(data: Mapping[str, Any]) -> list[Setting]:
    """Every key a rig file may hold, as the loader declares it while it reads ``data`` (a
    valid rig: every table is read, defaults included), once each, in reading order; a
    default that follows from other settings is said in words (:data:`COMPUTED_DEFAULTS`)."""
    notes: list[Setting] = []
    rig_from_dict(data, "<rig>", notes)
    seen: dict[tuple[str, str], Setting] = {}
    for setting in notes:
        where = (setting.table, setting.key)
        if where in COMPUTED_DEFAULTS:
            setting = dataclasses.replace(setting, default=COMPUTED_DEFAULTS[where])
        seen.setdefault(where, setting)
    return list(seen.values())


def rig_from_dict(data: Mapping[str, Any], source: str = "<rig>",
                  notes: list[Setting] | None = None) -> Rig:
    """Validate an already-parsed rig description (``notes``: see :func:`rig_settings`)."""
    top = Table(source, "", dict(data), notes)
    name = top.text("name")
    if not ID_PATTERN.fullmatch(name):
        raise top.error("name", f"must match {ID_PATTERN.pattern}, got {name!r}")
    dof = _read_dof(top)
    control = _read_control(top.table("control", {}))
    payload = _read_payload(top.table("payload"), control)
    defaults = top.raw("module_defaults", {})
    if not isinstance(defaults, dict):
        raise top.error("module_defaults", "must be a table")
    modules = _read_modules(top, defaults)
    qp = _read_qp(top.table("qp", {}))
    rates = _read_rates(top.table("rates", {}))
    safety = _read_safety(top.table("safety", {}), rates)
    sim = _read_sim(top.table("sim", {}), payload)
    workspace = _read_workspace(top.table("workspace", {}), modules, payload, control)
    amplify = _read_amplify(top.table("amplify", {}))
    top.finish()
    rig = Rig(name, dof, payload, modules, qp, rates, safety, control, sim, workspace, amplify,
              source)
    _check_geometry(rig)
    _check_buses(rig)
    return rig


def _check_buses(rig: Rig) -> None:
    """No CAN bus may carry more than its budget (``schemas.can.budget.LOAD_MAX`` of its
    bitrate, worst case) of its modules' frames."""
    from schemas.can.budget import LOAD_MAX, over_budget, rig_buses

    over = over_budget(rig_buses(rig))
    if over:
        raise RigError(rig.source, "modules.hardware", "; ".join(
            f"{b.describe()}, over the {LOAD_MAX:.0%} a bus may carry (put its modules on "
            "buses of their own, or raise its bitrate)" for b in over))


def _check_geometry(rig: Rig) -> None:
    """No cable may start where it ends, at the hold pose or the sim's start pose."""
    rotation = rpy_to_matrix(rig.control.hold_rpy)
    for label, position in (("control.hold_position", rig.control.hold_position),
                            ("sim.start_position", rig.sim.start_position)):
        points = np.asarray(position) + rig.attachments_from_com() @ rotation.T
        for i, (m, point) in enumerate(zip(rig.modules, points, strict=True)):
            if np.linalg.norm(np.asarray(m.anchor) - point) < 1e-3:
                raise RigError(rig.source, f"modules[{i}] ({m.id}).anchor",
                               f"coincides with its attachment at {label}: the cable has no "
                               "direction")


def _read_dof(top: Table) -> tuple[int, ...]:
    value = top.raw("dof")
    if isinstance(value, str):
        if value not in DOF_PRESETS:
            raise top.error("dof", f"must be one of {', '.join(DOF_PRESETS)} or a list of "
                                   f"{', '.join(DOF_NAMES)}, got {value!r}")
        return DOF_PRESETS[value]
    if isinstance(value, list) and value and all(v in DOF_NAMES for v in value):
        if len(set(value)) != len(value):
            raise top.error("dof", "must not repeat a degree of freedom")
        return tuple(sorted(DOF_NAMES.index(v) for v in value))
    raise top.error("dof", f"must be a preset or a list of {', '.join(DOF_NAMES)}, got {value!r}")


def _read_payload(t: Table, control: Control) -> Payload:
    mass = t.quantity("mass", "mass", positive=True)
    raw = t.raw("inertia")
    if isinstance(raw, list) and len(raw) == 3 and not any(isinstance(r, list) for r in raw):
        diag = t.vector("inertia", 3, "inertia")
        inertia = np.diag(diag)
    elif isinstance(raw, list) and len(raw) == 3 and all(isinstance(r, list) for r in raw):
        rows = [Table(t.source, t.where("inertia"), {"row": r}).vector("row", 3, "inertia")
                for r in raw]  # no notes: a row is not a key
        inertia = np.array(rows)
    else:
        raise t.error("inertia", "must be 3 principal moments or a 3 x 3 matrix (kg m^2)")
    if not np.allclose(inertia, inertia.T) or np.linalg.eigvalsh(inertia).min() <= 0.0:
        raise t.error("inertia", "must be symmetric positive definite")
    com = t.vector("com", 3, "length", [0.0, 0.0, 0.0])
    home = t.vector("home_position", 3, "length", list(control.hold_position))
    home_rpy = t.vector("home_rpy", 3, "angle", list(control.hold_rpy))
    t.finish()
    moments = tuple((float(r[0]), float(r[1]), float(r[2])) for r in inertia)
    return Payload(mass, moments, (com[0], com[1], com[2]), home, home_rpy)  # type: ignore[arg-type]


TENSION_SOURCES = ("load-cell", "current")
_DRIVE_DEFAULTS: dict[str, Any] = {
    "drum_radius": 0.05, "belt_ratio": 3.0, "torque_constant": 0.35, "rotor_inertia": 1e-4,
    "drum_inertia": 5e-4, "current_limit": 20.0, "current_lag": 0.5e-3,
    "friction_coulomb": 10.0, "friction_viscous": 2.0, "stiction_band": 0.005,
}


def _read_modules(top: Table, defaults: Mapping[str, Any]) -> tuple[ModuleSpec, ...]:
    raw = top.raw("modules")
    if not isinstance(raw, list) or not raw:
        raise top.error("modules", "must be a non-empty list of [[modules]] tables")
    specs: list[ModuleSpec] = []
    seen: dict[str, int] = {}
    for i, entry in enumerate(raw):
        if not isinstance(entry, dict):
            raise RigError(top.source, f"modules[{i}]", "must be a table")
        label = f"modules[{i}]" + (f" ({entry['id']})" if isinstance(entry.get("id"), str) else "")
        t = top.sub(label, {**defaults, **entry})
        module_id = t.text("id")
        if not ID_PATTERN.fullmatch(module_id):
            raise t.error("id", f"must match {ID_PATTERN.pattern}, got {module_id!r}")
        if module_id in seen:
            raise t.error("id", f"duplicate id {module_id!r} (also modules[{seen[module_id]}])")
        seen[module_id] = i
        base, heading, tilt, exit_, anchor = _read_placement(t, entry)
        attachment = t.vector("attachment", 3, "length")
        t_min = t.quantity("t_min", "force", lo=0.0)
        t_max = t.quantity("t_max", "force", positive=True)
        if t_min > t_max:
            raise t.error("t_min", f"Tmin {t_min} N is greater than Tmax {t_max} N")
        rate = t.quantity("tension_rate_max", "force_rate", 5000.0, positive=True)
        drive = _read_drive(t)
        # the winch as bought: [module_defaults] is its datasheet, what identification wrote
        # into the module's own table is not
        datasheet = _read_drive(Table(top.source, label, {
            **defaults, **{k: v for k, v in entry.items() if k not in IDENTIFIED}}))
        raw_hardware = t.raw("hardware", "sim")
        options = t.raw("hardware_options", {})
        if not isinstance(options, dict):
            raise t.error("hardware_options", "must be a table")
        if isinstance(raw_hardware, dict):  # [modules.hardware]: backend = "...", its options
            table = t.sub(t.where("hardware"), raw_hardware)
            hardware = table.text("backend")
            options = {**{k: v for k, v in raw_hardware.items() if k != "backend"}, **options}
        else:
            hardware = t.text("hardware", "sim")
        cable_ea, cable_mass = _read_cable(t)
        encoder_bits = t.integer("encoder_bits", 12, lo=4, hi=24)
        source = t.text("tension_source", "load-cell", choices=TENSION_SOURCES)
        offset = t.quantity("load_cell_offset", "force", 0.0)
        scale = t.quantity("load_cell_scale", "ratio", 1.0, positive=True)
        length_zero = t.quantity("length_zero", "length", 0.0)
        computer = t.text("computer", module_id)
        if not ID_PATTERN.fullmatch(computer):
            raise t.error("computer", f"must match {ID_PATTERN.pattern}, got {computer!r}")
        mobility = _read_mobility(t, base)
        t.finish()
        specs.append(ModuleSpec(module_id, anchor, attachment, t_min, t_max, rate, drive,  # type: ignore[arg-type]
                                hardware, dict(options), cable_ea, source,
                                computer if "computer" in entry else "", offset, scale,
                                datasheet, base, heading, tilt, exit_, length_zero, mobility,
                                cable_mass, encoder_bits))
    return tuple(specs)


DENSEST = 2.0e4  # kg/m^3: no rope is denser than tungsten (19,300)
STIFFEST = 1.0e12  # Pa: nor stiffer than diamond (about 1,100 GPa)


def _read_cable(t: Table) -> tuple[float, float]:
    """A module's cable: ``(EA, N; mass per metre, kg/m)`` from its ``[modules.cable]`` table
    (``mass``, and ``ea`` or ``modulus`` with ``diameter``), or its ``cable_ea`` alone (a
    weightless cable)."""
    if "cable" not in t.data:
        return t.quantity("cable_ea", "force", 5e4, positive=True), 0.0
    raw = t.raw("cable", kind="table")
    if not isinstance(raw, dict):
        raise t.error("cable", "must be a table (mass, and ea or modulus with diameter)")
    if "cable_ea" in t.data:
        raise t.error("cable_ea", "is given twice: in the cable table (ea or modulus) too")
    c = t.sub(t.where("cable"), raw)
    mass = c.quantity("mass", "mass_per_length", 0.0, lo=0.0)
    c.note("ea", "quantity", dimension="force", positive=True)
    c.note("modulus", "quantity", dimension="pressure", positive=True)
    c.note("diameter", "quantity", dimension="length", positive=True)
    diameter = c.quantity("diameter", "length", positive=True) if "diameter" in raw else None
    if "ea" in raw and "modulus" in raw:
        raise c.error("modulus", "and ea both given: give one (ea = modulus x area)")
    if "modulus" in raw:
        if diameter is None:
            raise c.error("diameter", "is missing: a modulus needs the rope's diameter")
        modulus = c.quantity("modulus", "pressure", positive=True, hi=STIFFEST)
        ea = modulus * math.pi * diameter**2 / 4.0
    else:
        ea = c.quantity("ea", "force", positive=True)
    if diameter is not None and mass / (math.pi * diameter**2 / 4.0) > DENSEST:
        raise c.error("mass", f"{mass:g} kg/m on a {diameter * 1e3:g} mm rope is "
                      f"{mass / (math.pi * diameter**2 / 4.0):.0f} kg/m^3, denser than any "
                      "rope can be (the mass of one metre of it, kg/m)")
    c.finish()
    return ea, mass


def _read_placement(t: Table, entry: Mapping[str, Any]) -> tuple[
        tuple[float, float, float] | None, float, tuple[float, float],
        tuple[float, float, float], tuple[float, ...]]:
    """A module's base pose and exit point (:class:`ModuleSpec`): either ``anchor`` alone (the
    base at the exit point, level, heading 0) or ``base`` with ``heading``, ``tilt`` and
    ``exit``; returns them with the anchor they put the exit point at."""
    placed = ("base", "heading", "tilt", "exit")
    for key, kind, dimension, n in (("anchor", "vector", "length", 3),
                                    ("base", "vector", "length", 3),
                                    ("heading", "quantity", "angle", 0),
                                    ("tilt", "vector", "angle", 2),
                                    ("exit", "vector", "length", 3)):
        facts: dict[str, Any] = {"dimension": dimension, **({"length": n} if n else {})}
        t.note(key, kind, None, **facts)
    if "base" not in entry:
        extra = [k for k in placed if k in entry]
        if extra:
            raise t.error(extra[0], "needs the module's base (base = [x, y, z])")
        return None, 0.0, (0.0, 0.0), (0.0, 0.0, 0.0), _vector(t, "anchor", 3, "length")
    if "anchor" in entry:
        raise t.error("anchor", "give the module's anchor or its base pose (base, heading, "
                                "tilt, exit), not both")
    base = _vector(t, "base", 3, "length")
    heading = _quantity(t, "heading", "angle", 0.0)
    tilt = _vector(t, "tilt", 2, "angle", [0.0, 0.0])
    exit_ = _vector(t, "exit", 3, "length", [0.0, 0.0, 0.0])
    anchor = exit_point(base, base_rotation(heading, tilt), exit_)
    return (base[0], base[1], base[2]), heading, (tilt[0], tilt[1]), \
        (exit_[0], exit_[1], exit_[2]), tuple(float(a) for a in anchor)


def _read_mobility(t: Table, base: tuple[float, float, float] | None) -> Mobility | None:
    """A module's ``[modules.mobile]`` table, if it has one: its base's top speed and
    acceleration on the ground, and the sites it may stand at (its rig file's base among
    them: a module set down by ``anchor`` alone has no base to drive)."""
    raw = t.raw("mobile", {}, kind="table")
    if "mobile" not in t.data:
        return None
    if not isinstance(raw, dict):
        raise t.error("mobile", "must be a table (speed, acceleration, sites)")
    if base is None:
        raise t.error("mobile", "needs the module's base (base, heading, exit), not anchor")
    m = t.sub(t.where("mobile"), raw)
    speed = m.quantity("speed", "speed", positive=True)
    acceleration = m.quantity("acceleration", "acceleration", positive=True)
    sites_raw = m.raw("sites", [], kind="value")
    if not isinstance(sites_raw, list):
        raise m.error("sites", f"must be a list of [x, y, z] (m), got {sites_raw!r}")
    sites = [_site(m, k, value) for k, value in enumerate(sites_raw)]
    vehicle = m.text("vehicle", "sim")
    m.finish()
    if Mobility(speed, acceleration, tuple(sites)).site_of(base) is None:
        sites.insert(0, base)
    return Mobility(speed, acceleration, tuple(sites), vehicle)


def _site(m: Table, k: int, value: Any) -> tuple[float, float, float]:
    if not isinstance(value, list) or len(value) != 3:
        raise m.error(f"sites[{k}]", f"must be [x, y, z] (m), got {value!r}")
    try:
        x, y, z = (parse_quantity(v, "length") for v in value)
    except ValueError as exc:
        raise m.error(f"sites[{k}]", str(exc)) from None
    return (x, y, z)


def _vector(t: Table, key: str, n: int, dimension: str, default: Any = MISSING
            ) -> tuple[float, ...]:
    """:meth:`Table.vector` without declaring the key again (:func:`_read_placement`)."""
    notes, t.notes = t.notes, None
    try:
        return t.vector(key, n, dimension, default)
    finally:
        t.notes = notes


def _quantity(t: Table, key: str, dimension: str, default: float) -> float:
    """:meth:`Table.quantity` without declaring the key again (:func:`_read_placement`)."""
    notes, t.notes = t.notes, None
    try:
        return t.quantity(key, dimension, default)
    finally:
        t.notes = notes


IDENTIFIED = ("torque_constant", "friction_coulomb", "friction_breakaway", "friction_viscous",
              "current_lag", "stiction_band")
"""The winch settings ``co3mandr hw identify --write`` puts into a module's table."""


def _read_drive(t: Table) -> Drive:
    """A module's winch from its table (the defaults merged in)."""
    q = {k: t.quantity(k, _DRIVE_DIMENSIONS[k], v, lo=0.0) for k, v in _DRIVE_DEFAULTS.items()}
    for k in ("drum_radius", "belt_ratio", "torque_constant", "current_limit"):
        if q[k] <= 0.0:
            raise t.error(k, f"must be greater than zero, got {q[k]}")
    breakaway = t.quantity("friction_breakaway", "force", q["friction_coulomb"], lo=0.0)
    if breakaway < q["friction_coulomb"]:
        raise t.error("friction_breakaway", f"must be at least friction_coulomb "
                                            f"({q['friction_coulomb']} N), got {breakaway}")
    return Drive(**q, friction_breakaway=breakaway)


_DRIVE_DIMENSIONS = {
    "drum_radius": "length", "belt_ratio": "ratio", "torque_constant": "torque_constant",
    "rotor_inertia": "inertia", "drum_inertia": "inertia", "current_limit": "current",
    "current_lag": "time", "friction_coulomb": "force", "friction_viscous": "damping",
    "stiction_band": "speed",
}


def _read_qp(t: Table) -> QPSettings:
    backend = t.text("backend", "daqp")
    weights = t.raw("wrench_weights", {})
    if not isinstance(weights, dict):
        raise t.error("wrench_weights", f"must be a table of {', '.join(DOF_NAMES)} -> weight")
    w = t.sub(t.where("wrench_weights"), weights)
    wrench_weights = tuple(w.quantity(n, "ratio", 1.0, positive=True) for n in DOF_NAMES)
    w.finish()
    tension_weight = t.quantity("tension_weight", "ratio", 1e-3, positive=True)
    if tension_weight * 10.0 > min(wrench_weights):
        raise t.error("tension_weight", "must be at least ten times smaller than every wrench "
                                        f"weight (paper), got {tension_weight}")
    residual_abs = t.quantity("residual_abs", "force", 2.0, positive=True)
    residual_rel = t.quantity("residual_rel", "ratio", 0.02, lo=0.0, hi=1.0)
    t.finish()
    return QPSettings(backend, wrench_weights, tension_weight, residual_abs, residual_rel)


def _read_rates(t: Table) -> Rates:
    r = Rates(
        qp=t.quantity("qp", "frequency", 500.0, lo=1.0, hi=5000.0),
        tension=t.quantity("tension", "frequency", 1000.0, lo=1.0, hi=10000.0),
        state=t.quantity("state", "frequency", 500.0, lo=1.0, hi=10000.0),
        status=t.quantity("status", "frequency", 20.0, lo=0.1, hi=1000.0),
        sim=t.quantity("sim", "frequency", 1000.0, lo=100.0, hi=10000.0),
        pose=t.quantity("pose", "frequency", 200.0, lo=1.0, hi=10000.0),
    )
    if r.state < 500.0:
        raise t.error("state", f"must be at least 500 Hz (the wire contract), got {r.state}")
    t.finish()
    return r


def _read_safety(t: Table, rates: Rates) -> Safety:
    periods = t.quantity("hold_after_periods", "ratio", 3.0, positive=True)
    s = Safety(
        hold_after=periods / rates.qp,
        safe_after=t.quantity("safe_after", "time", 0.1, positive=True),
        lost_after=t.quantity("lost_after", "time", 0.1, positive=True),
        ramp_in=t.quantity("ramp_in", "time", 0.5, lo=0.5),
        frame_timeout=t.quantity("frame_timeout", "time", 0.5, positive=True),
        setpoint_step_max=t.quantity("setpoint_step_max", "force", 15.0, positive=True),
        tension_headroom=t.quantity("tension_headroom", "ratio", 0.1, lo=0.0, hi=0.5),
        mocap_timeout=t.quantity("mocap_timeout", "time", 0.1, positive=True),
        leave_time=t.quantity("leave_time", "time", 0.2, positive=True),
        follow_error_max=t.quantity("follow_error_max", "force", 80.0, positive=True),
        follow_error_time=t.quantity("follow_error_time", "time", 0.3, positive=True),
        anchor_watch=t.boolean("anchor_watch", False),
        align_at_rest=t.boolean("align_at_rest", True),
        sag=_optional(t, "cable_sag", "length"),
        sag_angle=_optional(t, "cable_sag_angle", "angle"),
        # a taut cable's transients dip well under the floor (10 N after a fast 80 -> 30 N
        # step, 4.5 N in a lift on a loaded machine); a cut cable reads its load cell's
        # noise, about 0.3 N
        cable=CableRules(
            slack=t.quantity("cable_slack", "force", 3.0, positive=True),
            drop=t.quantity("cable_drop", "force", 20.0, positive=True),
            taut_time=t.quantity("cable_taut_time", "time", 0.2, positive=True),
            snap_time=t.quantity("cable_snap_time", "time", 0.003, positive=True),
            confirm_time=t.quantity("cable_confirm_time", "time", 0.002, lo=0.0),
            takeup_time=t.quantity("cable_takeup_time", "time", 0.5, positive=True)),
        # the motor's current gives the tension within its Coulomb friction (10 N on the
        # paper rig's drives: 0.1 s averages within 9.9 N in holds, paths and amplification)
        load_cell=LoadCellRules(
            disagree=t.quantity("load_cell_disagree", "force", 15.0, positive=True),
            average_time=t.quantity("load_cell_average_time", "time", 0.1, positive=True),
            disagree_time=t.quantity("load_cell_disagree_time", "time", 0.2, lo=0.0),
            stuck_time=t.quantity("load_cell_stuck_time", "time", 0.05, positive=True)),
    )
    if s.safe_after <= s.hold_after:
        raise t.error("safe_after", f"must be longer than hold_after ({s.hold_after} s)")
    t.finish()
    return s


def _read_control(t: Table) -> Control:
    c = Control(
        # modest gains around the feed-forward: the loop stays stable with 20 ms of latency
        # between a frame and the command that answers it (a loaded machine, a busy bus)
        tension_kp=t.quantity("tension_kp", "ratio", 0.3, lo=0.0),
        tension_ki=t.quantity("tension_ki", "frequency", 20.0, lo=0.0),
        tension_kd=t.quantity("tension_kd", "time", 0.0, lo=0.0),
        tension_filter=t.quantity("tension_filter", "frequency", 150.0, positive=True),
        # the reference's rate changes within this: the drum's mass is brought up to the
        # cable's stretch rate and down again without ringing the cable
        tension_accel_max=t.quantity("tension_accel_max", "force_accel", 1e5, lo=0.0),
        # a frame to the current that answers it: the PI compares with the reference of
        # this long ago
        tension_latency=t.quantity("tension_latency", "time", 0.003, lo=0.0, hi=0.05),
        # false: the paper's plain PID and feed-forward of the commanded tension (no friction,
        # drum or dead-time terms, no S-curve), e.g. for a loop slower than 1 kHz (below)
        winch_feedforward=t.boolean("winch_feedforward", True),
        pose_kp=t.vector("pose_kp", 6, "ratio", [1500.0, 1500.0, 1500.0, 200.0, 200.0, 200.0]),
        pose_ki=t.vector("pose_ki", 6, "ratio", [600.0, 600.0, 600.0, 50.0, 50.0, 50.0]),
        pose_kd=t.vector("pose_kd", 6, "ratio", [500.0, 500.0, 500.0, 50.0, 50.0, 50.0]),
        pose_integral_limit=t.quantity("pose_integral_limit", "force", 300.0, lo=0.0),
        hold_position=t.vector("hold_position", 3, "length"),  # type: ignore[arg-type]
        hold_rpy=t.vector("hold_rpy", 3, "angle", [0.0, 0.0, 0.0]),  # type: ignore[arg-type]
        lift_speed=t.quantity("lift_speed", "speed", 0.2, positive=True),
        pose_source=t.text("pose_source", "fk", choices=("fk", "mocap")),
        take_up_speed=t.quantity("take_up_speed", "speed", 0.3, positive=True),
        # N m s/rad: a planar x-z rig's free pitch damped by the cables (0: off, as the paper)
        swing_damping=t.quantity("swing_damping", "ratio", 0.0, lo=0.0),
        max_speed=t.quantity("max_speed", "speed", 0.25, positive=True),
        max_acceleration=t.quantity("max_acceleration", "acceleration", 0.5, positive=True),
        max_angular_speed=t.quantity("max_angular_speed", "angular_speed", "20 deg/s",
                                     positive=True),
        max_angular_acceleration=t.quantity("max_angular_acceleration", "angular_acceleration",
                                            "40 deg/s^2", positive=True),
        position_tolerance=t.quantity("position_tolerance", "length", 0.01, positive=True),
        orientation_tolerance=t.quantity("orientation_tolerance", "angle", "0.5 deg",
                                         positive=True),
    )
    t.finish()
    return c


def _read_workspace(t: Table, modules: tuple[ModuleSpec, ...], payload: Payload,
                    control: Control) -> Workspace:
    """The box; by default the anchors' bounding box, reaching down to the home and hold
    poses."""
    anchors = np.array([m.anchor for m in modules], dtype=float)
    low = np.minimum(anchors.min(axis=0), np.minimum(payload.home_position,
                                                     control.hold_position))
    high = anchors.max(axis=0)
    lo = t.vector("min", 3, "length", low.tolist())
    hi = t.vector("max", 3, "length", high.tolist())
    for i, axis in enumerate("xyz"):
        if lo[i] > hi[i]:
            raise t.error("min", f"{axis} ({lo[i]} m) is above max {axis} ({hi[i]} m)")
    t.finish()
    return Workspace(lo, hi)  # type: ignore[arg-type]


def _read_amplify(t: Table) -> AmplifySettings:
    a = AmplifySettings(
        mass=t.quantity("mass", "mass", 15.0, positive=True),
        damping=t.quantity("damping", "damping", 150.0, positive=True),
        deadband=t.quantity("deadband", "force", 3.0, lo=0.0),
        filter=t.quantity("filter", "frequency", 5.0, positive=True),
    )
    t.finish()
    return a


def _read_sim(t: Table, payload: Payload) -> SimSettings:
    s = SimSettings(
        cable_ea=_optional(t, "cable_ea", "force"),
        cable_damping_ratio=t.quantity("cable_damping_ratio", "ratio", 0.05, lo=0.0, hi=2.0),
        load_cell_noise=t.quantity("load_cell_noise", "force", 0.3, lo=0.0),
        load_cell_bias=t.quantity("load_cell_bias", "force", 0.0),
        encoder_bits=t.integer("encoder_bits", 12, lo=4, hi=24),
        drum_encoder_counts=t.integer("drum_encoder_counts", 16384, lo=16, hi=2**24),
        substeps=t.integer("substeps", 1, lo=1, hi=100),
        start_position=t.vector("start_position", 3, "length", list(payload.home_position)),  # type: ignore[arg-type]
        ground_z=t.quantity("ground_z", "length", -math.inf),
        planar=t.boolean("planar", False),
        load_cell_scale=t.quantity("load_cell_scale", "ratio", 1.0, positive=True),
        winch_spread=t.quantity("winch_spread", "ratio", 0.0, lo=0.0, hi=0.9),
        winch_seed=t.integer("winch_seed", 0, lo=0, hi=2**31),
        friction_scale=t.quantity("friction_scale", "ratio", 1.0, positive=True),
        base_error=t.quantity("base_error", "length", 0.0, lo=0.0, hi=2.0),
        heading_error=t.quantity("heading_error", "angle", 0.0, lo=0.0, hi=math.pi / 4),
        tilt_error=t.quantity("tilt_error", "angle", 0.0, lo=0.0, hi=math.pi / 12),
        length_zero_error=t.quantity("length_zero_error", "length", 0.0, lo=0.0, hi=2.0),
        placement_seed=t.integer("placement_seed", 0, lo=0, hi=2**31),
        imu_noise=t.quantity("imu_noise", "acceleration", 0.005, lo=0.0),
        odometry_error=t.quantity("odometry_error", "ratio", 0.02, lo=0.0, hi=0.5),
        odometry_drift=t.quantity("odometry_drift", "angle", 0.005, lo=0.0, hi=0.5),
        cable_mass=_optional(t, "cable_mass", "mass_per_length", positive=False),
    )
    t.finish()
    return s


def _optional(t: Table, key: str, dimension: str, positive: bool = True) -> float | None:
    """A quantity read only where given (None where not)."""
    t.note(key, "quantity", dimension=dimension, positive=positive, lo=0.0)
    if key not in t.data:
        return None
    return t.quantity(key, dimension, positive=positive, lo=0.0)
