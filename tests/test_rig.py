"""Rig files: units, the shipped rigs, and validation messages that name file and field."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from schemas.errors import RigError
from schemas.rig import Rig
from schemas.rigfile import load_rig, parse_rig, rig_from_dict
from schemas.units import parse_quantity
from tests.support.rigs import rig_data


@pytest.mark.parametrize(("value", "dimension", "si"), [
    (1.5, "length", 1.5), ("250 mm", "length", 0.25), ("27.2 kg", "mass", 27.2),
    ("1 kHz", "frequency", 1000.0), ("0.35 N*m/A", "torque_constant", 0.35),
    ("0.35 N m/A", "torque_constant", 0.35), ("1e-4 kg*m²", "inertia", 1e-4),
    ("3 kN", "force", 3000.0), ("90 deg", "angle", math.pi / 2), ("-2 mm/s", "speed", -0.002),
])
def test_quantities(value: object, dimension: str, si: float) -> None:
    assert parse_quantity(value, dimension) == pytest.approx(si)


@pytest.mark.parametrize(("value", "dimension", "problem"), [
    ("30 kg", "force", "wrong unit: 'kg' is a mass"),
    ("30 furlongs", "length", "unknown unit"),
    ("fast", "speed", "expected a speed"),
    (True, "force", "boolean"),
    ([1], "force", "got list"),
    ("inf N", "force", "expected a force"),
])
def test_bad_quantities(value: object, dimension: str, problem: str) -> None:
    with pytest.raises(ValueError, match=problem):
        parse_quantity(value, dimension)


def test_paper_rig(paper_rig: Rig) -> None:
    assert paper_rig.name == "paper-planar4"
    assert paper_rig.dof == (0, 2)
    assert paper_rig.payload.mass == pytest.approx(27.2)
    assert paper_rig.module_ids == ("left-up", "left-low", "right-up", "right-low")
    assert all(m.t_min == 30.0 for m in paper_rig.modules)
    anchors = paper_rig.anchors()
    assert np.ptp(anchors[:, 0]) == pytest.approx(4.0)  # 4 m across the gap
    assert paper_rig.payload.gravity_wrench()[2] == pytest.approx(27.2 * 9.81)
    assert paper_rig.safety.hold_after == pytest.approx(3 / paper_rig.rates.qp)
    assert paper_rig.safety.ramp_in >= 0.5


def test_spatial_rig(spatial_rig: Rig) -> None:
    assert spatial_rig.dof == (0, 1, 2, 3, 4, 5)
    assert len(spatial_rig.modules) == 8


def _paper_data() -> dict[str, Any]:
    return rig_data()


def _module(data: dict[str, Any], index: int) -> dict[str, Any]:
    module: dict[str, Any] = data["modules"][index]
    return module


def _error(data: dict[str, Any]) -> str:
    with pytest.raises(RigError) as info:
        rig_from_dict(data, "test.toml")
    assert str(info.value).startswith("test.toml: ")
    return str(info.value)


def test_missing_field_is_named() -> None:
    data = _paper_data()
    del data["payload"]["mass"]
    assert "payload.mass: is missing" in _error(data)


def test_wrong_unit_is_named() -> None:
    data = _paper_data()
    _module(data, 2)["t_max"] = "400 kg"
    message = _error(data)
    assert "modules[2] (right-up).t_max" in message and "wrong unit" in message


def test_wrong_type_is_named() -> None:
    data = _paper_data()
    data["sim"]["planar"] = "yes"
    assert "sim.planar" in _error(data)


def test_tmin_above_tmax() -> None:
    data = _paper_data()
    _module(data, 1)["t_min"] = "500 N"
    message = _error(data)
    assert "modules[1] (left-low)" in message and "t_min" in message


def test_duplicate_id() -> None:
    data = _paper_data()
    _module(data, 3)["id"] = "left-up"
    message = _error(data)
    assert "modules[3]" in message and "duplicate" in message


def test_anchor_coincident_with_attachment() -> None:
    data = _paper_data()
    for key in ("base", "heading", "exit"):
        _module(data, 0).pop(key, None)
    _module(data, 0)["anchor"] = [-0.15, 0.0, 1.15]  # the attachment at the hold pose
    message = _error(data)
    assert "modules[0] (left-up).anchor" in message and "coincides" in message


def test_unknown_key_is_refused() -> None:
    data = _paper_data()
    data["payload"]["colour"] = "red"
    assert "payload.colour" in _error(data)


def test_tension_weight_must_be_small() -> None:
    data = _paper_data()
    data["qp"]["tension_weight"] = 0.5
    assert "qp.tension_weight" in _error(data)


def test_bad_toml_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(RigError, match=r"bad\.toml: is not valid TOML"):
        parse_rig("name = [", "bad.toml")
    with pytest.raises(RigError, match="cannot be read"):
        load_rig(tmp_path / "nope.toml")


def test_module_defaults_are_merged() -> None:
    data = _paper_data()
    _module(data, 0)["t_max"] = "350 N"
    rig = rig_from_dict(data)
    assert rig.module("left-up").t_max == 350.0
    assert rig.module("left-low").t_max == 400.0
    with pytest.raises(KeyError, match="nobody"):
        rig.module("nobody")


def test_settings_that_were_constants_come_from_the_rig_file(paper_rig: Rig) -> None:
    # the defaults are the values the code had as constants
    s, c = paper_rig.safety, paper_rig.control
    assert (s.frame_timeout, s.setpoint_step_max, s.mocap_timeout, s.leave_time) == \
        (0.5, 15.0, 0.1, 0.2)
    assert c.take_up_speed == 0.3
    assert paper_rig.module("left-up").cable_ea == 5e4  # from [module_defaults]
    assert paper_rig.payload.home_position == (0.0, 0.0, 0.15)
    assert paper_rig.sim.cable_ea is None  # the sim's cables are the modules' own
    assert paper_rig.sim.start_position == paper_rig.payload.home_position
    data = _paper_data()
    data["safety"].update(frame_timeout="250 ms", setpoint_step_max="8 N",
                          mocap_timeout="50 ms", leave_time="0.4 s")
    data["control"]["take_up_speed"] = "200 mm/s"
    data["sim"]["cable_ea"] = "1e5 N"
    data["modules"][1]["cable_ea"] = "7 kN"
    rig = rig_from_dict(data)
    assert (rig.safety.frame_timeout, rig.safety.setpoint_step_max, rig.safety.mocap_timeout,
            rig.safety.leave_time) == pytest.approx((0.25, 8.0, 0.05, 0.4))
    assert rig.control.take_up_speed == pytest.approx(0.2)
    assert rig.sim.cable_ea == 1e5 and rig.modules[1].cable_ea == 7e3
    data["safety"]["setpoint_step_max"] = "8 kg"
    assert "safety.setpoint_step_max: wrong unit" in _error(data)


def test_a_ramp_in_shorter_than_half_a_second_is_refused() -> None:
    data = _paper_data()
    data["safety"]["ramp_in"] = "0.49 s"
    assert "safety.ramp_in: must be in [0.5, inf], got 0.49" in _error(data)
    data["safety"]["ramp_in"] = "0.5 s"
    assert rig_from_dict(data).safety.ramp_in == 0.5


@pytest.mark.parametrize("n", [16, 32, 64])
def test_the_bridge_rigs_hold_their_segment_across_their_workspace(n: int) -> None:
    """deploy/rigs/bridge{16,32,64}.toml (made by co3mandr/bringup/rigs.py): at the hold and at the
    workspace's corners the QP holds the segment within every module's bounds, and four
    posts of a bank share a module computer (eight modules)."""
    import itertools

    from coordinator.statics import solve_at_pose
    from tests.support.rigs import RIGS

    rig = load_rig(RIGS / f"bridge{n}.toml")
    assert len(rig.modules) == n and rig.payload.mass == pytest.approx(12.5 * n)
    computers = {m.computer for m in rig.modules}
    assert len(computers) == n // 8 and all(
        sum(m.computer == c for m in rig.modules) == 8 for c in computers)
    lo, hi = np.asarray(rig.workspace.lo), np.asarray(rig.workspace.hi)
    poses = [rig.control.hold_position, *(lo + (hi - lo) * (0.25 + 0.5 * np.array(c))
                                          for c in itertools.product((0, 1), repeat=3))]
    for p in poses:
        result = solve_at_pose(rig, list(p), np.eye(3)).result
        assert result.feasible, p
        t = result.tensions
        assert t.min() >= rig.modules[0].t_min - 1e-6 and t.max() <= rig.modules[0].t_max
