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

import json
import os
from collections.abc import Sequence
from typing import Any

LEASE_MS = 1000
ZENOH_RUNTIME = ("(rx: (handover: app), net: (handover: app), acc: (handover: app), "
                 "app: (worker_threads: 1), tx: (worker_threads: 1))")
"""zenoh's runtime with one worker thread: must be in the environment before the process
starts (an empty value makes ``zenoh.open`` panic). CPU follows thread wake-ups, not
arithmetic: this roughly halves a rig's CPU on two cores."""


class SessionError(RuntimeError):
    """A zenoh session that cannot be opened: says which endpoint and why."""


def endpoint(port: int, host: str = "127.0.0.1") -> str:
    """A zenoh TCP locator."""
    if not 0 < port < 65536:
        raise ValueError(f"port {port} is outside 1..65535")
    return f"tcp/{host}:{port}"


def session_settings(listen: Sequence[str] = (), connect: Sequence[str] = (),
                     mode: str = "peer", lease_ms: int = LEASE_MS) -> dict[str, Any]:
    """The settings of one process's session, as a zenoh JSON5 configuration map."""
    if mode not in ("peer", "client", "router"):
        raise ValueError(f"zenoh mode must be peer, client or router, got {mode!r}")
    if not 0 < lease_ms <= LEASE_MS:
        raise ValueError(f"lease must be in 1..{LEASE_MS} ms, got {lease_ms}")
    return {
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


def open_session(listen: Sequence[str] = (), connect: Sequence[str] = (), mode: str = "peer",
                 config_file: str | None = None) -> Any:
    """Open a zenoh session: from a JSON5 file if given (deploy/zenoh/*.json5), otherwise
    from :func:`session_settings`; explicit ``listen``/``connect`` override the file's."""
    import zenoh

    os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)  # effective only in a fresh process
    if config_file:
        config = zenoh.Config.from_file(config_file)
        if listen:
            config.insert_json5("listen/endpoints", json.dumps(list(listen)))
        if connect:
            config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    else:
        config = zenoh.Config.from_json5(json.dumps(session_settings(listen, connect, mode)))
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        text = str(exc)
        where = ", ".join(listen) or config_file or "the configured endpoints"
        if "Address already in use" in text:
            raise SessionError(f"cannot listen on {where}: the address is already in use "
                               "(another rig? pass another --port or --listen)") from None
        raise SessionError(f"cannot open a zenoh session (listen {list(listen)}, connect "
                           f"{list(connect)}): {text.split(' at /')[0]}") from None


def enable_realtime(priority: int = 80) -> list[str]:
    """Real-time scheduling at ``priority`` and locked memory, where the system permits (as
    ros2_control's controller manager does); returns a warning per thing it could not do.
    Call it before ``open_session``: zenoh's threads inherit the policy.

    SCHED_RR rather than SCHED_FIFO: a rig's processes and threads run at one priority, and
    under FIFO one of them runs until it blocks, so on a busy two-core machine the others
    starved for seconds (measured); RR shares the CPU between them. Never busy-wait in a
    process that runs with it."""
    import ctypes
    import ctypes.util

    warnings = []
    try:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        warnings.append(f"SCHED_RR priority {priority} not permitted ({exc.strerror}); "
                        "running with normal scheduling (grant CAP_SYS_NICE or an rtprio limit)")
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        mcl_current, mcl_future = 1, 2
        if libc.mlockall(mcl_current | mcl_future) != 0:
            err = ctypes.get_errno()
            warnings.append(f"mlockall failed ({os.strerror(err)}); memory may be paged "
                            "(raise the memlock limit)")
    except OSError as exc:
        warnings.append(f"mlockall unavailable ({exc})")
    return warnings
