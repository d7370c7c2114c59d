"""The process's zenoh I/O: publishers that never block, and inboxes that zenoh fills and the
owning thread drains (no Python runs on zenoh's threads per message, so no lock is needed).
Which thread owns what, and why: :mod:`runtime.threads`."""

from __future__ import annotations

import collections
import contextlib
import logging
import select
import socket
import threading
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Generic, Protocol, Self, TypeVar

from runtime.session import open_session_with_quic
from schemas.codec import Message
from schemas.errors import SchemaError

if TYPE_CHECKING:
    from runtime.security import Security



class Decodable(Protocol):
    """What an inbox decodes: a message class, or a decoder into arrays
    (:mod:`schemas.rows`)."""

    @classmethod
    def decode(cls, payload: bytes) -> Self:
        """The payload's value; SchemaError if it is not valid."""
        ...


M = TypeVar("M", bound=Decodable)
log = logging.getLogger("co3mandr.bridge")
CLOSE_TIMEOUT = 1.0  # s a session's close may take before a stopping process goes on
CLOSER = "zenoh-close"  # the name of the thread a bounded close runs on
LOG_EVERY = 5.0  # s between two log lines about the invalid messages of one key


def close_pending() -> bool:
    """True while a bounded close (:meth:`Bridge.close`) still runs on its thread: the process
    must then leave with ``os._exit`` (the interpreter's own exit would tear that thread down
    inside zenoh and abort)."""
    return any(t.name == CLOSER and t.is_alive() for t in threading.enumerate())


def open_bridge(listen: Sequence[str] = (), connect: Sequence[str] = (), mode: str = "peer",
                config_file: str | None = None, security: Security | None = None) -> Bridge:
    """A :class:`Bridge` on a new session (:func:`runtime.session.open_session`'s arguments)
    that knows its transport."""
    session, quic = open_session_with_quic(listen, connect, mode, config_file, security)
    return Bridge(session, bounded_close=quic)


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
        return [message for _key, message in self.drain_keyed(limit)]

    def drain_keyed(self, limit: int = 4096) -> list[tuple[str, M]]:
        """:meth:`drain`, each message with the key it came on (a wildcard subscriber's
        reader checks that the message is its key's)."""
        out: list[tuple[str, M]] = []
        try_recv = self._subscriber.try_recv
        decode, cls = self._bridge.decode, self._cls
        for _ in range(limit):
            sample = try_recv()
            if sample is None:
                break
            key = str(sample.key_expr)
            message = decode(cls, sample.payload.to_bytes(), key)
            if message is not None:
                out.append((key, message))
        return out

    def newest(self) -> M | None:
        """Only the newest valid message since the last drain."""
        messages = self.drain()
        return messages[-1] if messages else None


class WakingInbox(Generic[M]):
    """An :class:`Inbox` that can be waited on, beside sockets: zenoh's thread keeps each
    sample's bytes and writes one byte to a socket pair, so the owning thread may block in
    ``select`` on :meth:`fileno` (the sim on its own clock waits for the coordinator's
    answers beside its modules' commands; a coordinator on the sim's clock waits for its
    ticks). The one callback of ours on zenoh's thread: a store and a send, no decoding."""

    def __init__(self, bridge: Bridge, cls: type[M], capacity: int) -> None:
        self._bridge, self._cls = bridge, cls
        self._queue: collections.deque[tuple[bytes, str]] = collections.deque(maxlen=capacity)
        self._read, self._write = socket.socketpair()
        self._read.setblocking(False)
        self._write.setblocking(False)

    def on_sample(self, sample: Any) -> None:
        """zenoh's thread: keep the sample, wake the owner."""
        self._queue.append((sample.payload.to_bytes(), str(sample.key_expr)))
        with contextlib.suppress(OSError):  # full: a wake-up is pending anyway; closed: gone
            self._write.send(b"\0")

    def fileno(self) -> int:
        """The socket that is readable while samples wait (for ``select``)."""
        return self._read.fileno()

    def wait(self, timeout: float) -> bool:
        """Block until a sample waits or ``timeout`` s pass; True if one waits."""
        if self._queue:
            return True
        readable, _, _ = select.select([self._read], [], [], max(timeout, 0.0))
        return bool(readable) or bool(self._queue)

    def drain(self) -> list[M]:
        """The valid messages received since the last drain, oldest first."""
        with contextlib.suppress(OSError):
            while self._read.recv(4096):
                pass
        out: list[M] = []
        queue = self._queue
        while queue:
            payload, key = queue.popleft()
            message = self._bridge.decode(self._cls, payload, key)
            if message is not None:
                out.append(message)
        return out

    def undeclare(self) -> None:
        """Close the socket pair (the bridge's close)."""
        self._read.close()
        self._write.close()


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
        return [sample.payload.to_bytes() for sample in self._samples()]

    def drain_keys(self) -> list[str]:
        """The key expressions of the valid replies since the last drain (a liveliness
        query's: the tokens alive)."""
        return [str(sample.key_expr) for sample in self._samples()]

    def _samples(self) -> list[Any]:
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
                out.append(reply.ok)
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


class Bridge:
    """One process's view of the rig's traffic, and the buffers its owning thread drains."""

    def __init__(self, session: Any, bounded_close: bool = False) -> None:
        """``bounded_close``: the session has QUIC links, whose close is bounded
        (:meth:`close`); :func:`open_bridge` knows."""
        self.session = session
        self.bounded_close = bounded_close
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

    def waking_inbox(self, key: str, cls: type[M], capacity: int = 1024) -> WakingInbox[M]:
        """Messages on ``key`` kept for the owning thread to wait for and drain."""
        inbox = WakingInbox(self, cls, capacity)
        self._keep.append(self.session.declare_subscriber(key, inbox.on_sample))
        self._keep.append(inbox)  # closed before its subscriber goes (the list runs backward)
        return inbox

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

    def token_request(self, key: str, timeout: float = 1.0) -> Request:
        """Ask which liveliness tokens under ``key`` are alive now; drain their keys later
        (:meth:`Request.drain_keys`; never blocks)."""
        import zenoh

        replies = self.session.liveliness().get(key, zenoh.handlers.FifoChannel(64),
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

    def subscribe_raw(self, key: str, handler: Callable[[bytes, str], object]) -> None:
        """Call ``handler(payload, key)`` on zenoh's thread for every sample on ``key``,
        undecoded: for a recorder of many messages that decodes only what it reads."""

        def callback(sample: Any) -> None:
            if not self.closed:
                handler(sample.payload.to_bytes(), str(sample.key_expr))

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

    def close(self) -> bool:
        """Undeclare everything and close the session; True when the close is still pending
        on its thread (then :func:`close_pending` holds until it ends)."""
        if self.closed:
            return close_pending()
        self.closed = True
        if not self.bounded_close:  # TCP and TLS close at once
            self._shut()
            return False
        # Over QUIC, an undeclaration (each up to 5 s) and zenoh's close (up to 10 s) waited
        # for peers that had just gone (an agent stopping after the coordinator took 26 s):
        # bounded here; the process's exit ends the rest.
        closer = threading.Thread(target=self._shut_quietly, name=CLOSER, daemon=True)
        closer.start()
        closer.join(CLOSE_TIMEOUT)  # to its end: an exit beside it, inside zenoh, aborts
        if closer.is_alive():
            log.warning("the zenoh session did not close within %.1f s: left to the exit",
                        CLOSE_TIMEOUT)
            return True
        return False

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
