"""The wire contract over zenoh: typed publishers, validating subscribers, liveliness.

zenoh-python runs callbacks on its own threads. A :class:`Bus` decodes and validates each
sample on that thread (cheap), then hands the message to the process's asyncio loop through
``loop.call_soon_threadsafe``, or calls the handler in place when it has no loop (the sim's
stepping thread only stores the newest command). An invalid message is counted, logged at most
once every few seconds per key, and dropped: it never stops a loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from typing import Any, Generic, TypeVar

from schemas.errors import SchemaError
from schemas.messages import Message

M = TypeVar("M", bound=Message)
log = logging.getLogger("co3mandr.bus")
LOG_EVERY = 5.0  # s between two log lines about the invalid messages of one key


class Publisher:
    """A declared zenoh publisher for one message type's key."""

    def __init__(self, bus: Bus, key: str) -> None:
        self.key = key
        self._bus = bus
        self._pub = bus.session.declare_publisher(key)

    def put(self, message: Message) -> None:
        """Encode and publish (nothing once the bus is closed: the process is stopping)."""
        if not self._bus.closed:
            self._pub.put(message.encode())

    def undeclare(self) -> None:
        """Stop publishing on this key."""
        self._pub.undeclare()


class Channel(Generic[M]):
    """A subscriber whose samples wait in zenoh's buffer until ``drain``."""

    def __init__(self, bus: Bus, subscriber: Any, cls: type[M]) -> None:
        self._bus, self._subscriber, self._cls = bus, subscriber, cls

    def drain(self, limit: int = 4096) -> list[M]:
        """The valid messages received since the last drain, oldest first."""
        out: list[M] = []
        for _ in range(limit):
            sample = self._subscriber.try_recv()
            if sample is None:
                break
            message = self._bus._decode(self._cls, sample)
            if message is not None:
                out.append(message)
        return out


class Bus:
    """One process's view of the rig's traffic."""

    def __init__(self, session: Any, loop: asyncio.AbstractEventLoop | None = None) -> None:
        self.session = session
        self.loop = loop
        self.invalid = 0
        self._last_log: dict[str, float] = {}
        self._keep: list[Any] = []  # declared entities live as long as the bus
        self.closed = False

    def _deliver(self, handler: Callable[..., object], inline: bool, *args: Any) -> None:
        """Run ``handler(*args)`` here (``inline``, or with no loop) or hand it to the loop;
        nothing once the bus is closed."""
        if self.closed:
            return
        if inline or self.loop is None:
            handler(*args)
        else:
            # RuntimeError: the loop is closing, the process is stopping
            with contextlib.suppress(RuntimeError):
                self.loop.call_soon_threadsafe(handler, *args)

    def _decode(self, cls: type[M], sample: Any) -> M | None:
        """A sample's message, or None (counted and logged) if it is not a valid ``cls``."""
        try:
            return cls.decode(sample.payload.to_bytes())
        except SchemaError as exc:
            self._invalid(str(sample.key_expr), str(exc))
            return None

    def _invalid(self, key: str, problem: str) -> None:
        self.invalid += 1
        now = time.monotonic()
        if now - self._last_log.get(key, -LOG_EVERY) >= LOG_EVERY:
            self._last_log[key] = now
            log.warning("dropped an invalid message on %s (%d so far): %s", key, self.invalid,
                        problem)

    def publisher(self, key: str) -> Publisher:
        """A publisher for ``key``."""
        return Publisher(self, key)

    def subscribe(self, key: str, cls: type[M], handler: Callable[[M, str], object],
                  inline: bool = False) -> None:
        """Call ``handler(message, key)`` for every valid ``cls`` message on ``key``: in the
        loop, or with ``inline`` on zenoh's thread (for handlers that only store data)."""

        def callback(sample: Any) -> None:
            message = self._decode(cls, sample)
            if message is not None:
                self._deliver(handler, inline, message, str(sample.key_expr))

        self._keep.append(self.session.declare_subscriber(key, callback))

    def channel(self, key: str, cls: type[M], capacity: int = 1024) -> Channel[M]:
        """Messages on ``key`` kept in zenoh's ring buffer (the oldest dropped when full) until
        the caller drains them: no Python runs on zenoh's thread, so a stepping loop that
        drains once a period costs no thread hand-over per message."""
        import zenoh

        subscriber = self.session.declare_subscriber(key, zenoh.handlers.RingChannel(capacity))
        self._keep.append(subscriber)
        return Channel(self, subscriber, cls)

    def liveliness(self, key: str, handler: Callable[[str, bool], None],
                   inline: bool = False) -> None:
        """Call ``handler(token_key, alive)`` as tokens under ``key`` appear and go, starting
        with those alive now: in the loop, or with ``inline`` on zenoh's thread (the quickest
        reaction to a peer that is gone)."""
        import zenoh

        def callback(sample: Any) -> None:
            alive = sample.kind == zenoh.SampleKind.PUT
            self._deliver(handler, inline, str(sample.key_expr), alive)

        self._keep.append(self.session.liveliness().declare_subscriber(key, callback,
                                                                       history=True))

    def token(self, key: str) -> Any:
        """Declare a liveliness token (it goes when the process does)."""
        token = self.session.liveliness().declare_token(key)
        self._keep.append(token)
        return token

    def tokens_alive(self, key: str, timeout: float = 1.0) -> list[str]:
        """The keys of the tokens alive under ``key`` now."""
        replies = self.session.liveliness().get(key, timeout=timeout)
        return [str(r.ok.key_expr) for r in replies if r.ok is not None]

    def queryable(self, key: str, answer: Callable[[str, bytes], bytes]) -> None:
        """Answer queries on ``key`` with ``answer(query_key, request_payload)`` (on zenoh's
        thread: keep it short and thread-safe)."""

        def callback(query: Any) -> None:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            try:
                reply = answer(str(query.key_expr), payload)
            except Exception as exc:  # a bad request must not kill the queryable
                log.warning("query on %s failed: %s", query.key_expr, exc)
                return
            query.reply(query.key_expr, reply)

        self._keep.append(self.session.declare_queryable(key, callback))

    def query(self, key: str, payload: bytes = b"", timeout: float = 2.0) -> list[bytes]:
        """Ask ``key``'s queryables; the payloads of their valid replies."""
        replies = self.session.get(key, payload=payload, timeout=timeout)
        return [r.ok.payload.to_bytes() for r in replies if r.ok is not None]

    def close(self) -> None:
        """Undeclare everything and close the session."""
        self.closed = True
        for entity in reversed(self._keep):
            with contextlib.suppress(Exception):  # already gone with the session
                entity.undeclare()
        self._keep.clear()
        self.session.close()
