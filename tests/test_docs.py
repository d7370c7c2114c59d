"""The generated documents are what the code says (docs/rig-file.md from the rig loader's
declarations, docs/wire.md from the wire contract), and nothing in them is left unsaid."""

from __future__ import annotations

import dataclasses
import tomllib

import pytest

from co3mandr import docs
from schemas import catalog
from tests.support.commands import cli_here as cli
from tests.support.rigs import PAPER_RIG, ROOT, SPATIAL_RIG


def test_the_generated_documents_are_fresh() -> None:
    stale = docs.write_docs(check=True)
    assert stale == [], f"{stale} differ from the code: run `co3mandr docs`"


def test_docs_check_says_stale_and_exits_1(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(docs, "WIRE_DOC", docs.ROOT / "docs" / "no-such-wire.md")
    out = cli("docs", "--check")
    assert out.returncode == 1 and "stale" in out.stderr and "no-such-wire.md" in out.stderr
    assert not (docs.ROOT / "docs" / "no-such-wire.md").exists()  # --check writes nothing


def test_every_message_field_says_what_it_is() -> None:
    comments = docs.field_comments()
    missing = [f"{cls.__name__}.{f.name}" for cls in set(catalog.MESSAGE_OF_TOPIC.values())
               for f in dataclasses.fields(cls) if not docs.meaning(cls, f.name, comments)]
    assert missing == [], "say what these fields are in co3mandr/docs.py's MEANING"


def test_every_rig_setting_has_its_table_documented() -> None:
    for path in (PAPER_RIG, SPATIAL_RIG):
        settings = docs.rigfile.rig_settings(tomllib.loads(path.read_text()))
        assert {s.table for s in settings} <= set(docs.TABLES)
        text = docs.rig_file_markdown()
        for s in settings:
            assert f"| `{s.key}` |" in text, s


def test_the_rig_file_doc_carries_units_defaults_and_ranges() -> None:
    text = docs.rig_file_markdown()
    assert "| `t_max` | N | required | > 0 |" in text
    assert "| `qp` | Hz | `500.0` | >= 1, <= 5000 |" in text
    assert "| `pose_source` |  | `fk` | one of `fk`, `mocap` |" in text


def test_every_file_of_the_newcomers_walk_exists() -> None:
    """docs/design.md's walk names the files a state passes: each one is there."""
    import re

    text = (ROOT / "docs" / "design.md").read_text(encoding="utf-8")
    walk = text[text.index("## A newcomer's walk"):text.index("## Processes and their threads")]
    named = set(re.findall(r"`([a-z_]+/[a-z_/]+\.py)`", walk))
    assert len(named) >= 20, named
    assert sorted(f for f in named if not (ROOT / f).is_file()) == []
