"""A module behind a network link that is cut and restored (issue 10 §3): its agent runs in a
network namespace of its own, reached over two veth pairs the test makes: ``net`` (zenoh)
and ``bus`` (the sim link, standing in for the module's own hardware bus, which a cut network
does not take away). Cutting ``net``: the module goes SAFE on its own, the coordinator drops
it and re-solves with the rest; restoring it: the module is back and everything holds again.
Skipped, with the reason, where network namespaces cannot be made (not root, no ``ip``)."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from co3mandr.launch import RigProcesses, free_port, module_groups
from co3mandr.observe import RigObserver
from schemas.rig import load_rig
from schemas.runtime.bridge import Bridge
from schemas.runtime.session import open_session
from schemas.session import endpoint
from tests.conftest import PAPER_RIG, RunningRig, stop_rig, until

pytestmark = pytest.mark.integration

ALL = ("left-up", "left-low", "right-up", "right-low")
CUT = "right-low"


def _ip(*args: str, netns: str | None = None) -> None:
    command = ["ip", *args] if netns is None else ["ip", "netns", "exec", netns, "ip", *args]
    done = subprocess.run(command, capture_output=True, text=True, timeout=10, check=False)
    if done.returncode != 0:
        raise OSError(f"{' '.join(command)}: {done.stderr.strip()}")


@dataclass
class Namespace:
    """A network namespace with two veth pairs to this one: ``net`` and ``bus``, each a /30
    (host end ``.1``, namespace end ``.2``)."""

    name: str
    net_host: str  # interface names on this side
    bus_host: str
    net: tuple[str, str]  # (host address, namespace address)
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
    raise OSError("no free 10.231.x.0/30 subnet")


@pytest.fixture
def namespace() -> Iterator[Namespace]:
    if shutil.which("ip") is None:
        pytest.skip("no `ip` command: network namespaces cannot be made here")
    tag = f"{os.getpid() % 100000}"
    name = f"co3mandr-{tag}"
    try:
        _ip("netns", "add", name)
    except OSError as exc:
        pytest.skip(f"network namespaces are not permitted here: {exc}")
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
    except OSError as exc:
        for host_if in made:
            subprocess.run(["ip", "link", "del", host_if], capture_output=True, check=False)
        subprocess.run(["ip", "netns", "del", name], capture_output=True, check=False)
        pytest.skip(f"veth pairs cannot be made here: {exc}")
    yield ns
    for host_if in made:  # deleting one end deletes the pair
        subprocess.run(["ip", "link", "del", host_if], capture_output=True, check=False,
                       timeout=10)
    subprocess.run(["ip", "netns", "del", name], capture_output=True, check=False, timeout=10)


@pytest.fixture
def split_rig(namespace: Namespace, tmp_path: Path) -> Iterator[RunningRig]:
    """The paper rig with ``CUT``'s agent in the namespace: the hub listens on 127.0.0.1 and on
    the ``net`` link's host end; the sim's link is on the ``bus`` link's host end."""
    rig = load_rig(PAPER_RIG)
    port = free_port()
    procs = RigProcesses(PAPER_RIG, port, tmp_path, modules=ALL,
                         groups=module_groups(rig, ALL), link_host=namespace.bus[0])
    outside = endpoint(free_port(), namespace.net[0])
    bus = Bridge(open_session([procs.hub, outside], []))
    running = RunningRig(procs, RigObserver(bus, rig.name), bus, tmp_path, rig)
    try:
        procs.start_sim()
        for module_id in ALL:
            if module_id == CUT:
                procs.start_agent(module_id, netns=namespace.name, host=namespace.net[1],
                                  hub=outside)
            else:
                procs.start_agent(module_id)
        procs.start_coordinator()
        yield running
    finally:
        namespace.cut(up=True)
        stop_rig(running)


async def test_a_cut_link_drops_the_module_and_it_comes_back(split_rig: RunningRig,
                                                             namespace: Namespace) -> None:
    rig = split_rig
    assert await until(lambda: rig.settled(ALL, 0.01), timeout=40.0), rig.where()
    origin = rig.position()
    log = rig.logs / f"agent-{CUT}.log"
    safe_before = log.read_text().count("-> SAFE")
    t0 = time.monotonic()
    namespace.cut(up=False)
    rest = tuple(m for m in ALL if m != CUT)

    def dropped() -> bool:
        status = rig.fresh_status()
        return status is not None and status.mode == "ACTIVE" and set(status.members) == set(rest)

    # zenoh's lease (1 s) closes the link; the coordinator drops the module and re-solves
    assert await until(dropped, timeout=10.0), rig.where()
    detected = time.monotonic() - t0
    # the module, alone behind its cut link, locks its cable on its own
    assert await until(lambda: log.read_text().count("-> SAFE") > safe_before, timeout=5.0), \
        log.read_text()[-2000:]
    await until(lambda: False, timeout=1.0)  # the three hold it for a while
    assert dropped(), rig.where()
    outage = rig.worst_excursion(t0, origin)
    t_back = time.monotonic()
    namespace.cut(up=True)
    assert await until(lambda: rig.settled(ALL, 0.02), timeout=40.0), rig.where()
    back = time.monotonic() - t_back
    assert outage < 0.05, f"the payload moved {outage * 1000:.1f} mm while {CUT} was cut off"
    assert rig.worst_excursion(t_back, origin) < 0.05
    print(f"dropped {detected:.2f} s after the cut; back {back:.2f} s after the link returned; "
          f"largest displacement {outage * 1000:.1f} mm")
    assert float(np.linalg.norm(rig.position() - origin)) < 0.02
