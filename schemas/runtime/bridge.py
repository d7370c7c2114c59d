"""The one bridge between zenoh's threads, the processes' own threads and the asyncio loop.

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
  that thread.
- **sim** (``sim.service``): the *world thread*, a :class:`Paced` thread at the sim rate.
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
import contextlib
import logging
import signal
import threading
import time
from collections.abc import Awaitable, Callable
from typing import Any, Generic, Self, TypeVar

from schemas.errors import SchemaError
from schemas.messages import Message

M = TypeVar("M", bound=Message)
T = TypeVar("T")
log = logging.getLogger("co3mandr.bridge")
CLOSE_TIMEOUT = 1.0  # s a session's close may take before a stopping process goes on
CLOSE_PENDING = False
"""A close is still running on its thread: the process must leave with ``os._exit`` (the
interpreter's own exit would tear that thread down inside zenoh and abort)."""
LOG_EVERY = 5.0  # s between two log lines about the invalid messages of one key


class Publisher:
    """A declared zenoh publisher for one key; ``put`` never blocks (it drops instead)."""

    def __init__(self, bridge: Bridge, key: str) -> None:
        import zenoh

        self.key = key
        self._bridge = bridge
        self._pub = bridge.session.declare_publisher(
            key, congestion_control=zenoh.CongestionControl.DROP)

    def put(self, message: Message) -> None:
        """Encode and publish (nothing once the bridge is closed: the process is stopping)."""
        if not self._bridge.closed:
            self._pub.put(message.encode())

    def put_bytes(self, payload: bytes) -> None:
        """Publish already encoded bytes."""
        if not self._bridge.closed:
            self._pub.put(payload)


class Inbox(Generic[M]):
    """Messages of one type on a key, waiting in zenoh's ring buffer (the oldest dropped when
    full) until the owning thread drains them."""

    def __init__(self, bridge: Bridge, subscriber: Any, cls: type[M]) -> None:
        self._bridge, self._subscriber, self._cls = bridge, subscriber, cls

    def drain(self, limit: int = 4096) -> list[M]:
        """The valid messages received since the last drain, oldest first."""
        out: list[M] = []
        try_recv = self._subscriber.try_recv
        for _ in range(limit):
            sample = try_recv()
            if sample is None:
                break
            message = self._bridge.decode(self._cls, sample.payload.to_bytes(),
                                          str(sample.key_expr))
            if message is not None:
                out.append(message)
        return out

    def newest(self) -> M | None:
        """Only the newest valid message since the last drain."""
        messages = self.drain()
        return messages[-1] if messages else None


class TokenInbox:
    """Liveliness tokens under a key as they appear and go (those alive at declaration come
    first), waiting until the owning thread drains them."""

    def __init__(self, subscriber: Any) -> None:
        import zenoh

        self._subscriber = subscriber
        self._put = zenoh.SampleKind.PUT

    def drain(self, limit: int = 1024) -> list[tuple[str, bool]]:
        """``(token key, alive)`` events since the last drain, oldest first."""
        out = []
        for _ in range(limit):
            sample = self._subscriber.try_recv()
            if sample is None:
                break
            out.append((str(sample.key_expr), sample.kind == self._put))
        return out


class Request:
    """A query sent without waiting: its replies are drained as they arrive."""

    def __init__(self, replies: Any, deadline: float) -> None:
        self._replies = replies
        self.deadline = deadline
        self.finished = False

    def drain(self) -> list[bytes]:
        """The payloads of the valid replies that arrived since the last drain."""
        import zenoh

        out = []
        for _ in range(64):
            try:
                reply = self._replies.try_recv()
            except zenoh.ZError:  # every reply is in: zenoh closed the channel
                self.finished = True
                break
            if reply is None:
                break
            if reply.ok is not None:
                out.append(reply.ok.payload.to_bytes())
        return out

    def expired(self, now: float) -> bool:
        """True once every reply is in or the query's timeout has passed (monotonic)."""
        return self.finished or now >= self.deadline


class QueryInbox:
    """Queries on a key, waiting until the owning thread drains and answers them."""

    def __init__(self, queryable: Any) -> None:
        self._queryable = queryable

    def drain(self, answer: Callable[[str, bytes], bytes], limit: int = 64) -> int:
        """Answer every waiting query with ``answer(query key, request payload)``; a failing
        answer is logged and the query gets no reply. Returns how many were answered."""
        count = 0
        for _ in range(limit):
            query = self._queryable.try_recv()
            if query is None:
                break
            key = str(query.key_expr)
            payload = query.payload.to_bytes() if query.payload is not None else b""
            try:
                reply = answer(key, payload)
            except Exception as exc:  # a bad request must not stop the owning thread
                log.warning("query on %s failed: %s", key, exc)
                reply = None
            with contextlib.suppress(Exception):  # the querier may be gone
                if reply is not None:
                    query.reply(key, reply)
                query.drop()
            count += 1
        return count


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
                loop.call_soon_threadsafe(_settle, future, None, exc)
            else:
                loop.call_soon_threadsafe(_settle, future, result, None)

        self.post(run)
        return await future


def _settle(future: asyncio.Future[Any], result: Any, exc: BaseException | None) -> None:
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


class Bridge:
    """One process's view of the rig's traffic, and the buffers its owning thread drains."""

    def __init__(self, session: Any) -> None:
        self.session = session
        self.invalid = 0
        self.closed = False
        self._last_log: dict[str, float] = {}
        self._keep: list[Any] = []  # declared entities live as long as the bridge

    # ------------------------------------------------------------------ decoding

    def decode(self, cls: type[M], payload: bytes, key: str) -> M | None:
        """A payload's message, or None (counted and logged) if it is not a valid ``cls``."""
        try:
            return cls.decode(payload)
        except SchemaError as exc:
            self.count_invalid(key, str(exc))
            return None

    def count_invalid(self, key: str, problem: str) -> None:
        """Count an invalid message; log at most once every LOG_EVERY s per key."""
        self.invalid += 1
        now = time.monotonic()
        if now - self._last_log.get(key, -LOG_EVERY) >= LOG_EVERY:
            self._last_log[key] = now
            log.warning("dropped an invalid message on %s (%d so far): %s", key, self.invalid,
                        problem)

    # ------------------------------------------------------------------ outputs

    def publisher(self, key: str) -> Publisher:
        """A publisher for ``key``."""
        return Publisher(self, key)

    def token(self, key: str) -> Any:
        """Declare a liveliness token (it goes when the process does, or on ``undeclare``)."""
        token = self.session.liveliness().declare_token(key)
        self._keep.append(token)
        return token

    def answer(self, key: str, payload: bytes) -> None:
        """Answer every query on ``key`` with the same bytes (a module's info, the sim's
        link): a zenoh-side reply that touches no state of the process."""

        def reply(query: Any) -> None:
            query.reply(key, payload)

        self._keep.append(self.session.declare_queryable(key, reply))

    # ------------------------------------------------------------------ inputs, drained

    def inbox(self, key: str, cls: type[M], capacity: int = 1024) -> Inbox[M]:
        """Messages on ``key`` kept for the owning thread to drain."""
        import zenoh

        subscriber = self.session.declare_subscriber(key, zenoh.handlers.RingChannel(capacity))
        self._keep.append(subscriber)
        return Inbox(self, subscriber, cls)

    def tokens(self, key: str, capacity: int = 1024) -> TokenInbox:
        """Liveliness tokens under ``key`` (those alive now first), kept to drain."""
        import zenoh

        subscriber = self.session.liveliness().declare_subscriber(
            key, zenoh.handlers.FifoChannel(capacity), history=True)
        self._keep.append(subscriber)
        return TokenInbox(subscriber)

    def queries(self, key: str, capacity: int = 64) -> QueryInbox:
        """Queries on ``key`` kept for the owning thread to answer."""
        import zenoh

        queryable = self.session.declare_queryable(key, zenoh.handlers.FifoChannel(capacity))
        self._keep.append(queryable)
        return QueryInbox(queryable)

    def request(self, key: str, payload: bytes = b"", timeout: float = 1.0) -> Request:
        """Send a query now; drain its replies later (never blocks)."""
        import zenoh

        replies = self.session.get(key, zenoh.handlers.FifoChannel(64), payload=payload,
                                   timeout=timeout)
        return Request(replies, time.monotonic() + timeout)

    # ------------------------------------------------------------------ inputs, on zenoh's thread

    def subscribe(self, key: str, cls: type[M], handler: Callable[[M, str], object]) -> None:
        """Call ``handler(message, key)`` on zenoh's thread for every valid ``cls`` on
        ``key``. For observers and tools that only store what they see; a service drains an
        :meth:`inbox` instead."""

        def callback(sample: Any) -> None:
            key_expr = str(sample.key_expr)
            message = self.decode(cls, sample.payload.to_bytes(), key_expr)
            if message is not None and not self.closed:
                handler(message, key_expr)

        self._keep.append(self.session.declare_subscriber(key, callback))

    # ------------------------------------------------------------------ blocking (tools, start-up)

    def query(self, key: str, payload: bytes = b"", timeout: float = 2.0) -> list[bytes]:
        """Ask ``key``'s queryables and wait; the payloads of their valid replies."""
        replies = self.session.get(key, payload=payload, timeout=timeout)
        return [r.ok.payload.to_bytes() for r in replies if r.ok is not None]

    def tokens_alive(self, key: str, timeout: float = 1.0) -> list[str]:
        """The keys of the tokens alive under ``key`` now (waits for the answers)."""
        replies = self.session.liveliness().get(key, timeout=timeout)
        return [str(r.ok.key_expr) for r in replies if r.ok is not None]

    def close(self) -> None:
        """Undeclare everything and close the session."""
        if self.closed:
            return
        self.closed = True
        from schemas.runtime.session import QUIC_SESSIONS

        if id(self.session) not in QUIC_SESSIONS:  # TCP and TLS close at once
            self._shut()
            return
        # Over QUIC, an undeclaration (each up to 5 s) and zenoh's close (up to 10 s) waited
        # for peers that had just gone (an agent stopping after the coordinator took 26 s):
        # bounded here; the process's exit ends the rest.
        closer = threading.Thread(target=self._shut_quietly, name="zenoh-close", daemon=True)
        closer.start()
        closer.join(CLOSE_TIMEOUT)  # to its end: an exit beside it, inside zenoh, aborts
        if closer.is_alive():
            global CLOSE_PENDING
            CLOSE_PENDING = True
            log.warning("the zenoh session did not close within %.1f s: left to the exit",
                        CLOSE_TIMEOUT)

    def _shut(self) -> None:
        """Undeclare everything (what is already gone is let be) and close the session."""
        for entity in reversed(self._keep):
            with contextlib.suppress(Exception):  # already gone with the session
                entity.undeclare()
        self._keep.clear()
        self.session.close()

    def _shut_quietly(self) -> None:
        with contextlib.suppress(Exception):  # on its own thread: nobody to tell
            self._shut()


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
                loop.call_soon_threadsafe(_settle, future, None, exc)
            else:
                loop.call_soon_threadsafe(_settle, future, None, None)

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
