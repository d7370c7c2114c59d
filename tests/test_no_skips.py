"""CI's rule that nothing skips (issue 34): a run with a skip passes where the rule is off,
printing the reason, and fails under ``CO3MANDR_NO_SKIPS``, naming the test."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.no_skips import NO_SKIPS

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[1]


def _run(folder: Path, rule: bool) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != NO_SKIPS}
    if rule:
        env[NO_SKIPS] = "1"
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", "-p",
         "tests.support.no_skips", str(folder)],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("skips", [True, False])
def test_a_skip_fails_the_run_only_under_the_rule(tmp_path: Path, skips: bool) -> None:
    body = "    pytest.skip('no network namespaces here')\n" if skips else "    pass\n"
    (tmp_path / "test_one.py").write_text(
        f"import pytest\n\n\ndef test_one() -> None:\n{body}\n\ndef test_two() -> None:\n"
        "    pass\n")
    quiet = _run(tmp_path, rule=False)
    assert quiet.returncode == 0, quiet.stdout + quiet.stderr
    ruled = _run(tmp_path, rule=True)
    if skips:
        assert "no network namespaces here" in quiet.stdout  # -rs: the reason, printed
        assert ruled.returncode == 1, ruled.stdout
        assert "test_one.py::test_one: Skipped: no network namespaces here" in ruled.stdout
    else:
        assert ruled.returncode == 0, ruled.stdout + ruled.stderr
