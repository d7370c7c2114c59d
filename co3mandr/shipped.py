"""The files co3mandr ships beside its code: the rig files of ``deploy/rigs``.

In a clone (an editable install) they are read where they are; an installed wheel carries them
as data files under ``<prefix>/share/co3mandr/rigs`` (``pyproject.toml``). A ``--rig`` argument
is a rig file's path, or the name of a shipped rig (``paper-planar4``, ``bridge32``).
"""

from __future__ import annotations

import sys
from pathlib import Path

SOURCE_RIGS = Path(__file__).resolve().parent.parent / "deploy" / "rigs"
INSTALLED_RIGS = Path(sys.prefix) / "share" / "co3mandr" / "rigs"


def rig_folders() -> list[Path]:
    """Where the shipped rig files are looked for, in order: the source tree's, the
    installed data files'."""
    return [SOURCE_RIGS, INSTALLED_RIGS]


def shipped_rigs() -> dict[str, Path]:
    """Every shipped rig file by its name (its file's stem); the first folder's wins."""
    out: dict[str, Path] = {}
    for folder in reversed(rig_folders()):
        if folder.is_dir():
            out.update({p.stem: p for p in sorted(folder.glob("*.toml"))})
    return out


def rig_path(given: str) -> str:
    """A ``--rig`` argument as a path: a file that exists as given; else the shipped rig of
    that name (``paper-planar4``, or ``deploy/rigs/paper-planar4.toml`` outside a clone);
    else ``given`` unchanged, for the loader to say it is missing."""
    if Path(given).is_file():
        return given
    name = Path(given).stem if given.endswith(".toml") else given
    found = shipped_rigs().get(name)
    return str(found) if found is not None and (given == name or
                                                Path(given).parent.name == "rigs") else given


def missing_rig(given: str) -> str:
    """What to say of a rig file that is not there: where it was looked for."""
    names = ", ".join(shipped_rigs()) or "none found"
    folders = [f for f in rig_folders() if f.is_dir()] or rig_folders()
    return (f"no rig file {given!r}: give a rig file's path or a shipped rig's name "
            f"({names}; looked in {', '.join(str(f) for f in folders)})")
