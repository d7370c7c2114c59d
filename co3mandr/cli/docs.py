"""``co3mandr docs``: write the project's generated documents (docs/rig-file.md, docs/wire.md)."""

from __future__ import annotations

import argparse

from co3mandr.cli.common import FAILED, CliError, SubParsers, command


def register(sub: SubParsers) -> None:
    """Add ``docs``."""
    docs = command(sub, "docs", _docs, help="write docs/rig-file.md and docs/wire.md",
                   description="Generate docs/rig-file.md from the rig loader's declarations "
                               "and docs/wire.md from the wire contract (keys, message types, "
                               "fields and their checks); --check writes nothing and exits 1 "
                               "if either is stale.")
    docs.add_argument("--check", action="store_true", help="only say whether they are stale")


def _docs(args: argparse.Namespace) -> int:
    from co3mandr.docs import write_docs

    changed = write_docs(check=args.check)
    if args.check and changed:
        raise CliError("stale: " + ", ".join(str(p) for p in changed) + " (run co3mandr docs)",
                       FAILED)
    print("up to date" if not changed else "wrote " + ", ".join(str(p) for p in changed))
    return 0
