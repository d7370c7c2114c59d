"""Opening a zenoh session with the rig's settings (:mod:`schemas.session`)."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from schemas.session import ZENOH_RUNTIME, session_settings

if TYPE_CHECKING:
    from schemas.security import Security


QUIC_SESSIONS: set[int] = set()
"""The sessions on QUIC links (by ``id``): their close is bounded (``Bridge.close``)."""


class SessionError(RuntimeError):
    """A zenoh session that cannot be opened: says which endpoint and why."""


def open_session(listen: Sequence[str] = (), connect: Sequence[str] = (), mode: str = "peer",
                 config_file: str | None = None, security: Security | None = None) -> Any:
    """Open a zenoh session: from a JSON5 file if given (deploy/zenoh/*.json5), otherwise
    from :func:`session_settings`; explicit ``listen``/``connect`` override the file's.
    ``security``: TLS with this role's certificate and the rig's access control (over a
    file's own)."""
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
    try:
        session = zenoh.open(config)
        if any(e.startswith("quic/") for e in [*_endpoints(config, "listen"),
                                              *_endpoints(config, "connect")]):
            QUIC_SESSIONS.add(id(session))
        return session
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
