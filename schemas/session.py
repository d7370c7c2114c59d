"""Zenoh session configuration shared by every process of a rig.

Peer mode with explicit endpoints; multicast scouting off (a rig never floods a network it was
not asked to use); gossip scouting on, so that peers that know one endpoint find every other
peer listening on the same network and form a full mesh (a peer does not forward other peers'
messages). ``transport/link/tx/lease`` is at most 1000 ms, so a frozen peer is declared gone
within about a second; a killed one goes at once (its links close).

Departure from DESIGN.md: ``transport/unicast/lowlatency`` stays off. With it on, a publisher
writes to each link from its own thread, and that write blocked for seconds while the link to a
SIGKILLed peer was torn down (seen here: the sim's stepping thread stalled, so every module lost
its frames and faulted); the batching transport hands writes to zenoh's tx thread instead.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from schemas.security import Security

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
