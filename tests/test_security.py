"""A secured rig (issue 10 §2): zenoh's TLS with mutual authentication, and access control by
the certificates' common names. The pure parts (the grants, the settings) directly; then a
multi-process rig started with certificates from ``co3mandr certs make``: it lifts and holds;
a client without a valid certificate cannot connect; ``observer``'s or a module's certificate
cannot put a setpoint, an e-stop or a command (the module never sees them, the payload does
not move); ``operator`` commands it."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from co3mandr.bringup.certs import make_certs
from co3mandr.rig.client import ClientError, RigClient
from coordinator.estimator import POINT_SIGMA
from runtime.bridge import Bridge, open_bridge
from runtime.security import Security, access_control, agent_role, grants, roles
from runtime.session import SessionError, endpoint, open_session, session_settings
from schemas import keys
from schemas.messages import EStop, ModuleMode, ModuleState, TensionSetpoint
from schemas.rig import Rig
from tests.support.commands import cli, until
from tests.support.rigs import PAPER_RIG
from tests.support.running import RunningRig, start_rig, stop_rig

ALL = ("left-up", "left-low", "right-up", "right-low")


# --------------------------------------------------------------------------- pure


def _allowed(rig: Rig, role: str, message: str, key: str) -> bool:
    """Whether the rig's access control lets ``role`` send ``message`` on ``key`` (a concrete
    key: the grants' ``*`` and ``**`` matched as zenoh does)."""
    import re

    control = access_control(rig)
    policy = next(p for p in control["policies"] if p["subjects"] == [role])
    rules = {r["id"]: r for r in control["rules"]}
    for rule in (rules[i] for i in policy["rules"]):
        if message not in rule["messages"] or "ingress" not in rule["flows"]:
            continue
        for expr in rule["key_exprs"]:
            pattern = re.escape(expr).replace(r"\*\*", ".*").replace(r"\*", "[^/]+")
            if re.fullmatch(pattern, key):
                return True
    return False


def test_each_role_sends_only_what_it_must(paper_rig: Rig) -> None:
    k = "co3mandr/paper-planar4"
    assert _allowed(paper_rig, "coordinator", "put", f"{k}/module/left-up/setpoint")
    assert _allowed(paper_rig, "coordinator", "reply", f"{k}/coordinator/cmd/goto")
    assert _allowed(paper_rig, "module-left-up", "put", f"{k}/module/left-up/state")
    assert not _allowed(paper_rig, "module-left-up", "put", f"{k}/module/right-up/state")
    assert not _allowed(paper_rig, "module-left-up", "put", f"{k}/module/left-up/setpoint")
    assert _allowed(paper_rig, "module-left-up", "declare_subscriber",
                    f"{k}/module/left-up/setpoint")
    assert not _allowed(paper_rig, "module-left-up", "declare_subscriber",
                        f"{k}/module/right-up/setpoint")
    assert not _allowed(paper_rig, "module-left-up", "liveliness_token",
                        f"{k}/alive/coordinator/5")
    for role in ("observer", "operator"):
        assert _allowed(paper_rig, role, "declare_subscriber", f"{k}/coordinator/status")
        assert not _allowed(paper_rig, role, "put", f"{k}/module/left-up/setpoint")
    assert not _allowed(paper_rig, "observer", "query", f"{k}/coordinator/cmd/goto")
    assert not _allowed(paper_rig, "observer", "put", f"{k}/estop")
    assert _allowed(paper_rig, "operator", "query", f"{k}/coordinator/cmd/goto")
    assert _allowed(paper_rig, "operator", "put", f"{k}/estop")
    assert not _allowed(paper_rig, "sim", "put", f"{k}/module/left-up/setpoint")
    assert _allowed(paper_rig, "sim", "put", f"{k}/sim/payload/pose")
    assert not _allowed(paper_rig, "router", "put", "co3mandr/another-rig/estop")
    control = access_control(paper_rig)
    assert control["enabled"] and control["default_permission"] == "deny"
    assert {s["id"] for s in control["subjects"]} == set(roles(paper_rig))


def test_a_module_computer_presents_its_computer_certificate(paper_rig: Rig) -> None:
    import dataclasses

    stack = dataclasses.replace(paper_rig, modules=tuple(
        dataclasses.replace(m, computer="left" if m.id.startswith("left") else "")
        for m in paper_rig.modules))
    assert "computer-left" in roles(stack) and "computer-left" not in roles(paper_rig)
    assert agent_role(stack, ["left-up"]) == "module-left-up"
    assert agent_role(stack, ["left-up", "left-low"]) == "computer-left"
    computer = grants(stack, "computer-left")
    assert len(computer) == 1 + 2 * len(grants(stack, "module-left-up"))
    assert (("put",), ("computer/left/states",)) in computer  # its batch of states only
    assert not any("computer/right" in e for _, exprs in computer for e in exprs)
    assert any("computer/left/setpoints" in exprs for _, exprs in
               grants(stack, "module-left-up"))  # a lone module of it takes its batches
    with pytest.raises(ValueError, match="not the modules of one `computer`"):
        agent_role(stack, ["left-up", "right-up"])
    with pytest.raises(KeyError, match="no role 'module-nope'"):
        grants(stack, "module-nope")


def test_security_says_what_is_missing_and_refuses_plain_tcp(paper_rig: Rig,
                                                              tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"no ca\.pem"):
        Security(tmp_path, "operator", paper_rig)
    make_certs(paper_rig, tmp_path)
    with pytest.raises(KeyError, match="no role 'pilot'"):
        Security(tmp_path, "pilot", paper_rig)
    security = Security(tmp_path, "operator", paper_rig)
    settings = session_settings(["tls/127.0.0.1:7447"], [], security=security)
    tls = settings["transport"]["link"]["tls"]
    assert tls["enable_mtls"] and tls["connect_certificate"].endswith("operator.pem")
    assert settings["access_control"]["enabled"]
    with pytest.raises(ValueError, match=r"'tcp/127\.0\.0\.1:7447' is not tls/HOST:PORT or quic"):
        session_settings([], ["tcp/127.0.0.1:7447"], security=security)


# --------------------------------------------------------------------------- secured rig


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory, paper_rig: Rig) -> Path:
    out = tmp_path_factory.mktemp("tls")
    done = cli("certs", "make", "--rig", str(PAPER_RIG), "--out", str(out))
    assert done.returncode == 0, done.stderr
    return out


@pytest.fixture(scope="module", params=["quic", "tls"])
def secured_rig(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory,
                certs: Path) -> Iterator[RunningRig]:
    rig = start_rig(tmp_path_factory.mktemp("secured"), ALL, tls=certs,
                    transport=request.param, clock="sim")  # judged on what it lets through,
    # not on its timing (on the wall clock a loaded machine's false "cable: broken" put a
    # module out for the tests after it)
    yield rig
    stop_rig(rig)


def _as(rig: RunningRig, certs: Path, role: str) -> Bridge:
    """An outside client on the secured rig's hub, presenting ``role``'s certificate."""
    return open_bridge([], [rig.procs.hub], mode="client",
                               security=Security(certs, role, rig.rig))


@pytest.mark.integration
async def test_the_secured_rig_lifts_and_holds(secured_rig: RunningRig, certs: Path) -> None:
    assert secured_rig.procs.hub.startswith(("quic/", "tls/"))
    assert await secured_rig.until(lambda: secured_rig.settled(ALL, 0.01), 40.0), \
        secured_rig.where()
    out = cli("coordinator", "status", "--rig", str(PAPER_RIG), "--tls", str(certs),
              "--connect", secured_rig.procs.hub, timeout=60)
    assert out.returncode == 0 and out.stdout.startswith("ACTIVE"), out.stdout + out.stderr


@pytest.mark.integration
async def test_no_valid_certificate_cannot_connect(secured_rig: RunningRig, certs: Path,
                                                   tmp_path: Path) -> None:
    port = int(secured_rig.procs.hub.rpartition(":")[2])
    with pytest.raises(SessionError, match="Unable to connect"):
        open_session([], [endpoint(port)], mode="client")  # plain TCP
    with pytest.raises(SessionError, match="Unable to connect"):
        open_session([], [secured_rig.procs.hub], mode="client")  # TLS, no certificate
    make_certs(secured_rig.rig, tmp_path)  # the same roles, another authority
    with pytest.raises(SessionError, match="Unable to connect"):
        open_session([], [secured_rig.procs.hub], mode="client",
                     security=Security(tmp_path, "operator", secured_rig.rig))
    out = cli("coordinator", "status", "--rig", str(PAPER_RIG), "--connect",
              secured_rig.procs.hub, "--timeout", "2", timeout=60)
    assert out.returncode != 0 and "Unable to connect" in out.stderr + out.stdout


async def _try_to_command(client: Bridge, rig: RunningRig) -> None:
    """Forged setpoints to left-up, an e-stop and a goto, as an outsider would send them."""
    name = rig.rig.name
    setpoints = client.publisher(keys.module_setpoint(name, "left-up"))
    estops = client.publisher(keys.estop(name))
    await asyncio.sleep(0.3)  # the publishers meet the rig
    for k in range(200):
        setpoints.put(TensionSetpoint(id="left-up", seq=10**9 + k, epoch=2**62,
                                      tension=350.0))
        if k % 50 == 0:
            estops.put(EStop(engage=True, source="outsider", reason="test", stamp=time.time()))
        await asyncio.sleep(0.002)


@pytest.mark.integration
async def test_observer_and_module_certificates_cannot_command(secured_rig: RunningRig,
                                                               certs: Path) -> None:
    rig = secured_rig
    assert await rig.until(lambda: rig.settled(ALL, 0.01), 40.0), rig.where()
    origin = rig.position()
    for role in ("observer", "module-right-up"):
        before = rig.observer.latest_state("left-up")
        assert before is not None
        t0 = time.monotonic()
        client = _as(rig, certs, role)
        try:
            await _try_to_command(client, rig)
            with pytest.raises(ClientError, match=f"does not let {role} send it"):
                RigClient(rig.rig.name, [rig.procs.hub], client,
                          Security(certs, role, rig.rig)).command(
                              "goto", {"position": [0.2, 0.0, 1.0]}, timeout=1.0)
        finally:
            client.close()
        await asyncio.sleep(0.3)
        states: list[ModuleState] = [s.message for s in rig.observer.since(  # type: ignore[misc]
            rig.observer.states, t0, "left-up")]
        assert states, rig.where()
        # the module never saw them: not refused by the epoch check, dropped before it
        assert states[-1].rejected == before.rejected, (role, states[-1].reject_reason)
        # it followed the real coordinator throughout (a HOLD: a setpoint late on a loaded
        # machine, never SAFE: no e-stop reached it)
        assert all(s.mode in (ModuleMode.ACTIVE, ModuleMode.HOLD) for s in states), role
        status = rig.fresh_status()
        assert status is not None and status.mode == "ACTIVE" and status.source == "goto", role
        assert rig.worst_excursion(t0, origin) < 0.01, role
    # the control: the coordinator's certificate may put setpoints, so the same forgery
    # reaches the module, whose epoch check refuses it (§1)
    before = rig.observer.latest_state("left-up")
    assert before is not None
    client = _as(rig, certs, "coordinator")
    try:
        await _try_to_command(client, rig)
    finally:
        client.close()
    assert await until(lambda: (s := rig.observer.latest_state("left-up")) is not None
                       and s.rejected > before.rejected + 50, timeout=5.0), rig.where()


@pytest.mark.integration
async def test_operator_commands_the_secured_rig(secured_rig: RunningRig, certs: Path) -> None:
    rig = secured_rig
    assert await rig.until(lambda: rig.settled(ALL, 0.01), 40.0), rig.where()
    target = rig.target + np.array([0.1, 0.0, 0.0])
    out = cli("coordinator", "goto", *map(str, target), "--wait", "--rig", str(PAPER_RIG),
              "--tls", str(certs), "--connect", rig.procs.hub, timeout=90)
    assert out.returncode == 0 and "arrived" in out.stdout, out.stdout + out.stderr
    # arrived: the coordinator's estimate is within its position tolerance; the truth is
    # within that plus the estimate's own error (12-bit cable directions: about 1 cm), as in
    # test_integration_motion
    bound = rig.rig.control.position_tolerance + POINT_SIGMA
    assert float(np.linalg.norm(rig.position() - target)) < bound
    with RigClient(rig.rig.name, [rig.procs.hub],
                   security=Security(certs, "operator", rig.rig)) as client:
        await asyncio.sleep(0.3)
        client.estop(True, "secured test")
        assert await until(lambda: (s := rig.fresh_status()) is not None and s.mode == "SAFE",
                           timeout=5.0), rig.fresh_status()
        client.estop(False, "")
        assert await until(lambda: (s := rig.fresh_status()) is not None
                           and s.mode == "ACTIVE", timeout=20.0), rig.where()
        reply = client.command("goto", {"position": list(rig.target)})
        assert reply.ok, reply.message
    assert await rig.until(lambda: rig.settled(ALL, 0.01), 20.0), rig.where()


@pytest.mark.integration
def test_launch_runs_a_secured_rig(certs: Path, tmp_path: Path) -> None:
    from co3mandr.rig.launch import free_port

    missing = cli("launch", "--rig", str(PAPER_RIG), "--tls", str(tmp_path), "--duration", "1")
    assert missing.returncode != 0 and "no ca.pem" in missing.stderr, missing.stderr
    assert "Traceback" not in missing.stderr
    out = cli("launch", "--rig", str(PAPER_RIG), "--tls", str(certs), "--port",
              str(free_port()), "--clock", "sim", "--duration", "20", timeout=150)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "zenoh endpoint quic/127.0.0.1:" in out.stdout and "secured" in out.stdout
    assert "last status: ACTIVE" in out.stdout


@pytest.mark.integration
def test_the_lan_router_checks_its_clients(certs: Path, paper_rig: Rig) -> None:
    """deploy/zenoh/lan-router-tls.json5 with --tls: an operator's e-stop reaches a
    subscriber through it; an observer's does not."""
    import subprocess
    import sys
    import threading

    from co3mandr.rig.launch import child_env, free_port
    from tests.support.rigs import ROOT

    listen = endpoint(free_port(), protocol="tls")
    router = subprocess.Popen(
        [sys.executable, "-m", "co3mandr", "router", "--config",
         str(ROOT / "deploy" / "zenoh" / "lan-router-tls.json5"), "--listen", listen,
         "--rig", str(PAPER_RIG), "--tls", str(certs), "--duration", "60"],
        cwd=ROOT, env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    sessions = []
    try:
        assert router.stdout is not None
        line = router.stdout.readline()  # it says so once it listens (bounded: --duration)
        assert b"zenoh router listening" in line, line + router.stdout.read()
        key = keys.estop(paper_rig.name)
        heard: list[str] = []
        got = threading.Event()
        watcher, operator, observer = (
            open_session([], [listen], mode="client", security=Security(certs, role, paper_rig))
            for role in ("observer", "operator", "observer"))
        sessions += [watcher, operator, observer]

        def hear(sample: object) -> None:
            heard.append(bytes(sample.payload.to_bytes()).decode())  # type: ignore[attr-defined]
            got.set()

        watcher.declare_subscriber(key, hear)
        for _ in range(50):  # until the subscription has reached the router: 5 s at most
            observer.put(key, b"observer")
            operator.put(key, b"operator")
            if got.wait(0.1):
                break
        time.sleep(0.3)
        assert "operator" in heard and "observer" not in heard, heard
    finally:
        for session in sessions:
            session.close()
        router.terminate()
        router.wait(timeout=15)
    assert router.returncode == 0


def test_a_plain_session_beyond_loopback_is_warned_of(caplog: pytest.LogCaptureFixture,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    import zenoh

    from runtime.session import beyond_loopback

    assert beyond_loopback(["tcp/127.0.0.1:7447", "tcp/localhost:1", "tcp/[::1]:2"]) == []
    assert beyond_loopback(["tcp/0.0.0.0:7447", "tcp/192.168.1.5:7447"]) == [
        "tcp/0.0.0.0:7447", "tcp/192.168.1.5:7447"]
    monkeypatch.setattr(zenoh, "open", lambda config: object())  # nothing is opened
    with caplog.at_level("WARNING", logger="co3mandr.session"):
        open_session(["tcp/127.0.0.1:7447"], [])
        assert caplog.text == ""
        open_session(["tcp/192.168.1.5:7447"], [])
    assert "listens on tcp/192.168.1.5:7447, beyond this machine" in caplog.text
    assert "--tls" in caplog.text
