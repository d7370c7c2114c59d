"""Runs kept as MCAP files: ``co3mandr record`` (and ``launch --record``), ``record
--recover``, and reading a run back (for ``replay`` and ``plot``).

A recording holds every message on ``co3mandr/<rig>/**``: one channel per key, its topic the
key, each message as JSON with its type's JSON Schema (:mod:`schemas.catalog`), so that
Foxglove and any MCAP reader decode it without our code; the rig file as an attachment; the
software version, the command line and the rig as metadata. Written with the foxglove-sdk's
MCAP writer (zstd chunks, a chunk at least every second), read with the ``mcap`` package.

The recorder never stalls the rig: zenoh's thread only appends the raw sample to a bounded
queue (counting what it drops when the queue is full); the recorder's own thread decodes and
writes. It is a process of its own beside the rig's.
"""

from __future__ import annotations

import collections
import json
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack

from schemas import keys
from schemas.catalog import json_schema, message_of
from schemas.codec import Message

QUEUE = 200_000  # samples waiting to be written (about a minute of a four-module rig)
FLUSH = 1.0  # s between chunks: what a SIGKILL can lose
CHUNK = 1 << 20  # bytes (uncompressed) of a chunk, at most
METADATA = "co3mandr"


def version() -> str:
    """The installed co3mandr's version."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as installed

    try:
        return installed("co3mandr")
    except PackageNotFoundError:
        return "unknown"


class Recorder:
    """Record one rig's wire from a zenoh session into ``out`` (refused if it exists)."""

    def __init__(self, session: Any, rig_name: str, rig_file: Path, out: Path,
                 command_line: str, capacity: int = QUEUE) -> None:
        import foxglove
        from foxglove.mcap import MCAPWriteOptions

        if out.exists():
            raise FileExistsError(f"{out} already exists: not overwritten")
        out.parent.mkdir(parents=True, exist_ok=True)
        self.rig_name = rig_name
        self.capacity = capacity
        self.received = 0
        self.recorded = 0
        self.dropped = 0  # the queue was full
        self.invalid: dict[str, int] = {}  # key -> samples that were not a message map
        self.channels: dict[str, Any] = {}
        self._queue: collections.deque[tuple[int, str, bytes]] = collections.deque()
        self._context = foxglove.Context()
        self._foxglove = foxglove
        self._lock = threading.Lock()
        # subscribed before the file exists: a launcher that sees the file knows it records
        self._subscriber = session.declare_subscriber(keys.rig_all(rig_name), self._receive)
        self._writer = foxglove.open_mcap(
            str(out), context=self._context,
            writer_options=MCAPWriteOptions(chunk_size=CHUNK, compression_threads=0))
        now = time.time_ns()
        data = rig_file.read_bytes()
        self._writer.attach(log_time=now, create_time=int(rig_file.stat().st_mtime_ns),
                            name=rig_file.name, media_type="application/toml", data=data)
        self._writer.write_metadata(METADATA, {
            "version": version(), "command": command_line, "rig": rig_name,
            "rig_file": str(rig_file), "started": f"{now / 1e9:.6f}"})

    def _receive(self, sample: Any) -> None:
        """On zenoh's thread: keep the raw sample, or count it dropped; nothing else."""
        self.received += 1
        if len(self._queue) >= self.capacity:
            self.dropped += 1
            return
        self._queue.append((time.time_ns(), str(sample.key_expr), sample.payload.to_bytes()))

    def _channel(self, key: str) -> Any | None:
        channel = self.channels.get(key)
        if channel is None and key not in self.channels:
            try:
                cls = message_of(key)
            except ValueError:
                cls = None  # a key outside the contract: not recorded
            if cls is not None:
                schema = self._foxglove.Schema(name=cls.NAME, encoding="jsonschema",
                                               data=json.dumps(json_schema(cls)).encode())
                channel = self._foxglove.Channel(key, schema=schema, message_encoding="json",
                                                 context=self._context)
            self.channels[key] = channel
        return channel

    def drain(self) -> int:
        """Write every sample waiting (the recorder's thread); how many were written."""
        written = 0
        with self._lock:
            queue = self._queue
            for _ in range(len(queue)):
                stamp, key, payload = queue.popleft()
                channel = self._channel(key)
                if channel is None:
                    continue
                try:
                    data = msgpack.unpackb(payload, raw=False, strict_map_key=False)
                except Exception:  # msgpack raises many types for bad bytes
                    data = None
                if not isinstance(data, dict):
                    self.invalid[key] = self.invalid.get(key, 0) + 1
                    continue
                channel.log(data, log_time=stamp)
                written += 1
            self.recorded += written
        return written

    def flush(self) -> None:
        """End the current chunk on disk (what a killed recorder leaves is readable)."""
        with self._lock:
            self._writer.flush()

    def close(self) -> None:
        """Write what is waiting, the summary and the footer."""
        self._subscriber.undeclare()
        self.drain()
        self._writer.close()

    def summary(self) -> str:
        """One line: what was recorded, dropped and refused."""
        bad = sum(self.invalid.values())
        return (f"{self.recorded} messages on {sum(c is not None for c in self.channels.values())}"
                f" keys recorded, {self.dropped} dropped (the recorder fell behind), {bad} not "
                f"a message")


def run_record(session: Any, rig_name: str, rig_file: Path, out: Path, command_line: str,
               duration: float | None, stop: threading.Event) -> Recorder:
    """Record until ``stop`` is set or ``duration`` s pass; the recorder, closed."""
    recorder = Recorder(session, rig_name, rig_file, out, command_line)
    start = time.monotonic()
    last_flush = start
    try:
        while not stop.wait(0.05):
            recorder.drain()
            now = time.monotonic()
            if now - last_flush >= FLUSH:
                recorder.flush()
                last_flush = now
            if duration is not None and now - start >= duration:
                break
    finally:
        recorder.close()
    return recorder


# --------------------------------------------------------------------------- reading


@dataclass
class Run:
    """A recording read back: every message in log-time order, and what the file says of
    itself."""

    path: Path
    messages: list[tuple[int, str, str, dict[str, Any]]] = field(default_factory=list)
    """(log time ns, key, schema name, message as a map)."""
    schemas: dict[str, bytes] = field(default_factory=dict)  # name -> JSON Schema
    attachments: dict[str, bytes] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete: bool = True  # False: cut off (a killed recorder), read up to its last chunk

    @property
    def rig_name(self) -> str:
        """The recorded rig's name."""
        name = self.metadata.get(METADATA, {}).get("rig")
        if name:
            return name
        return keys.parse(self.messages[0][1]).rig if self.messages else ""

    def of(self, topic: str, cls: type[Message] | None = None
           ) -> dict[str, list[tuple[float, Any]]]:
        """Per key, the (seconds since the first message, message) on ``topic``
        (``module/state``...), as maps, or built and checked as ``cls``."""
        t0 = self.messages[0][0] if self.messages else 0
        out: dict[str, list[tuple[float, Any]]] = {}
        for stamp, key, _, data in self.messages:
            try:
                if keys.parse(key).topic != topic:
                    continue
            except ValueError:
                continue
            out.setdefault(key, []).append(((stamp - t0) / 1e9,
                                            cls.from_dict(data) if cls else data))
        return out


    def per_module(self, topic: str) -> dict[str, list[tuple[float, Any]]]:
        """Per module, the (seconds since the first message, map) on a per-module topic
        (``module/state``, ``module/setpoint``), those that came in a module computer's
        batches included, in the order they came."""
        from schemas.catalog import BATCHES

        out: dict[str, list[tuple[float, Any]]] = {}
        for key, series in self.of(topic).items():
            out.setdefault(key.split("/")[-2], []).extend(series)
        batch = BATCHES.get(topic)
        if batch is not None:
            for series in self.of(batch[0]).values():
                for t, data in series:
                    for item in data.get(batch[1], ()):
                        out.setdefault(str(item.get("id")), []).append((t, item))
        for series in out.values():
            series.sort(key=lambda e: e[0])
        return out


def read_run(path: Path) -> Run:
    """Read a recording; one cut off (no summary: a killed recorder) is read record by record
    up to its last whole chunk. ValueError if it is not an MCAP file."""
    from mcap.exceptions import McapError
    from mcap.records import Attachment, Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    run = Run(Path(path))
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False, emit_chunks=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                    run.schemas[record.name] = record.data
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    channel = channels[record.channel_id]
                    schema = schemas[channel.schema_id]
                    run.messages.append((record.log_time, channel.topic, schema.name,
                                         json.loads(record.data)))
                elif isinstance(record, Attachment):
                    run.attachments[record.name] = record.data
                elif isinstance(record, Metadata):
                    run.metadata[record.name] = dict(record.metadata)
        except (McapError, EOFError, ValueError, KeyError) as exc:
            if not run.messages and not schemas:
                raise ValueError(f"{path} is not a readable MCAP file: {exc}") from None
            run.complete = False
    run.messages.sort(key=lambda m: m[0])
    return run


def recover(path: Path, out: Path) -> Run:
    """Rewrite what a cut-off recording holds as a whole MCAP file ``out``; what was read."""
    from mcap.writer import CompressionType, Writer

    if out.exists():
        raise FileExistsError(f"{out} already exists: not overwritten")
    run = read_run(path)
    with open(out, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile="", library=f"co3mandr {version()} recover")
        schema_ids = {name: writer.register_schema(name, "jsonschema", data)
                      for name, data in run.schemas.items()}
        channel_ids: dict[str, int] = {}
        for stamp, key, schema, message in run.messages:
            if key not in channel_ids:
                channel_ids[key] = writer.register_channel(key, "json", schema_ids[schema])
            writer.add_message(channel_ids[key], stamp, json.dumps(message).encode(), stamp)
        for name, attached in run.attachments.items():
            writer.add_attachment(0, 0, name, "application/toml", attached)
        for name, values in run.metadata.items():
            writer.add_metadata(name, {**values, "recovered_from": str(path)})
        writer.finish()
    return run


def replay(session: Any, run: Run, speed: float, stop: threading.Event,
           wait: float = 0.0, linger: float = 0.5) -> int:
    """Put every message of ``run`` on its key with its recorded timing (scaled by
    ``speed``) until the end or ``stop``, after up to ``wait`` s for a subscriber of every
    key; how many were put. A publisher that falls behind blocks (its timing slips, nothing
    is lost), and the publishers stay declared ``linger`` s after the last put, since zenoh
    has no flush and a message still queued when its session closes is lost."""
    import zenoh

    keys = list(dict.fromkeys(key for _, key, _, _ in run.messages))
    publishers = {key: session.declare_publisher(
        key, congestion_control=zenoh.CongestionControl.BLOCK) for key in keys}

    def unmatched() -> list[str]:
        return [key for key, p in publishers.items() if not p.matching_status.matching]

    waiting = unmatched() if wait > 0 else []
    for _ in range(int(wait / 0.05)):  # bounded: until every key has a listener, or ``wait``
        if not waiting or stop.wait(0.05):
            break
        waiting = unmatched()
    if waiting:
        print(f"no subscriber of {len(waiting)} of {len(keys)} keys after {wait:g} s "
              f"(first: {waiting[0]}): replaying anyway", flush=True)
    start = time.monotonic()
    sent = 0
    for due, key, payload in iter_replay(run, speed):
        ahead = start + due - time.monotonic()
        if ahead > 0.0005 and stop.wait(ahead):
            break
        if stop.is_set():
            break
        publishers[key].put(payload)
        sent += 1
    if sent:
        stop.wait(linger)
    for declared in publishers.values():
        declared.undeclare()
    return sent


def iter_replay(run: Run, speed: float = 1.0) -> Iterator[tuple[float, str, bytes]]:
    """(seconds from the start at ``speed``, key, msgpack payload as it went on the wire) of
    every message of a run, in order."""
    if speed <= 0:
        raise ValueError(f"speed must be > 0, got {speed}")
    t0 = run.messages[0][0] if run.messages else 0
    for stamp, key, _, data in run.messages:
        yield (stamp - t0) / 1e9 / speed, key, msgpack.packb(data, use_bin_type=True)
