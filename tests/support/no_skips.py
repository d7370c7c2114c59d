"""CI's rule that nothing skips (issue 34), a pytest plugin the suite's conftest loads."""

from __future__ import annotations

import os

import pytest

NO_SKIPS = "CO3MANDR_NO_SKIPS"
"""Set (by ``.ci/run``): a skipped test fails the run. On CI's machine every test can run (it
has network namespaces, for one), so a skip there hides a test that did not; elsewhere a skip
is printed with its reason (``-rs``) and the run passes."""
_skipped: list[str] = []


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    """Note each skip (on the run's controller too, under xdist)."""
    if report.skipped:
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else report.longrepr
        _skipped.append(f"{report.nodeid}: {reason}")


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """Under :data:`NO_SKIPS`, a run with a skip fails, naming each (the controller's)."""
    if not os.environ.get(NO_SKIPS) or hasattr(session.config, "workerinput") or not _skipped:
        return
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    if reporter is not None:
        reporter.write_line(f"{NO_SKIPS} is set and {len(_skipped)} tests skipped:", red=True)
        for line in _skipped:
            reporter.write_line(f"  {line}", red=True)
    if exitstatus == 0:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
