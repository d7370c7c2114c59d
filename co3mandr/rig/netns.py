"""A module computer behind a network link that can be cut: a Linux network namespace with two
veth pairs to this one, ``net`` (zenoh) and ``bus`` (the sim link, standing in for the module's
own hardware bus, which a cut network does not take away). Needs root and ``ip``; where the
machine does not allow it, :class:`NamespaceError` says why. For the fault report and the
tests; traffic stays on the addresses made here (10.231.k.0/30 and 10.232.k.0/30).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass


class NamespaceError(RuntimeError):
    """A namespace or its links cannot be made here: says why."""


def _ip(*args: str, netns: str | None = None) -> None:
    command = ["ip", *args] if netns is None else ["ip", "netns", "exec", netns, "ip", *args]
    done = subprocess.run(command, capture_output=True, text=True, timeout=10, check=False)
    if done.returncode != 0:
        raise NamespaceError(f"{' '.join(command)}: {done.stderr.strip()}")


@dataclass
class Namespace:
    """A network namespace with its ``net`` and ``bus`` links, each a /30: (address on this
    side, address in the namespace)."""

    name: str
    net_host: str  # the interface names on this side
    bus_host: str
    net: tuple[str, str]
    bus: tuple[str, str]

    def cut(self, up: bool) -> None:
        """Take the ``net`` link down (``up=False``) or bring it back."""
        _ip("link", "set", self.net_host, "up" if up else "down")


def _free_subnet() -> int:
    taken = subprocess.run(["ip", "-o", "addr"], capture_output=True, text=True, timeout=10,
                           check=False).stdout
    for k in range(os.getpid() % 200, os.getpid() % 200 + 50):
        if f"10.231.{k}." not in taken and f"10.232.{k}." not in taken:
            return k
    raise NamespaceError("no free 10.231.k.0/30 subnet")


@contextlib.contextmanager
def namespace() -> Iterator[Namespace]:
    """Make the namespace and its links; remove them after. NamespaceError if not permitted."""
    if shutil.which("ip") is None:
        raise NamespaceError("no `ip` command")
    tag = f"{os.getpid() % 100000}"
    name = f"co3mandr-{tag}"
    try:
        _ip("netns", "add", name)
    except NamespaceError as exc:
        raise NamespaceError(f"network namespaces are not permitted here ({exc})") from None
    made: list[str] = []
    try:
        k = _free_subnet()
        ns = Namespace(name, f"c3n{tag}h", f"c3b{tag}h", (f"10.231.{k}.1", f"10.231.{k}.2"),
                       (f"10.232.{k}.1", f"10.232.{k}.2"))
        _ip("link", "set", "lo", "up", netns=name)
        for host_if, (here, there) in ((ns.net_host, ns.net), (ns.bus_host, ns.bus)):
            inner = host_if[:-1] + "n"
            _ip("link", "add", host_if, "type", "veth", "peer", "name", inner)
            made.append(host_if)
            _ip("link", "set", inner, "netns", name)
            _ip("addr", "add", f"{here}/30", "dev", host_if)
            _ip("link", "set", host_if, "up")
            _ip("addr", "add", f"{there}/30", "dev", inner, netns=name)
            _ip("link", "set", inner, "up", netns=name)
        yield ns
    finally:
        for host_if in made:  # deleting one end deletes the pair
            subprocess.run(["ip", "link", "del", host_if], capture_output=True, check=False,
                           timeout=10)
        subprocess.run(["ip", "netns", "del", name], capture_output=True, check=False,
                       timeout=10)
