"""deploy/: the zenoh configurations parse, the router routes, and the launcher's mesh lets
an outside client see the rig (covered in test_integration)."""

from __future__ import annotations

import json
import subprocess
import sys
import threading

import pytest

from co3mandr.rig.launch import child_env, free_port
from runtime.session import LEASE_MS, endpoint, session_settings
from tests.support.rigs import ROOT

ZENOH = ROOT / "deploy" / "zenoh"


@pytest.mark.parametrize("name", ["local.json5", "lan-peer.json5", "lan-router.json5",
                                  "lan-peer-tls.json5", "lan-router-tls.json5"])
def test_zenoh_configurations_parse_with_scouting_off_and_short_lease(name: str) -> None:
    import zenoh

    text = (ZENOH / name).read_text()
    zenoh.Config.from_json5(text)  # raises on a bad file
    assert "multicast: { enabled: false }" in text
    assert f"lease: {LEASE_MS}" in text


def test_session_settings_refuse_a_long_lease() -> None:
    with pytest.raises(ValueError, match="lease"):
        session_settings(lease_ms=5000)
    settings = session_settings([endpoint(7447)])
    assert settings["scouting"]["multicast"]["enabled"] is False
    assert json.loads(json.dumps(settings)) == settings


def test_service_units_name_the_commands() -> None:
    agent = (ROOT / "deploy" / "systemd" / "co3mandr-agent@.service").read_text()
    assert "co3mandr agent --rig" in agent and "--module %i" in agent
    coordinator = (ROOT / "deploy" / "systemd" / "co3mandr-coordinator.service").read_text()
    assert "co3mandr coordinator run" in coordinator


@pytest.mark.integration
def test_router_routes_between_clients() -> None:
    import zenoh

    port = free_port()
    router = subprocess.Popen(
        [sys.executable, "-m", "co3mandr", "router", "--listen", endpoint(port),
         "--duration", "30"], cwd=ROOT, env=child_env(), stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT)
    try:
        assert router.stdout is not None
        line = router.stdout.readline()  # it says so once it listens (bounded: --duration)
        assert b"zenoh router listening" in line, line
        config = json.dumps(session_settings([], [endpoint(port)], mode="client"))
        sub_session = zenoh.open(zenoh.Config.from_json5(config))
        pub_session = zenoh.open(zenoh.Config.from_json5(config))
        got = threading.Event()
        sub = sub_session.declare_subscriber("co3mandr/test/estop", lambda _s: got.set())
        for _ in range(50):  # until the subscription has reached the router: 5 s at most
            pub_session.put("co3mandr/test/estop", b"x")
            if got.wait(0.1):
                break
        sub.undeclare()
        pub_session.close()
        sub_session.close()
        assert got.is_set(), "a client's message did not reach the other client"
    finally:
        router.terminate()
        router.wait(timeout=15)
    assert router.returncode == 0




@pytest.mark.integration
def test_realtime_says_what_it_could_not_do(monkeypatch: pytest.MonkeyPatch) -> None:
    import ctypes
    import os

    from runtime.realtime import enable_realtime

    def refuse(*_args: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    class NoLibc:
        def mlockall(self, _flags: int) -> int:
            return -1

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(ctypes, "CDLL", lambda *_a, **_k: NoLibc())
    warnings = enable_realtime()
    assert len(warnings) == 2
    assert "SCHED_RR" in warnings[0] and "not permitted" in warnings[0]
    assert "mlockall failed" in warnings[1]
