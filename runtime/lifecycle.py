"""A process's lifecycle: one long-lived :class:`Service` (an async context manager that
supervises its threads' tasks) and :func:`serve`, the one shutdown path (SIGINT, SIGTERM,
``--duration``). The threads themselves: :mod:`runtime.threads`."""

from __future__ import annotations

import asyncio
import contextlib
import signal
import threading
from collections.abc import Awaitable, Callable
from typing import Self

from runtime.bridge import Bridge
from runtime.threads import settle


class Service:
    """One long-lived process: an async context manager whose ``run`` supervises its named
    tasks in a TaskGroup (aiomqtt's style)::

        async with Agent(rig, module_id, bridge) as agent:
            await agent.run()

    Subclasses give ``start`` (declare, start their owning thread's work), ``tasks`` (name ->
    coroutine, typically ``asyncio.to_thread`` of the owning thread's loop) and ``finish``
    (the clean stop, while the threads still run). ``stop()`` ends ``run``; :func:`serve`
    calls it on SIGINT and SIGTERM.
    """

    name = "service"

    def __init__(self, bridge: Bridge) -> None:
        self.bridge = bridge
        self._stopping: asyncio.Event | None = None
        self._threads: set[asyncio.Future[None]] = set()

    def start(self) -> None:
        """Declare what the service needs and get its threads ready."""

    def tasks(self) -> dict[str, Awaitable[object]]:
        """The service's long-running tasks, by name (see :meth:`thread`)."""
        return {}

    def halt(self) -> None:
        """Tell the owning thread(s) to end their loops (thread-safe)."""

    async def finish(self) -> None:
        """The clean stop, once asked to stop and before the threads are halted."""

    def thread(self, target: Callable[[], None], name: str) -> Awaitable[None]:
        """Run ``target`` on a thread of its own named ``name``: a task of ``tasks`` that
        ends when the thread does (its exception propagates to the TaskGroup); ``halt`` is
        what ends it, never a cancellation."""
        loop = asyncio.get_running_loop()
        future: asyncio.Future[None] = loop.create_future()

        def body() -> None:
            try:
                target()
            except BaseException as exc:
                loop.call_soon_threadsafe(settle, future, None, exc)
            else:
                loop.call_soon_threadsafe(settle, future, None, None)

        self._threads.add(future)
        threading.Thread(target=body, name=name, daemon=True).start()
        return future

    async def __aenter__(self) -> Self:
        self._stopping = asyncio.Event()
        self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.halt()
        self.bridge.close()

    def stop(self) -> None:
        """End ``run`` (from the loop's thread)."""
        if self._stopping is not None:
            self._stopping.set()

    async def run(self, duration: float | None = None) -> None:
        """Run the tasks until ``stop()``, ``duration`` s, or one of them ends or fails (its
        exception propagates); the threads are halted and waited for."""
        assert self._stopping is not None, "use `async with service:` first"
        async with asyncio.TaskGroup() as group:
            jobs = self.tasks()
            running = {name: group.create_task(_as_coroutine(job), name=f"{self.name}:{name}")
                       for name, job in jobs.items()}
            waiter = group.create_task(self._stopping.wait(), name=f"{self.name}:stop")
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(duration):
                    await asyncio.wait({*running.values(), waiter},
                                       return_when=asyncio.FIRST_COMPLETED)
            if not any(task.done() for task in running.values()):
                await self.finish()  # asked to stop, every task alive: the clean stop
            self.halt()  # the threads end their loops; their tasks then complete
            waiter.cancel()
            for name, task in running.items():
                if jobs[name] not in self._threads:
                    task.cancel()


async def _as_coroutine(job: Awaitable[object]) -> object:
    return await job


async def serve(service: Service, duration: float | None = None) -> None:
    """Run a service until SIGINT, SIGTERM or ``duration`` seconds: the one shutdown path."""
    loop = asyncio.get_running_loop()
    async with service:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, service.stop)
        try:
            await service.run(duration)
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)
