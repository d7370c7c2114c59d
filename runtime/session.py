"""Zenoh sessions of a rig's processes: their settings, and opening them.

Peer mode with explicit endpoints; multicast scouting off (a rig never floods a network it was
not asked to use); gossip scouting on, so that peers that know one endpoint find every other
peer listening on the same network and form a full mesh (a peer does not forward other peers'
messages). ``transport/link/tx/lease`` is at most 1000 ms, so a frozen peer is declared gone
within about a second; a killed one goes at once (its links close).

``transport/unicast/lowlatency`` stays off (the first design had it on). With it on, a publisher
writes to each link from its own thread, and that write blocked for seconds while the link to a
SIGKILLed peer was torn down (seen here: the sim's stepping thread stalled, so every module lost
its frames and faulted); the batching transport hands writes to zenoh's tx thread instead.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import os
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from runtime.security import Security

LEASE_MS = 1000
ZENOH_RUNTIME = ("(rx: (handover: app), net: (handover: app), acc: (handover: app), "
                 "tx: (handover: app), app: (worker_threads: 1))")
"""zenoh's runtime on one worker thread (transmission included): must be in the environment
before the process starts (an empty value makes ``zenoh.open`` panic). CPU follows thread
wake-ups, not arithmetic: an echo process at 1 kHz in and 1.5 kHz out took 10.4 % of a core
with this, 13.3 % with a separate tx thread and 14.5 % with zenoh's default runtime."""


def endpoint(port: int, host: str = "127.0.0.1", protocol: str = "tcp") -> str:
    """A locator ``protocol/host:port`` (zenoh's TCP, or the sim link's UDP)."""
    if not 0 < port < 65536:
        raise ValueError(f"port {port} is outside 1..65535")
    return f"{protocol}/{host}:{port}"


def parse_endpoint(text: str, protocol: str = "udp") -> tuple[str, int]:
    """``(host, port)`` of a locator ``protocol/host:port``; ValueError saying what is wrong."""
    prefix = f"{protocol}/"
    host, sep, port = text.removeprefix(prefix).rpartition(":")
    if not text.startswith(prefix) or not sep or not host or not port.isdigit() \
            or not 0 <= int(port) < 65536:
        raise ValueError(f"{text!r} is not an endpoint like {protocol}/127.0.0.1:7500")
    return host, int(port)


def session_settings(listen: Sequence[str] = (), connect: Sequence[str] = (),
                     mode: str = "peer", lease_ms: int = LEASE_MS,
                     security: Security | None = None) -> dict[str, Any]:
    """The settings of one process's session, as a zenoh JSON5 configuration map; with
    ``security``, TLS only (ValueError for another endpoint) and the rig's access control."""
    if mode not in ("peer", "client", "router"):
        raise ValueError(f"zenoh mode must be peer, client or router, got {mode!r}")
    if not 0 < lease_ms <= LEASE_MS:
        raise ValueError(f"lease must be in 1..{LEASE_MS} ms, got {lease_ms}")
    settings = {
        "mode": mode,
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False},
                     "gossip": {"enabled": True, "multihop": True}},
        "transport": {
            "link": {"tx": {"lease": lease_ms, "keep_alive": 4}},
            "unicast": {"lowlatency": False, "qos": {"enabled": False}},
        },
    }
    if security is not None:
        security.check([*listen, *connect])
        settings["transport"]["link"]["tls"] = security.tls()  # type: ignore[index]
        settings["access_control"] = security.access_control()
    return settings


log = logging.getLogger("co3mandr.session")
PLAIN_WARNING = ("a plain (not --tls) rig session listens on {where}, beyond this machine: "
                 "anyone who reaches it can put a fresh setpoint or an e-stop (docs/design.md, "
                 "Modes and safety); run the rig with --tls")


def beyond_loopback(endpoints: Sequence[str]) -> list[str]:
    """The endpoints among ``endpoints`` whose host is not a loopback address."""
    out = []
    for e in endpoints:
        host = e.split("/", 1)[-1].rsplit(":", 1)[0].strip("[]")
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError:
            loopback = host == "localhost"
        if not loopback:
            out.append(e)
    return out


class SessionError(RuntimeError):
    """A zenoh session that cannot be opened: says which endpoint and why."""


def open_session(listen: Sequence[str] = (), connect: Sequence[str] = (), mode: str = "peer",
                 config_file: str | None = None, security: Security | None = None) -> Any:
    """Open a zenoh session: from a JSON5 file if given (deploy/zenoh/*.json5), otherwise
    from :func:`session_settings`; explicit ``listen``/``connect`` override the file's.
    ``security``: TLS with this role's certificate and the rig's access control (over a
    file's own)."""
    return open_session_with_quic(listen, connect, mode, config_file, security)[0]


def open_session_with_quic(listen: Sequence[str] = (), connect: Sequence[str] = (),
                    mode: str = "peer", config_file: str | None = None,
                    security: Security | None = None) -> tuple[Any, bool]:
    """:func:`open_session`, and whether any of its links is QUIC (whose close must be
    bounded: see :meth:`runtime.bridge.Bridge.close`)."""
    import zenoh

    os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)  # effective only in a fresh process
    if config_file:
        config = zenoh.Config.from_file(config_file)
        if listen:
            config.insert_json5("listen/endpoints", json.dumps(list(listen)))
        if connect:
            config.insert_json5("connect/endpoints", json.dumps(list(connect)))
        if security is not None:
            security.check([*_endpoints(config, "listen"), *_endpoints(config, "connect")])
            config.insert_json5("transport/link/tls", json.dumps(security.tls()))
            config.insert_json5("access_control", json.dumps(security.access_control()))
    else:
        config = zenoh.Config.from_json5(json.dumps(
            session_settings(listen, connect, mode, security=security)))
    exposed = beyond_loopback(_endpoints(config, "listen"))
    if security is None and exposed:
        log.warning(PLAIN_WARNING.format(where=", ".join(exposed)))
    try:
        session = zenoh.open(config)
        return session, any(e.startswith("quic/") for e in [*_endpoints(config, "listen"),
                                                            *_endpoints(config, "connect")])
    except zenoh.ZError as exc:
        text = str(exc)
        where = ", ".join(listen) or config_file or "the configured endpoints"
        if "Address already in use" in text:
            raise SessionError(f"cannot listen on {where}: the address is already in use "
                               "(another rig? pass another --port or --listen)") from None
        raise SessionError(f"cannot open a zenoh session (listen {list(listen)}, connect "
                           f"{list(connect)}): {text.split(' at /')[0]}") from None


def _endpoints(config: Any, which: str) -> list[str]:
    """A configuration's listen or connect endpoints (a list, or a list per mode)."""
    value = json.loads(config.get_json(f"{which}/endpoints"))
    return [e for v in value.values() for e in v] if isinstance(value, dict) else list(value)
