"""A secured rig: zenoh's TLS transport with mutual authentication, and access control from
the certificates' common names (``co3mandr certs make`` makes them).

Every process of a secured rig presents the certificate of its role and checks every
neighbour's against the rig's certificate authority; plain TCP is refused. Every process
also runs the same access control: what a neighbour may *send* it (``ingress``), by the
neighbour's common name, on the rig's keys; everything it sends out is allowed (``egress``:
a reader gets only what it subscribed to, and a subscription is itself checked on ingress).
A message is checked where it enters the rig: a router or the launcher's hub, which forwards
its clients' messages under its own name, checks them against the client's name first.

Roles (``RULES``):

- ``coordinator``: puts setpoints, mobile bases' orders, status and payload state, holds the
  coordinator token, answers commands, asks modules' info.
- ``module-<id>``: puts only its own state, info and odometry (and its sim base's orders),
  holds only its own token, takes only its own setpoints and base orders (and e-stops; and
  its computer's batch of setpoints, if the rig file gives it one), answers its own info
  and stats queries.
- ``computer-<name>``: the modules of one module computer (the rig file's ``computer``): the
  union of theirs, for one agent process serving them, and its batch of their states (whose
  every state the coordinator checks is one of its modules').
- ``sim``: only the ``sim/`` keys and the motion-capture pose it stands in for.
- ``operator``: coordinator commands, e-stops, fault resets, the simulated operator's push and
  faults, and everything ``observer`` may do.
- ``observer``: subscribes and queries info, stats and status; puts nothing.
- ``router``: the rig's own router (or the launcher's hub): forwards anything, having checked
  it on its own ingress.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from schemas.rig import Rig

SECURE_PROTOCOLS = ("tls/", "quic/")
FIXED_ROLES = ("coordinator", "sim", "operator", "observer", "router")
ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")
READ = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")

Grant = tuple[tuple[str, ...], tuple[str, ...]]
"""What a role may send: the messages, on the key expressions (relative to ``co3mandr/<rig>``)."""


def _module(rig: Rig, module_id: str) -> list[Grant]:
    own = f"module/{module_id}"
    computer = rig.module(module_id).computer
    batches = (f"computer/{computer}/setpoints",) if computer else ()
    sim = f"sim/module/{module_id}"
    return [(("put",), (f"{own}/state", f"{own}/info", f"{own}/odometry", f"{sim}/drive")),
            (("liveliness_token",), (f"alive/module/{module_id}",)),
            (("declare_subscriber",), (f"{own}/setpoint", f"{own}/drive", "estop",
                                       f"{sim}/odometry", *batches)),
            (("declare_liveliness_subscriber", "liveliness_query"), ("alive/coordinator/*",)),
            (("declare_queryable", "reply"), (f"{own}/info", f"{own}/stats",
                                              f"{own}/reset")),
            (("query",), ("sim/link",))]


_OBSERVER: list[Grant] = [(READ, ("**",)),
                          (("query",), ("module/*/info", "module/*/stats", "sim/link",
                                        "sim/stats",
                                        "coordinator/status"))]
RULES: dict[str, list[Grant]] = {
    "coordinator": [(("put",), ("module/*/setpoint", "module/*/drive", "computer/*/setpoints",
                                "payload/state", "coordinator/status", "coordinator/cycle")),
                    (("liveliness_token",), ("alive/coordinator/*",)),
                    (READ, ("**",)),
                    (("declare_queryable", "reply"), ("coordinator/cmd/**",)),
                    (("query",), ("module/*/info",))],
    "sim": [(("put",), ("sim/**", "mocap/pose")),
            (("declare_subscriber",), ("sim/**", "coordinator/cycle",
                                       "module/*/drive")),  # the sim's crew reads its orders
            (("declare_queryable", "reply"), ("sim/**",))],
    "operator": [*_OBSERVER,
                 (("query",), ("coordinator/cmd/**", "module/*/reset")),
                 (("put",), ("estop", "sim/disturbance", "sim/fault"))],
    "observer": _OBSERVER,
    "router": [(ALL_MESSAGES, ("**",))],
}


def roles(rig: Rig) -> list[str]:
    """Every role of the rig: the fixed ones, ``module-<id>`` per module and
    ``computer-<name>`` per module computer of the rig file."""
    computers = sorted({m.computer for m in rig.modules if m.computer})
    return [*FIXED_ROLES, *(f"module-{m}" for m in rig.module_ids),
            *(f"computer-{c}" for c in computers)]


def grants(rig: Rig, role: str) -> list[Grant]:
    """What ``role`` may send on this rig; KeyError naming the role if the rig has none."""
    if role in RULES:
        return RULES[role]
    kind, _, name = role.partition("-")
    if kind == "module" and name in rig.module_ids:
        return _module(rig, name)
    members = [m.id for m in rig.modules if m.computer and m.computer == name]
    if kind == "computer" and members:
        return [(("put",), (f"computer/{name}/states",)),
                *(g for m in members for g in _module(rig, m))]
    raise KeyError(f"rig {rig.name} has no role {role!r} (roles: {', '.join(roles(rig))})")


def agent_role(rig: Rig, module_ids: Sequence[str]) -> str:
    """The certificate an agent process presents: its module's, or, serving several, their
    computer's; ValueError if they do not share one."""
    if len(module_ids) == 1:
        return f"module-{module_ids[0]}"
    computers = {rig.module(m).computer for m in module_ids}
    if len(computers) != 1 or not next(iter(computers)):
        raise ValueError(f"a secured agent process presents one certificate: modules "
                         f"{', '.join(module_ids)} are not the modules of one `computer` of "
                         f"the rig file (give them one, or run one process per module)")
    return f"computer-{computers.pop()}"


def access_control(rig: Rig) -> dict[str, Any]:
    """The rig's zenoh ``access_control`` configuration: deny by default; each role's
    grants on ingress, by common name; egress open."""
    prefix = f"co3mandr/{rig.name}"
    rules: list[dict[str, Any]] = [{"id": "out", "messages": list(ALL_MESSAGES),
                                    "flows": ["egress"], "permission": "allow",
                                    "key_exprs": ["**"]}]
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for role in roles(rig):
        ids = []
        for k, (messages, exprs) in enumerate(grants(rig, role)):
            ids.append(f"{role}.{k}")
            rules.append({"id": ids[-1], "messages": list(messages), "flows": ["ingress"],
                          "permission": "allow",
                          "key_exprs": [f"{prefix}/{e}" for e in exprs]})
        subjects.append({"id": role, "cert_common_names": [role]})
        policies.append({"id": role, "rules": ["out", *ids], "subjects": [role]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


@dataclass(frozen=True)
class Security:
    """One process's part in a secured rig: the folder ``co3mandr certs make`` wrote, the
    role whose certificate it presents, and the rig (for access control)."""

    folder: Path
    role: str
    rig: Rig

    def __post_init__(self) -> None:
        grants(self.rig, self.role)  # KeyError for a role the rig does not have
        for name in ("ca.pem", f"{self.role}.pem", f"{self.role}.key"):
            if not (self.folder / name).is_file():
                raise FileNotFoundError(
                    f"--tls {self.folder}: no {name} (make the rig's certificates with "
                    f"`co3mandr certs make --rig {self.rig.source or 'FILE'} --out "
                    f"{self.folder}`)")

    def tls(self) -> dict[str, Any]:
        """zenoh's ``transport/link/tls``: this role's certificate for both ends of a link,
        the rig's CA for the other's, mutual authentication. Names are not checked against
        the address dialled (peers learn each other's addresses by gossip); the CA and the
        common name are what is trusted."""
        cert, key = str(self.folder / f"{self.role}.pem"), str(self.folder / f"{self.role}.key")
        return {"root_ca_certificate": str(self.folder / "ca.pem"),
                "listen_certificate": cert, "listen_private_key": key,
                "connect_certificate": cert, "connect_private_key": key,
                "enable_mtls": True, "verify_name_on_connect": False}

    def access_control(self) -> dict[str, Any]:
        """The rig's access control (:func:`access_control`)."""
        return access_control(self.rig)

    def check(self, endpoints: Sequence[str]) -> None:
        """ValueError naming the first endpoint that is neither TLS nor QUIC (TLS over UDP)."""
        for e in endpoints:
            if not e.startswith(SECURE_PROTOCOLS):
                raise ValueError(f"a secured rig speaks TLS only: endpoint {e!r} is not "
                                 f"tls/HOST:PORT or quic/HOST:PORT")
