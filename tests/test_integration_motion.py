"""Moving the payload on the multi-process four-module rig: the CLI's goto, path and jog,
bad commands over the wire, a killed jog client, and the teleop screen through a
pseudo-terminal. Every wait is bounded; positions are the sim's true pose."""

from __future__ import annotations

import os
import pty
import select
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from co3mandr.rig.launch import child_env
from schemas import keys
from schemas.messages import OperatorCommand, OperatorReply
from tests.support.commands import SCRIPT, cli, until
from tests.support.rigs import PAPER_RIG, ROOT
from tests.support.running import RunningRig

pytestmark = pytest.mark.integration

ALL = ("left-up", "left-low", "right-up", "right-low")


@pytest.fixture
def rig(sim_rig: RunningRig) -> RunningRig:
    """The session's plain rig on the sim's clock (motion is judged on the rig's own time,
    whatever this machine's speed), reset to its hold before each test."""
    return sim_rig


def client_args(rig: RunningRig) -> list[str]:
    return ["--rig", str(PAPER_RIG), "--connect", rig.procs.hub]


def speed(rig: RunningRig) -> float:
    pose = rig.observer.pose()
    return float(np.linalg.norm(pose.velocity)) if pose is not None else float("inf")


def query(rig: RunningRig, name: str, payload: bytes) -> OperatorReply:
    replies = rig.bus.query(keys.coordinator_cmd(rig.rig.name, name), payload, timeout=3.0)
    assert replies, f"no reply to {name}"
    return OperatorReply.decode(replies[0])


async def test_goto_waits_until_the_payload_arrives(rig: RunningRig) -> None:
    assert await rig.until(lambda: rig.settled(ALL, 0.02), 60.0), rig.where()
    out = cli("coordinator", "goto", "0.4", "0", "1.2", "--speed", "0.2", "--wait",
              *client_args(rig), timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "arrived" in out.stdout and "position error" in out.stdout
    # the coordinator's estimate is within its tolerance; the truth within 2 cm of the goal
    assert np.linalg.norm(rig.position() - [0.4, 0.0, 1.2]) < 0.02, rig.where()


async def test_bad_commands_over_the_wire_change_nothing(rig: RunningRig) -> None:
    before = rig.fresh_status()
    assert before is not None
    out = cli("coordinator", "goto", "9", "0", "1", "--wait", *client_args(rig), timeout=60)
    assert out.returncode == 1 and "refused" in out.stderr and "workspace box" in out.stderr
    reply = query(rig, "goto", OperatorCommand("goto", {"position": [0.1, 0.0]}).encode())
    assert not reply.ok and "list of 3 numbers" in reply.message
    reply = query(rig, "jog", b"\x93not a map")
    assert not reply.ok
    reply = query(rig, "dance", OperatorCommand("dance").encode())
    assert not reply.ok and "unknown command" in reply.message
    after = rig.fresh_status()
    assert after is not None and after.motion == before.motion  # nothing started
    # move stays a synonym of goto; its reply carries the time it expects to take (10 cm
    # from the hold pose, where the rig's reset leaves the payload)
    reply = query(rig, "move", OperatorCommand("move", {"position": [0.1, 0.0, 1.0]}).encode())
    assert reply.ok and reply.data["source"] == "goto" and reply.data["duration_s"] > 0.0


async def test_a_square_path_is_followed_to_its_end(rig: RunningRig) -> None:
    out = cli("coordinator", "goto", "0", "0", "1", "--wait", *client_args(rig), timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    out = cli("coordinator", "path", "--square", "0.4", "--wait", *client_args(rig),
              timeout=180)
    assert out.returncode == 0, out.stdout + out.stderr
    # a square centred on the start ends at its first corner
    assert np.linalg.norm(rig.position() - [-0.2, 0.0, 0.8]) < 0.02, rig.where()


async def test_a_jog_stops_when_its_client_is_killed(rig: RunningRig) -> None:
    start = rig.position()
    command = [str(SCRIPT) if SCRIPT.exists() else sys.executable, "coordinator", "jog", "0",
               "0", "0.1", "--seconds", "60", *client_args(rig)]
    if not SCRIPT.exists():
        command[1:1] = ["-m", "co3mandr"]
    jog = subprocess.Popen(command, cwd=ROOT, env=child_env(), stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    try:
        assert await rig.until(lambda: rig.position()[2] - start[2] > 0.05, 20.0), \
            rig.where()
        jog.kill()
        jog.wait(timeout=10)
        killed_z = rig.position()[2]
        # the jog's 300 ms ttl, then braking from 0.1 m/s at 0.5 m/s^2: still within 1 s
        assert await rig.until(lambda: speed(rig) < 0.01, 3.0), rig.where()
        assert rig.position()[2] - killed_z < 0.06
        z = rig.position()[2]
        await rig.elapse(1.0)
        assert abs(rig.position()[2] - z) < 0.01  # it holds
    finally:
        if jog.poll() is None:
            jog.kill()
            jog.wait(timeout=10)
    out = cli("coordinator", "goto", "0", "0", "1", "--wait", *client_args(rig), timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr


async def test_teleop_moves_while_a_key_is_held_and_stops_on_release(rig: RunningRig) -> None:
    master, slave = pty.openpty()
    command = [str(SCRIPT)] if SCRIPT.exists() else [sys.executable, "-m", "co3mandr"]
    process = subprocess.Popen([*command, "teleop", *client_args(rig), "--duration", "120"],
                               stdin=slave, stdout=slave, stderr=slave, cwd=ROOT,
                               env={**child_env(), "TERM": "xterm", "COLUMNS": "100",
                                    "LINES": "30"}, close_fds=True)
    os.close(slave)
    screen = bytearray()
    done = threading.Event()

    def drain() -> None:  # the screen must be read, or the child blocks on a full pty
        for _ in range(100000):
            if done.is_set():
                return
            ready, _, _ = select.select([master], [], [], 0.1)
            if ready:
                try:
                    screen.extend(os.read(master, 65536))
                except OSError:
                    return

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    try:
        assert await until(lambda: b"teleop" in screen, timeout=20.0), bytes(screen[-2000:])
        start = rig.position()
        for _ in range(600):  # an up arrow held (the terminal repeats it every 50 ms) until
            os.write(master, b"\x1b[A")  # the payload rose 4 cm: 0.4 s at the jog's 0.1 m/s
            time.sleep(0.05)  # of the rig's time, 2 s of the wall's at real time
            if rig.position()[2] - start[2] > 0.04:
                break
        assert rig.position()[2] - start[2] > 0.04, rig.where()
        released_z = rig.position()[2]
        assert await rig.until(lambda: speed(rig) < 0.01, 5.0), rig.where()
        assert rig.position()[2] - released_z < 0.08
        assert b"jogging" in screen
        os.write(master, b"q")
        assert process.wait(timeout=20) == 0
    finally:
        done.set()
        if process.poll() is None:
            process.send_signal(signal.SIGKILL)
            process.wait(timeout=10)
        reader.join(timeout=5)
        os.close(master)
    out = cli("coordinator", "goto", "0", "0", "1", "--wait", *client_args(rig), timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr


async def test_amplify_and_hold_over_the_cli(rig: RunningRig) -> None:
    out = cli("coordinator", "goto", "0", "0", "1", "--wait", *client_args(rig), timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr  # at rest where the others left it
    out = cli("coordinator", "amplify", "--mass", "20", "--damping", "200", *client_args(rig))
    assert out.returncode == 0 and "amplification on" in out.stdout, out.stdout + out.stderr
    assert await rig.until(lambda: (s := rig.fresh_status()) is not None
                           and s.source == "amplify", 5.0)
    origin = rig.position()
    await rig.elapse(2.0)  # nobody pushes: it stays
    assert np.linalg.norm(rig.position() - origin) < 0.01
    out = cli("coordinator", "hold", *client_args(rig))
    assert out.returncode == 0 and "holding" in out.stdout
    out = cli("coordinator", "stop", *client_args(rig))
    assert out.returncode == 0 and "stopping" in out.stdout
