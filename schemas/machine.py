"""Mode machines as tables: the agent's (:mod:`agents.modes`) and the coordinator's
(:mod:`coordinator.modes`). A table's edges are the only way a mode changes; ``docs/design.md``
draws each machine from its table (:meth:`Machine.mermaid`, checked by a test)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from enum import StrEnum


@dataclass(frozen=True, slots=True)
class Edge:
    """One row: in ``source``, on ``event``, go to ``target`` doing ``action`` ("": nothing)."""

    source: StrEnum
    event: StrEnum
    target: StrEnum
    action: str = ""


def edges(sources: Iterable[StrEnum], event: StrEnum, target: StrEnum,
          action: str = "") -> tuple[Edge, ...]:
    """The same edge from each of ``sources``."""
    return tuple(Edge(s, event, target, action) for s in sources)


class Machine:
    """A mode machine: its table, looked up by (mode, event)."""

    def __init__(self, name: str, table: Iterable[Edge]) -> None:
        self.name = name
        self.table = tuple(table)
        self._index = {(e.source, e.event): e for e in self.table}
        if len(self._index) != len(self.table):
            raise ValueError(f"{name}: two edges for one mode and event")

    def next(self, mode: StrEnum, event: StrEnum) -> Edge | None:
        """The edge taken in ``mode`` on ``event``; None: the mode stays."""
        return self._index.get((mode, event))

    def mermaid(self) -> str:
        """The machine as a Mermaid state diagram, one arrow per edge of the table."""
        lines = ["stateDiagram-v2"]
        for e in self.table:
            label = f"{e.event} / {e.action}" if e.action else str(e.event)
            lines.append(f"    {e.source} --> {e.target}: {label}")
        return "\n".join(lines)
