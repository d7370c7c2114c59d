"""The ``co3mandr`` command as a test runs it: in this process (the quick run), or as a user
does, as a subprocess; and a bounded wait."""

from __future__ import annotations

import asyncio
import contextlib
import io
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from co3mandr.rig.launch import child_env
from tests.support.rigs import ROOT

SCRIPT = Path(sys.executable).parent / "co3mandr"


def cli_here(*args: str) -> subprocess.CompletedProcess[str]:
    """The ``co3mandr`` command run in this process (for the quick run: no process starts),
    its output captured, as :func:`cli` gives it."""
    from co3mandr.cli import run

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = run(list(args))
        except SystemExit as exc:  # argparse: --help, a usage error
            code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
    return subprocess.CompletedProcess(["co3mandr", *args], code, out.getvalue(),
                                       err.getvalue())


def cli(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    """Run the installed ``co3mandr`` command as a user does, output captured."""
    command = [str(SCRIPT)] if SCRIPT.exists() else [sys.executable, "-m", "co3mandr"]
    return subprocess.run([*command, *args], capture_output=True, text=True, timeout=timeout,
                          check=False, cwd=ROOT, env=child_env())


async def until(predicate: Callable[[], bool], timeout: float, poll: float = 0.05) -> bool:
    """Poll ``predicate`` until it holds or ``timeout`` s pass (bounded in time and count)."""
    end = time.monotonic() + timeout
    for _ in range(int(timeout / poll) + 2):
        if predicate():
            return True
        if time.monotonic() > end:
            break
        await asyncio.sleep(poll)
    return predicate()
