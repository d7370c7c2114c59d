"""The sim as the rig's clock, pure: who a lockstep step waits for, and the real-time factor.

On the sim clock (``--clock sim``) the sim advances one step only when every module that
follows it has answered the last frame (its ActuatorCommand's ``frame_seq``) and every
coordinator that follows it has cycled for the last tick (its CoordinatorCycle's ``t``). A
process joins the wait with its first answer; one that gives none for ``LOCKSTEP_WAIT`` s of
wall clock is stepped without (it left, froze or died: the others' watchdogs see it as on the
wall clock) until it answers again.
"""

from __future__ import annotations

import math


class Lockstep:
    """Who the next step waits for (module ids and coordinator epochs), from their answers."""

    def __init__(self) -> None:
        self.answered: dict[str, int] = {}  # module -> the newest frame it answered
        self.cycled: dict[int, float] = {}  # coordinator epoch -> the newest tick it cycled
        self.waited: set[str] = set()
        self.waited_coordinators: set[int] = set()
        self.dropped = 0  # processes stepped without, in all

    def on_command(self, module_id: str, frame_seq: int) -> None:
        """A module's command answering frame ``frame_seq`` (0: none)."""
        if frame_seq > self.answered.get(module_id, 0):
            self.answered[module_id] = frame_seq
            self.waited.add(module_id)

    def on_cycle(self, epoch: int, t: float) -> None:
        """A coordinator cycled for the tick of time ``t``."""
        if t > self.cycled.get(epoch, -math.inf):
            self.cycled[epoch] = t
            self.waited_coordinators.add(epoch)

    def missing(self, seq: int, tick: float | None) -> list[str]:
        """Who has not answered frame ``seq`` yet, nor (``tick``: the last tick's time, None
        before the first) cycled for that tick: module ids and ``coordinator <epoch>``."""
        out = [m for m in self.waited if self.answered[m] < seq]
        if tick is not None:
            out += [f"coordinator {e}" for e in self.waited_coordinators
                    if self.cycled[e] < tick - 1e-9]
        return sorted(out)

    def drop(self, names: list[str]) -> None:
        """Step without these until they answer again."""
        for name in names:
            if name.startswith("coordinator "):
                self.waited_coordinators.discard(int(name.split()[1]))
            else:
                self.waited.discard(name)
        self.dropped += len(names)


class RealtimeFactor:
    """Simulated seconds per wall second, over windows of about ``window`` wall seconds."""

    def __init__(self, window: float = 1.0) -> None:
        self.window = window
        self.value = 0.0  # 0 until the first window is over
        self._ref: tuple[float, float] | None = None

    def update(self, wall: float, t: float) -> float:
        """Account for simulated time ``t`` reached at wall time ``wall``; the factor."""
        if self._ref is None:
            self._ref = (wall, t)
        elif wall - self._ref[0] >= self.window:
            self.value = (t - self._ref[1]) / (wall - self._ref[0])
            self._ref = (wall, t)
        return self.value
