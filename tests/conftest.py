"""The suite's fixtures and hooks: the shipped rigs, E1 run once, the guard that keeps the quick
run free of processes, the session's shared multi-process rig, and CI's rule that nothing skips
(issue 34). What a test imports comes from :mod:`tests.support`."""

from __future__ import annotations

import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from schemas.rig import Rig
from schemas.rigfile import load_rig
from tests.support.commands import cli_here
from tests.support.rigs import PAPER_RIG, SPATIAL_RIG
from tests.support.running import RunningRig, SharedRig

pytest_plugins = ["tests.support.no_skips"]


class _NoProcessHere(subprocess.Popen):  # type: ignore[type-arg]
    """What ``subprocess.Popen`` is in a test without the ``integration`` marker: a library's
    own helper (matplotlib's ``fc-list`` on a fresh machine's first plot) runs; a Python
    process, ours, fails the test."""

    test = ""

    def __init__(self, args: Any, *rest: Any, **kwargs: Any) -> None:
        argv = [str(a) for a in args] if isinstance(args, list | tuple) else [str(args)]
        if not any("python" in Path(a).name or "co3mandr" in a for a in argv[:3]):
            super().__init__(args, *rest, **kwargs)
            return
        pytest.fail(f"{self.test} starts a process ({args!r}) but is not marked integration: "
                    "mark it, or keep it in-process (the quick run, "
                    "`pytest -m 'not integration'`, starts none)", pytrace=False)


@pytest.fixture(autouse=True)
def _processes_only_in_integration_tests(request: pytest.FixtureRequest,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """The guard that keeps the quick run quick: only ``integration`` tests start processes
    (``subprocess``, and through it asyncio's subprocesses)."""
    if request.node.get_closest_marker("integration") is None:
        guard = type("NoProcessHere", (_NoProcessHere,), {"test": request.node.nodeid})
        monkeypatch.setattr(subprocess, "Popen", guard)


@pytest.fixture(scope="session")
def paper_rig() -> Rig:
    return load_rig(PAPER_RIG)


@pytest.fixture(scope="session")
def spatial_rig() -> Rig:
    return load_rig(SPATIAL_RIG)


@pytest.fixture(scope="session")
def e1(tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess[str], Path]:
    """E1 run once for the session, as a user runs it (``co3mandr experiment step``, in this
    process), on the shipped paper rig: what it printed, and the folder it wrote into."""
    out = tmp_path_factory.mktemp("e1")
    return cli_here("experiment", "step", "--rig", str(PAPER_RIG), "--out", str(out)), out


SHARED = pytest.StashKey[SharedRig]()


@pytest.fixture(scope="session")
def shared_rig(request: pytest.FixtureRequest,
               tmp_path_factory: pytest.TempPathFactory) -> Iterator[SharedRig]:
    shared = SharedRig(tmp_path_factory)
    request.config.stash[SHARED] = shared
    yield shared
    shared.close()
    assert shared.problems == [], "\n".join(shared.problems)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The tests on the shared rig run one after the other (where the first of them stands),
    those that spoil it last, so that it starts once and never runs beside another rig."""
    users = [i for i in items if "shared_rig" in getattr(i, "fixturenames", ())]
    if users:
        first = items.index(users[0])  # no test before it uses the rig
        # the sim clock's first (one rig each), those that spoil it last
        users.sort(key=lambda i: ("sim_rig" not in getattr(i, "fixturenames", ()),
                                  i.get_closest_marker("spoils_rig") is not None))
        items[:] = items[:first] + users + [i for i in items[first:] if i not in users]


def pytest_runtest_setup(item: pytest.Item) -> None:
    """Stop the shared rig before the first test that does not use it: two rigs at once
    would share this machine's two cores."""
    shared = item.config.stash.get(SHARED, None)
    if shared is not None and "shared_rig" not in getattr(item, "fixturenames", ()):
        shared.close()


@pytest.fixture
def plain_rig(shared_rig: SharedRig) -> RunningRig:
    """The session's plain paper rig on the wall clock, at its hold (:class:`SharedRig`)."""
    return shared_rig.get()


@pytest.fixture
def sim_rig(shared_rig: SharedRig) -> RunningRig:
    """The session's plain paper rig on the sim's clock, at its hold (:class:`SharedRig`)."""
    return shared_rig.get("sim")
