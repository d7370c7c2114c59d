"""The wire contract: round trips, validation errors, fuzzing with hypothesis."""

from __future__ import annotations

import contextlib
import math
import struct
from typing import Any

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from schemas.codec import SCHEMA_VERSION, Message, checks_of, decode_map
from schemas.errors import SchemaError
from schemas.link import (
    LINK_MESSAGES,
    LINK_VERSION,
    ActuatorCommand,
    CoordinatorCycle,
    FaultKind,
    SensorFrame,
    SimClock,
    SimDisturbance,
    SimFault,
    SimLink,
    SimPose,
)
from schemas.messages import (
    ALL_MESSAGES,
    CoordinatorMode,
    CoordinatorStatus,
    EStop,
    MocapPose,
    ModuleInfo,
    ModuleMode,
    ModuleState,
    ModuleStates,
    OperatorCommand,
    OperatorReply,
    PayloadState,
    PoseSource,
    SetpointMode,
    TensionSetpoint,
    TensionSetpoints,
)
from schemas.odometry import BaseDrive, Odometry

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
positive = st.floats(0.0, 1e3, allow_nan=False, allow_infinity=False)
ids = st.from_regex(r"[a-z0-9_-]{1,20}", fullmatch=True)
seqs = st.integers(0, 2**40)
vec3 = st.tuples(finite, finite, finite)
vec6 = st.tuples(finite, finite, finite, finite, finite, finite)


@st.composite
def unit3(draw: st.DrawFn) -> tuple[float, float, float]:
    x, y, z = draw(st.tuples(finite, finite, finite).filter(
        lambda v: math.sqrt(sum(a * a for a in v)) > 1e-3))
    n = math.sqrt(x * x + y * y + z * z)
    return (x / n, y / n, z / n)


@st.composite
def quaternion(draw: st.DrawFn) -> tuple[float, float, float, float]:
    q = draw(st.tuples(finite, finite, finite, finite).filter(
        lambda v: math.sqrt(sum(a * a for a in v)) > 1e-3))
    n = math.sqrt(sum(a * a for a in q))
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


@st.composite
def module_info(draw: st.DrawFn) -> ModuleInfo:
    lo = draw(positive)
    return ModuleInfo(id=draw(ids), anchor=draw(vec3), attachment=draw(vec3), t_min=lo,
                      t_max=lo + draw(positive), tension_rate_max=draw(positive),
                      backend=draw(st.sampled_from(["sim", "can:moteus", "odrive"])),
                      stamp=draw(positive))


@st.composite
def coordinator_status(draw: st.DrawFn) -> CoordinatorStatus:
    members = draw(st.lists(ids, max_size=8, unique=True))
    return CoordinatorStatus(
        epoch=draw(seqs), mode=draw(st.sampled_from(list(CoordinatorMode))),
        members=tuple(members), tensions=tuple(draw(positive) for _ in members),
        wrench_des=draw(vec6), wrench=draw(vec6), residual=draw(vec6),
        feasible=draw(st.booleans()), solve_us=draw(positive), seq=draw(seqs),
        modes=tuple(draw(st.sampled_from([m.value for m in ModuleMode])) for _ in members),
        loop_hz=tuple(draw(positive) for _ in members))


args_values = st.one_of(st.booleans(), finite, st.text(max_size=20), st.lists(finite, max_size=6))

MESSAGES: dict[type[Message], st.SearchStrategy[Any]] = {
    ModuleInfo: module_info(),
    ModuleState: st.builds(
        ModuleState, id=ids, seq=seqs, mode=st.sampled_from(list(ModuleMode)), tension=finite,
        tension_cmd=positive, u=unit3(), length=positive, speed=finite, current=finite,
        faults=st.lists(st.text(max_size=10), max_size=3).map(tuple), setpoint_seq=seqs,
        stamp=positive, rejected=seqs, reject_reason=st.text(max_size=40)),
    TensionSetpoint: st.builds(
        TensionSetpoint, id=ids, seq=seqs, epoch=seqs, tension=positive,
        mode=st.sampled_from(list(SetpointMode)), state_seq=seqs, stamp=positive),
    PayloadState: st.builds(
        PayloadState, seq=seqs, position=vec3, quaternion=quaternion(), velocity=vec3,
        angular_velocity=vec3, source=st.sampled_from(list(PoseSource)), stamp=positive),
    CoordinatorStatus: coordinator_status(),
    EStop: st.builds(EStop, engage=st.booleans(), source=st.text(max_size=20),
                     reason=st.text(max_size=40), stamp=positive),
    OperatorCommand: st.builds(
        OperatorCommand, command=st.from_regex(r"[a-z][a-z0-9_-]{0,10}", fullmatch=True),
        args=st.dictionaries(st.from_regex(r"[a-z][a-z0-9_]{0,8}", fullmatch=True), args_values,
                             max_size=4)),
    OperatorReply: st.builds(OperatorReply, ok=st.booleans(), message=st.text(max_size=40)),
    SensorFrame: st.builds(
        SensorFrame, id=ids, seq=seqs, t=positive, load_cell=finite,
        yaw=st.floats(-3.2, 3.2), pitch=st.floats(-3.2, 3.2), drum_angle=finite,
        drum_speed=finite, current=finite, imu_accel=vec3, command_seq=seqs),
    ActuatorCommand: st.builds(ActuatorCommand, id=ids, seq=seqs, current=st.floats(-1e4, 1e4),
                               brake=st.booleans(), stamp=positive, frame_seq=seqs),
    SimPose: st.builds(SimPose, seq=seqs, t=positive, position=vec3, quaternion=quaternion(),
                       velocity=vec3, angular_velocity=vec3),
    SimDisturbance: st.builds(SimDisturbance, wrench=vec6),
    SimFault: st.builds(SimFault, module=ids, fault=st.sampled_from(list(FaultKind)),
                        on=st.booleans()),
    MocapPose: st.builds(MocapPose, seq=seqs, position=vec3, quaternion=quaternion(),
                         velocity=vec3, angular_velocity=vec3, stamp=positive),
    SimLink: st.builds(SimLink, endpoint=st.text(max_size=40)),
    SimClock: st.builds(SimClock, seq=seqs, t=positive, realtime_factor=positive,
                        lockstep=st.booleans(), stamp=positive),
    CoordinatorCycle: st.builds(CoordinatorCycle, epoch=seqs, t=positive),
    Odometry: st.builds(Odometry, id=ids, position=vec3, heading=st.floats(-50.0, 50.0),
                        moving=st.booleans(), seq=seqs, order=seqs,
                        fault=st.text(max_size=40), stamp=positive),
    BaseDrive: st.builds(BaseDrive, id=ids, epoch=seqs, seq=seqs, site=vec3,
                         heading=st.floats(-50.0, 50.0), go=st.booleans(), stamp=positive),
}
MESSAGES[ModuleStates] = st.builds(
    ModuleStates, computer=ids,
    states=st.lists(MESSAGES[ModuleState], max_size=8, unique_by=lambda m: m.id).map(tuple))
MESSAGES[TensionSetpoints] = st.builds(
    TensionSetpoints, computer=ids,
    setpoints=st.lists(MESSAGES[TensionSetpoint], max_size=8,
                       unique_by=lambda m: m.id).map(tuple))

any_message = st.sampled_from(sorted(MESSAGES, key=lambda c: c.NAME)).flatmap(
    lambda cls: MESSAGES[cls])
map_message = st.sampled_from(sorted(set(MESSAGES) - set(LINK_MESSAGES),
                                     key=lambda c: c.NAME)).flatmap(lambda cls: MESSAGES[cls])
link_message = st.sampled_from(LINK_MESSAGES).flatmap(lambda cls: MESSAGES[cls])


def test_every_message_has_a_strategy() -> None:
    assert set(MESSAGES) == set(ALL_MESSAGES)


@given(any_message)
@settings(max_examples=300, deadline=None)
def test_round_trip(message: Message) -> None:
    wire = message.encode()
    assert type(message).decode(wire) == message


@given(map_message)
@settings(max_examples=200, deadline=None)
def test_a_generic_msgpack_reader_sees_a_plain_map(message: Message) -> None:
    plain = msgpack.unpackb(message.encode(), raw=False)
    assert isinstance(plain, dict)
    assert plain["v"] == SCHEMA_VERSION
    assert all(isinstance(k, str) for k in plain)
    assert set(plain) == set(message.to_dict())
    assert decode_map(message.encode()) == plain


@given(st.binary(max_size=300), st.sampled_from(ALL_MESSAGES))
@settings(max_examples=400, deadline=None)
def test_random_bytes_raise_only_schema_error(data: bytes, cls: type[Message]) -> None:
    with contextlib.suppress(SchemaError):
        cls.decode(data)


junk = st.one_of(st.none(), st.booleans(), st.integers(-(2**70), 2**70),
                 st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=70),
                 st.binary(max_size=10), st.lists(st.floats(), max_size=70),
                 st.dictionaries(st.text(max_size=3), st.integers(), max_size=3))


@given(map_message, st.data())
@settings(max_examples=400, deadline=None)
def test_mutated_messages_raise_only_schema_error(message: Message, data: st.DataObject) -> None:
    plain = message.to_dict()
    key = data.draw(st.sampled_from(sorted(plain)))
    action = data.draw(st.sampled_from(["replace", "delete"]))
    if action == "delete":
        del plain[key]
    else:
        plain[key] = data.draw(junk)
    try:
        wire = msgpack.packb(plain, use_bin_type=True)
    except (OverflowError, ValueError):  # the mutation itself cannot be packed
        return
    cls = type(message)
    try:
        decoded = cls.decode(wire)
    except SchemaError as exc:
        assert exc.message == cls.NAME
        if exc.field not in ("", "v"):  # both paths share the checks of the map and version
            # the generated decoder refuses exactly what the field-by-field checks refuse
            with pytest.raises(SchemaError, match=f"^{exc.message}"):
                cls._from_fields(msgpack.unpackb(wire, strict_map_key=False))
        return
    # a mutation that still decodes must give a valid message of the same type, the same as
    # the field-by-field checks give, every field of which passes its own check, and that
    # re-encodes to the map it decodes from
    assert type(decoded) is cls
    assert decoded == cls._from_fields(msgpack.unpackb(wire, strict_map_key=False))
    again = decoded.to_dict()
    for name, (check, _required) in checks_of(cls).items():
        check(cls.NAME, name, again[name])
    assert msgpack.unpackb(decoded.encode(), raw=False) == again
    assert cls.decode(decoded.encode()) == decoded


def _state(**changes: Any) -> dict[str, Any]:
    plain = ModuleState(id="left-up", seq=1, mode=ModuleMode.ACTIVE, tension=50.0,
                        tension_cmd=50.0, u=(0.0, 0.0, 1.0), length=1.0, speed=0.0,
                        current=1.0).to_dict()
    plain.update(changes)
    return plain


@pytest.mark.parametrize(("changes", "field", "problem"), [
    ({"tension": float("nan")}, "tension", "finite"),
    ({"tension_cmd": float("inf")}, "tension_cmd", "finite"),
    ({"u": [0.0, 0.0]}, "u", "3 elements"),
    ({"u": [0.0, 0.0, 2.0]}, "u", "unit vector"),
    ({"id": "Left Up"}, "id", "must match"),
    ({"mode": "DANCING"}, "mode", "one of"),
    ({"seq": -1}, "seq", "must be in"),
    ({"seq": 1.5}, "seq", "integer"),
    ({"length": "1 m"}, "length", "number"),
    ({"v": 2}, "v", "newer"),
    ({"v": 0}, "v", "at least 1"),
])
def test_errors_name_message_and_field(changes: dict[str, Any], field: str, problem: str) -> None:
    wire = msgpack.packb(_state(**changes))
    with pytest.raises(SchemaError) as info:
        ModuleState.decode(wire)
    assert info.value.message == "ModuleState"
    assert info.value.field == field
    assert problem in str(info.value)
    assert str(info.value).startswith(f"ModuleState.{field}:")


def test_missing_field_is_named() -> None:
    plain = _state()
    del plain["tension"]
    with pytest.raises(SchemaError, match=r"ModuleState\.tension: is missing"):
        ModuleState.from_dict(plain)


def test_unknown_fields_are_ignored() -> None:
    plain = _state(new_field_of_v1_3=[1, 2, 3])
    assert ModuleState.from_dict(plain).tension == 50.0


def test_cross_field_checks() -> None:
    info = ModuleInfo(id="a", anchor=(0, 0, 1), attachment=(0, 0, 0), t_min=30, t_max=10,
                      tension_rate_max=1, backend="sim").to_dict()
    with pytest.raises(SchemaError, match="t_min"):
        ModuleInfo.from_dict(info)
    status = CoordinatorStatus(epoch=1, mode=CoordinatorMode.ACTIVE, members=("a", "b"),
                               tensions=(1.0,), wrench_des=(0,) * 6, wrench=(0,) * 6,
                               residual=(0,) * 6, feasible=True, solve_us=1.0).to_dict()
    with pytest.raises(SchemaError, match="one entry per member"):
        CoordinatorStatus.from_dict(status)
    status.update(members=["a", "a"], tensions=[1.0, 2.0])
    with pytest.raises(SchemaError, match="repeat"):
        CoordinatorStatus.from_dict(status)


def test_oversized_and_non_map_payloads() -> None:
    with pytest.raises(SchemaError, match="bytes, over"):
        EStop.decode(b"\x00" * 70000)
    with pytest.raises(SchemaError, match="must be a map"):
        EStop.decode(msgpack.packb([1, 2, 3]))
    with pytest.raises(SchemaError, match="not valid msgpack"):
        EStop.decode(b"\xc1")


def test_operator_arguments_are_checked() -> None:
    good = OperatorCommand(command="move", args={"position": [0.0, 0.0, 1.2], "fast": True})
    assert OperatorCommand.decode(good.encode()).args == {"position": [0.0, 0.0, 1.2],
                                                           "fast": True}
    bad = good.to_dict()
    bad["args"] = {"position": [0.0, float("nan")]}
    with pytest.raises(SchemaError, match=r"args\.position"):
        OperatorCommand.from_dict(bad)


def test_a_carrys_steps_go_over_the_wire_and_a_bad_one_is_named() -> None:
    """A carry's steps (maps of their own arguments) and a glide's modules (strings) go as
    they are; a bad value inside a step is named by where it is."""
    steps = [{"kind": "glide", "to": [1.0, 0.0, 0.8], "modules": ["left-up", "left-low"],
              "sites": [[-9.0, 0.0, 0.0], [-9.0, 0.0, 0.0]]}, {"kind": "move", "to": [1.0]}]
    good = OperatorCommand(command="carry", args={"steps": steps, "margin": 40.0})
    assert OperatorCommand.decode(good.encode()).args == {"steps": steps, "margin": 40.0}
    bad = good.to_dict()
    bad["args"] = {"steps": [steps[0], {"kind": "move", "to": [float("inf")]}]}
    with pytest.raises(SchemaError, match=r"args\.steps\[1\]\.to"):
        OperatorCommand.from_dict(bad)
    bad["args"] = {"steps": [{**steps[0], "modules": ["left-up", 3.0]}]}
    with pytest.raises(SchemaError, match=r"args\.steps\[0\]\.modules\[1\]"):
        OperatorCommand.from_dict(bad)


# the wire contract's minimum fields of each message (docs/wire.md), as a generic msgpack
# reader sees them
MINIMUM_FIELDS = {
    ModuleState: {"v", "id", "seq", "mode", "tension", "tension_cmd", "u", "length", "speed",
                  "current", "faults", "setpoint_seq"},
    TensionSetpoint: {"v", "id", "seq", "epoch", "tension"},
    PayloadState: {"v", "seq", "position", "quaternion", "velocity", "angular_velocity",
                   "source"},
    CoordinatorStatus: {"v", "epoch", "mode", "members", "wrench_des", "wrench", "residual",
                        "feasible", "solve_us"},
}


@pytest.mark.parametrize("cls", list(MINIMUM_FIELDS), ids=lambda c: c.NAME)
@given(data=st.data())
@settings(max_examples=20, deadline=None)
def test_design_minimum_fields_are_on_the_wire(cls: type[Message], data: st.DataObject) -> None:
    message = data.draw(MESSAGES[cls])
    wire = msgpack.unpackb(message.encode(), raw=False)
    assert MINIMUM_FIELDS[cls] <= set(wire)
    assert wire["v"] == 1


@given(link_message, st.data())
@settings(max_examples=300, deadline=None)
def test_a_sim_link_datagram_is_its_fixed_layout_or_refused(message: Message,
                                                          data: st.DataObject) -> None:
    wire = message.encode()
    cls = type(message)
    assert cls.decode(wire) == message
    cut = data.draw(st.integers(0, len(wire) - 1))
    with pytest.raises(SchemaError, match=f"^{cls.NAME}"):
        cls.decode(wire[:cut])  # any truncation
    with pytest.raises(SchemaError, match="is not a sim-link"):
        cls.decode(bytes([LINK_VERSION + 1]) + wire[1:])  # another layout's version
    other = SensorFrame if cls is ActuatorCommand else ActuatorCommand
    with pytest.raises(SchemaError, match="is not a sim-link"):
        other.decode(wire)  # a frame is not a command, nor the other way round


def test_a_command_with_a_current_that_is_not_finite_is_refused() -> None:
    wire = ActuatorCommand(id="m", seq=1, current=1.0).encode()
    bad = wire[:-17] + struct.pack("<d", math.nan) + wire[-9:]
    with pytest.raises(SchemaError, match=r"ActuatorCommand\.current: must be a finite"):
        ActuatorCommand.decode(bad)


def test_a_generated_decoder_names_its_message_in_a_traceback() -> None:
    """The decoders are generated code: a traceback through one names the message it decodes
    and shows its line, not ``<string>``."""
    import traceback

    import msgpack

    from schemas.errors import SchemaError
    from schemas.messages import ModuleState

    bad = msgpack.packb({"v": 1, "id": "left-up", "seq": "one"})
    with pytest.raises(SchemaError) as raised:
        ModuleState.decode(bad)
    frames = traceback.extract_tb(raised.value.__traceback__)
    generated = [f for f in frames if f.filename == "<codec ModuleState>"]
    assert generated and generated[0].line, [f.filename for f in frames]
