"""A module behind a network link that is cut and restored (issue 10 §3): its agent runs in a
network namespace of its own, reached over two veth pairs the test makes: ``net`` (zenoh)
and ``bus`` (the sim link, standing in for the module's own hardware bus, which a cut network
does not take away). Cutting ``net``: the module goes SAFE on its own, the coordinator drops
it and re-solves with the rest; restoring it: the module is back and everything holds again.
The rig runs secured, over QUIC, as across machines: over TCP (plain or TLS), zenoh stalls
every session linked to a silently dead peer for up to 10 s when it closes that link (a 10 s
SO_LINGER; zenoh issues #1101, #2718), and every module went SAFE here.
Skipped, with the reason, where network namespaces cannot be made (not root, no ``ip``)."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from co3mandr.bringup.certs import make_certs
from co3mandr.rig.netns import Namespace, NamespaceError
from co3mandr.rig.netns import namespace as make_namespace
from schemas.rigfile import load_rig
from tests.support.commands import until
from tests.support.rigs import PAPER_RIG
from tests.support.running import RunningRig, start_rig, stop_rig

pytestmark = pytest.mark.integration

ALL = ("left-up", "left-low", "right-up", "right-low")
CUT = "right-low"


@pytest.fixture
def namespace() -> Iterator[Namespace]:
    with contextlib.ExitStack() as stack:
        try:
            ns = stack.enter_context(make_namespace())
        except NamespaceError as exc:
            pytest.skip(str(exc))
        yield ns


@pytest.fixture
def split_rig(namespace: Namespace, tmp_path: Path) -> Iterator[RunningRig]:
    """The paper rig with ``CUT``'s agent in the namespace: the hub listens on 127.0.0.1 and on
    the ``net`` link's host end; the sim's link is on the ``bus`` link's host end."""
    certs = tmp_path / "tls"
    make_certs(load_rig(PAPER_RIG), certs)
    running = start_rig(tmp_path, ALL, tls=certs, transport="quic", isolated=(CUT, namespace))
    try:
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

    def dropped() -> bool:  # the others may blink out and back under load: not CUT
        status = rig.fresh_status()
        return status is not None and status.mode == "ACTIVE" and CUT not in status.members

    # zenoh's lease (1 s) closes the link; the coordinator drops the module and re-solves
    assert await until(dropped, timeout=10.0), rig.where()
    detected = time.monotonic() - t0
    # the module, alone behind its cut link, locks its cable on its own
    assert await until(lambda: log.read_text().count("-> SAFE") > safe_before, timeout=5.0), \
        log.read_text()[-2000:]
    # the three hold it past zenoh's lease and its close of the dead link, where over TCP
    # every session stalled and all of them locked their cables at once
    others = {m: (rig.logs / f"agent-{m}.log").read_text().count("-> SAFE")
              for m in ALL if m != CUT}
    for _ in range(6):  # 3 s, a look each 0.5 s
        await until(lambda: False, timeout=0.5)
        assert dropped(), rig.where()
    locked = [m for m in others
              if (rig.logs / f"agent-{m}.log").read_text().count("-> SAFE") > others[m]]
    assert len(locked) < len(others), f"every other module locked its cable: {locked}"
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
