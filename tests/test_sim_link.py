"""The simulated hardware bus: the sim's link and the agents' ``sim`` backend, over real UDP
sockets on 127.0.0.1, with the link found through the sim's answer on zenoh."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator

import pytest

from agents.core import Command
from agents.hardware import HARDWARE, create
from co3mandr.rig.launch import free_port
from runtime.bridge import Bridge, open_bridge
from runtime.session import endpoint, parse_endpoint
from schemas import keys
from schemas.link import ActuatorCommand, SensorFrame, SimLink
from schemas.rig import Rig
from sim.service import Link


@pytest.fixture
def bridge() -> Iterator[Bridge]:
    b = open_bridge([endpoint(free_port())], [])
    yield b
    b.close()


def _frame(module_id: str, seq: int) -> bytes:
    return SensorFrame(id=module_id, seq=seq, t=seq * 1e-3, load_cell=50.0, yaw=0.0,
                       pitch=0.5, drum_angle=10.0, drum_speed=0.0, current=1.0).encode()


def test_endpoints_parse_or_say_what_is_wrong() -> None:
    assert parse_endpoint("udp/127.0.0.1:7500") == ("127.0.0.1", 7500)
    for bad in ("tcp/127.0.0.1:7500", "udp/127.0.0.1", "udp/:80", "udp/h:99999"):
        with pytest.raises(ValueError, match="is not an endpoint like udp/"):
            parse_endpoint(bad)


def test_an_agent_finds_the_sim_attaches_and_steps_on_its_frames(paper_rig: Rig,
                                                                 bridge: Bridge) -> None:
    link = Link("udp/127.0.0.1:0", bridge, paper_rig)
    bridge.answer(keys.sim_link(paper_rig.name), SimLink(endpoint=link.endpoint).encode())
    spec = paper_rig.module("left-up")
    hardware = create("sim", paper_rig, spec, bridge)  # no link option: ask the sim
    hardware.open()
    try:
        commands: list[ActuatorCommand] = []
        for seq in range(1, 400):  # bounded: the query, the attach, then frames
            assert hardware.read(0.005) is None or seq > 1
            commands += link.receive()
            if "left-up" in link.peers:
                break
        assert "left-up" in link.peers, "the agent never attached"
        assert commands == []  # the attach (seq 0) commands nothing
        link.send("left-up", _frame("left-up", 1))
        frame = hardware.read(1.0)
        assert frame is not None and frame.load_cell == 50.0 and frame.t == pytest.approx(1e-3)
        hardware.write(Command(current=2.5, brake=False))
        for _ in range(100):
            commands += link.receive()
            if commands:
                break
            time.sleep(0.01)
        assert [(c.id, c.seq, c.current, c.brake) for c in commands] == \
            [("left-up", 1, 2.5, False)]
        # garbage and another module's frame are counted, never stepped on
        before = bridge.invalid
        link.send("left-up", b"\x00garbage")
        link.send("left-up", _frame("right-up", 2))
        assert hardware.read(0.5) is None and hardware.read(0.5) is None
        assert bridge.invalid == before + 2
    finally:
        hardware.close()
        link.close()


def _received(link: Link, datagrams: list[bytes]) -> list[ActuatorCommand]:
    """What the sim's link takes of ``datagrams`` (sent to it), once the first command is in
    (bounded: 1 s); the link is closed."""
    host, port = parse_endpoint(link.endpoint)
    got: list[ActuatorCommand] = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for data in datagrams:
            s.sendto(data, (host, port))
        for _ in range(100):
            got += link.receive()
            if got:
                break
            time.sleep(0.01)
    link.close()
    return got


def test_the_sim_counts_bad_datagrams_and_unknown_modules(paper_rig: Rig,
                                                          bridge: Bridge) -> None:
    link = Link("udp/127.0.0.1:0", bridge, paper_rig)
    got = _received(link, [b"not msgpack \xc1",
                           ActuatorCommand(id="nobody", seq=1, current=1.0).encode(),
                           ActuatorCommand(id="left-low", seq=3, current=1.0).encode()])
    assert [c.id for c in got] == ["left-low"] and bridge.invalid == 2
    assert "nobody" not in link.peers


def test_a_lockstep_answer_alone_attaches_nothing(paper_rig: Rig, bridge: Bridge) -> None:
    """An emulated CAN module's answer on the sim's clock (seq 0 with a frame_seq): it comes
    out for the lockstep, but its sender gets no frames (its sensors are on its CAN bus)."""
    link = Link("udp/127.0.0.1:0", bridge, paper_rig)
    got = _received(link, [ActuatorCommand(id="left-low", seq=0, current=0.0,
                                           frame_seq=7).encode()])
    assert [(c.id, c.seq, c.frame_seq) for c in got] == [("left-low", 0, 7)]
    assert "left-low" not in link.peers


def test_a_bad_link_option_is_a_clear_error(paper_rig: Rig, bridge: Bridge) -> None:
    with pytest.raises(ValueError, match="is not an endpoint like udp/"):
        create("sim", paper_rig, paper_rig.module("left-up"), bridge, {"link": "udp/nowhere"})
    with pytest.raises(ValueError, match="module left-up: unknown hardware backend 'can9'"):
        create("can9", paper_rig, paper_rig.module("left-up"), bridge)
    assert "sim" in HARDWARE.names()
