"""The threads of a process, and the one way across them: the owning thread's :class:`Mailbox`
and the :class:`Paced` loop.

Every crossing between threads goes through this module; service code never takes a lock or
registers a zenoh callback of its own. The model is an actor per process: **one thread owns
the process's core** and is the only one that touches it. Inputs wait for it in buffers that
it drains at the start of each step (zenoh's ring channels, or a :class:`Mailbox`), so no
Python runs on zenoh's threads per message and no lock is needed.

Which thread runs what:

- **agent** (``agents.service``): each module's *tension-loop thread* is paced by its hardware
  (the hardware is the clock): it blocks on the hardware's next frame, drains the setpoints,
  e-stops, the coordinator's token events and the loop's requests, steps the core, sends the
  command to the drive and puts the state. When no frame comes it wakes on the receive
  timeout and runs the frame watchdog itself.
- **coordinator** (``coordinator.service``): the *QP thread*, a :class:`Paced` thread on
  ``time.sleep`` deadlines at the QP rate: it drains the module states, infos, tokens,
  motion-capture poses, e-stops and operator commands, cycles the core, and puts the setpoints,
  the payload state and (at the status rate) the status. Operator commands are answered from
  that thread. On the sim's clock (``--clock sim``) it waits for the sim's ticks instead and
  cycles once per QP period of simulated time.
- **sim** (``sim.service``): the *world thread*, a :class:`Paced` thread at the sim rate; on
  its own clock it also waits, after each step, for its modules' and coordinator's answers
  (lockstep, :mod:`sim.clock`).
- **the asyncio loop** of each process holds the lifecycle only: start, the signals (SIGINT
  and SIGTERM, one path: :func:`serve`), ``--duration``, the clean stop. It talks to the
  owning thread through :meth:`Mailbox.call`.

Why (measured on this 2-core VM, see README): a thread hand-over per message cost more CPU
than the work it carried, so the hot paths step where the data arrives (the agent on its
hardware's frame) or drain once a period (the coordinator, the sim); zenoh's callbacks into
Python cost a wake-up and the GIL per sample, its ring channels neither. Publishers drop
rather than block (``CongestionControl.DROP``): a peer that is frozen must never stall a
control loop.
"""

from __future__ import annotations

import asyncio
import collections
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any, TypeVar

import numpy as np

T = TypeVar("T")


class Mailbox:
    """Requests to the owning thread from any other (the asyncio loop, a signal): posted here,
    run by the owner at its next :meth:`drain`."""

    def __init__(self) -> None:
        self._jobs: collections.deque[Callable[[], None]] = collections.deque()

    def post(self, job: Callable[[], None]) -> None:
        """Run ``job()`` on the owning thread at its next drain (thread-safe)."""
        self._jobs.append(job)

    def drain(self) -> None:
        """Run every posted job, oldest first (on the owning thread)."""
        jobs = self._jobs
        while jobs:
            jobs.popleft()()

    async def call(self, job: Callable[[], T]) -> T:
        """From the asyncio loop: run ``job()`` on the owning thread and return its result."""
        loop = asyncio.get_running_loop()
        future: asyncio.Future[T] = loop.create_future()

        def run() -> None:
            try:
                result = job()
            except BaseException as exc:  # handed to the caller, not lost on the thread
                loop.call_soon_threadsafe(settle, future, None, exc)
            else:
                loop.call_soon_threadsafe(settle, future, result, None)

        self.post(run)
        return await future


def settle(future: asyncio.Future[Any], result: Any, exc: BaseException | None) -> None:
    if future.done():
        return
    if exc is not None:
        future.set_exception(exc)
    else:
        future.set_result(result)


class Paced:
    """A loop on absolute ``time.sleep`` deadlines (never busy): ``step(now)`` once a period.

    After a stall of more than ``resync_after`` it starts afresh from now rather than racing
    to catch up; ``late`` counts steps that started more than a period late and ``resyncs`` the
    stalls skipped.
    """

    def __init__(self, period: float, step: Callable[[float], None],
                 resync_after: float | None = None) -> None:
        if not period > 0.0:
            raise ValueError(f"period must be > 0, got {period}")
        self.period = period
        self.step = step
        self.resync_after = 5 * period if resync_after is None else resync_after
        self.stop_event = threading.Event()
        self.steps = 0
        self.late = 0
        self.resyncs = 0

    def run(self, duration: float | None = None) -> None:
        """Step until ``stop()`` or ``duration`` seconds (on the calling thread)."""
        start = deadline = time.monotonic()
        stop = self.stop_event
        while not stop.is_set():
            now = time.monotonic()
            if duration is not None and now - start >= duration:
                break
            behind = now - deadline
            if behind > self.resync_after:
                self.resyncs += 1
                deadline = now
            elif behind > self.period:
                self.late += 1
            self.step(now)
            self.steps += 1
            deadline += self.period
            delay = deadline - time.monotonic()
            if delay > 0.0:
                time.sleep(delay)

    def stop(self) -> None:
        """Ask the loop to end after its current step (thread-safe)."""
        self.stop_event.set()


def rate(times: Sequence[float], window: float = 1.0) -> float:
    """Events per second over the last ``window`` s of ``times`` (oldest first; its newest
    2000 looked at)."""
    if len(times) < 2:
        return 0.0
    last = times[-1]
    recent = [t for t in list(times)[-2000:] if last - t <= window]
    span = recent[-1] - recent[0]
    return (len(recent) - 1) / span if span > 0 else 0.0


def percentiles(values: Iterable[float], points: tuple[float, ...] = (50, 99, 99.9)
                ) -> list[float]:
    """Percentiles of ``values`` and their maximum (empty: zeros)."""
    array = np.asarray(list(values), dtype=float)
    if array.size == 0:
        return [0.0 for _ in points] + [0.0]
    return [float(x) for x in np.percentile(array, points)] + [float(array.max())]
