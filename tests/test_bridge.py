"""The thread bridge and the service lifecycle, directly: the mailbox, the paced loop, a
service's tasks and clean stop, the drained zenoh buffers (one real session on 127.0.0.1)."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Awaitable, Iterator

import pytest

from co3mandr.rig.launch import free_port
from runtime.bridge import Bridge, open_bridge
from runtime.lifecycle import Service
from runtime.registry import Registry
from runtime.session import endpoint
from runtime.threads import Mailbox, Paced
from schemas import keys
from schemas.messages import EStop, OperatorReply


@pytest.fixture
def bridge() -> Iterator[Bridge]:
    b = open_bridge([endpoint(free_port())], [])
    yield b
    b.close()


def _until(predicate, timeout: float = 5.0) -> bool:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    for _ in range(int(timeout / 0.01) + 1):
        if predicate():
            return True
        if time.monotonic() > end:
            break
        time.sleep(0.01)
    return bool(predicate())


async def test_mailbox_runs_jobs_on_the_owner_and_returns_results() -> None:
    box = Mailbox()
    ran_on: list[str] = []
    stop = threading.Event()

    def owner() -> None:
        for _ in range(2000):
            box.drain()
            if stop.wait(0.001):
                box.drain()
                return

    thread = threading.Thread(target=owner, name="owner")
    thread.start()
    try:
        result = await asyncio.wait_for(box.call(lambda: ran_on.append(
            threading.current_thread().name) or 42), 5.0)
        assert result == 42 and ran_on == ["owner"]

        def fails() -> None:
            raise ValueError("no")

        with pytest.raises(ValueError, match="no"):
            await asyncio.wait_for(box.call(fails), 5.0)
    finally:
        stop.set()
        thread.join(5.0)


def test_paced_steps_at_its_period_and_skips_a_stall() -> None:
    times: list[float] = []

    def step(now: float) -> None:
        times.append(now)
        if len(times) == 20:
            time.sleep(0.2)  # a stall of 100 periods

    pacer = Paced(0.002, step, resync_after=0.05)
    pacer.run(duration=0.4)
    assert pacer.resyncs >= 1
    # after the stall it starts afresh: not the 100 missed steps in a burst (at 2 ms, 20 ms
    # hold 10 steps; a loaded VM may bunch a few)
    resumed = times[20]
    assert sum(1 for t in times[20:] if t - resumed < 0.02) <= 40
    # 0.4 s at 2 ms less the 0.2 s stall is 100 steps; catching up instead of skipping would
    # make 200; a loaded VM loses a few more to late wake-ups
    assert 50 <= pacer.steps <= 150


class _Counter(Service):
    name = "counter"

    def __init__(self, bridge: Bridge, fail_after: int | None = None) -> None:
        super().__init__(bridge)
        self.steps = 0
        self.finished = 0
        self.fail_after = fail_after
        self._halt = threading.Event()

    def _loop(self) -> None:
        while not self._halt.wait(0.001):
            self.steps += 1
            if self.fail_after is not None and self.steps >= self.fail_after:
                raise RuntimeError("the loop broke")

    def tasks(self) -> dict[str, Awaitable[object]]:
        return {"loop": self.thread(self._loop, "counter-loop")}

    def halt(self) -> None:
        self._halt.set()

    async def finish(self) -> None:
        self.finished += 1


async def test_a_service_runs_until_stopped_and_finishes_cleanly(bridge: Bridge) -> None:
    service = _Counter(bridge)
    async with service:
        asyncio.get_running_loop().call_later(0.2, service.stop)
        await asyncio.wait_for(service.run(), 10.0)
    assert service.steps > 10 and service.finished == 1
    assert bridge.closed


async def test_a_failing_thread_ends_the_service_with_its_error(bridge: Bridge) -> None:
    service = _Counter(bridge, fail_after=5)
    with pytest.raises(ExceptionGroup) as info:
        async with service:
            await asyncio.wait_for(service.run(duration=10.0), 10.0)
    assert info.group_contains(RuntimeError, match="the loop broke")
    assert service.finished == 0  # no clean stop on top of a broken loop


def test_inboxes_tokens_queries_and_requests_drain_on_the_owner(bridge: Bridge) -> None:
    rig = "bridge-test"
    inbox = bridge.inbox(keys.estop(rig), EStop, 4)
    publisher = bridge.publisher(keys.estop(rig))
    got: list[EStop] = []
    publisher.put(EStop(engage=True, source="test"))
    assert _until(lambda: bool(got.extend(inbox.drain())) or bool(got))
    publisher.put(EStop(engage=False, source="test"))
    assert _until(lambda: bool(got.extend(inbox.drain())) or len(got) >= 2)
    assert [e.engage for e in got] == [True, False]
    # an invalid message is counted when drained, never delivered
    publisher.put_bytes(b"\x93junk")
    assert _until(lambda: bool(got.extend(inbox.drain())) or bridge.invalid >= 1)
    assert len(got) == 2

    tokens = bridge.tokens(keys.alive_module(rig))
    token = bridge.token(keys.alive_module(rig, "m1"))
    events: list[tuple[str, bool]] = []
    assert _until(lambda: bool(events.extend(tokens.drain())) or bool(events))
    assert events[0] == (keys.alive_module(rig, "m1"), True)
    token.undeclare()
    assert _until(lambda: bool(events.extend(tokens.drain())) or events[-1][1] is False)

    queries = bridge.queries(keys.coordinator_cmd(rig))
    request = bridge.request(keys.coordinator_cmd(rig, "status"), b"", timeout=3.0)
    answered = [0]

    def answer(key: str, _payload: bytes) -> bytes:
        return OperatorReply(ok=True, message=key).encode()

    assert _until(lambda: bool(answered.__setitem__(0, answered[0] + queries.drain(answer)))
                  or answered[0] > 0)
    replies: list[bytes] = []
    assert _until(lambda: bool(replies.extend(request.drain())) or bool(replies))
    assert OperatorReply.decode(replies[0]).message == keys.coordinator_cmd(rig, "status")


def test_the_registry_loads_lazily_and_names_what_it_knows(monkeypatch: pytest.MonkeyPatch
                                                           ) -> None:
    registry = Registry("widget", {"json": "json:dumps", "broken": "no_such_module_x:thing"},
                        group="co3mandr.test-widgets")
    assert registry.get("json")([1]) == "[1]"
    with pytest.raises(ValueError, match="unknown widget 'nope'; known: broken, json"):
        registry.get("nope")
    with pytest.raises(ValueError, match=r"widget 'broken' .* cannot be loaded"):
        registry.get("broken")
    registry.register("mine", len)
    assert registry.get("mine") is len and "mine" in registry

    class _Entry:
        name, value = "plugged", "math:sqrt"

    import runtime.registry as module

    monkeypatch.setattr(module.metadata, "entry_points",
                        lambda group: [_Entry()] if group == "co3mandr.test-widgets" else [])
    plugged = Registry("widget", {}, group="co3mandr.test-widgets")
    assert plugged.names() == ["plugged"] and plugged.get("plugged")(9.0) == 3.0


def test_invalid_messages_are_counted_and_their_log_rate_limited(
        bridge: Bridge, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch) -> None:
    import runtime.bridge as module

    clock = [100.0]
    monkeypatch.setattr(module.time, "monotonic", lambda: clock[0])
    with caplog.at_level("WARNING", logger="co3mandr.bridge"):
        for _ in range(50):
            assert bridge.decode(EStop, b"\x93junk", "co3mandr/r/estop") is None
            clock[0] += 0.01  # 50 in half a second: one line
        clock[0] += module.LOG_EVERY
        bridge.decode(EStop, b"\x93junk", "co3mandr/r/estop")
        bridge.decode(EStop, b"\x93junk", "co3mandr/r/other")  # another key logs on its own
    assert bridge.invalid == 52
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 3, lines
    assert "co3mandr/r/estop (51 so far)" in lines[1] and "co3mandr/r/other" in lines[2]


def test_a_token_request_names_the_tokens_alive_now(bridge: Bridge) -> None:
    rig = "bridge-test"
    token = bridge.token(keys.alive_module(rig, "m1"))
    request = bridge.token_request(keys.alive_module(rig, "m1"), timeout=3.0)
    seen: list[str] = []
    assert _until(lambda: bool(seen.extend(request.drain_keys())) or bool(seen))
    assert seen == [keys.alive_module(rig, "m1")]
    token.undeclare()
    gone = bridge.token_request(keys.alive_module(rig, "m1"), timeout=0.5)
    assert _until(lambda: bool(seen.extend(gone.drain_keys())) or gone.expired(time.monotonic()))
    assert seen == [keys.alive_module(rig, "m1")]


def test_the_coordinator_asks_again_for_a_token_read_gone_while_states_come(
        bridge: Bridge) -> None:
    """A module whose token's end arrived after its new start (a link re-established after a
    stall) is taken back once its states flow and the liveliness query finds its token."""
    from coordinator.service import Coordinator
    from schemas.messages import ModuleMode, ModuleState
    from schemas.rigfile import load_rig
    from tests.support.rigs import PAPER_RIG

    rig = load_rig(PAPER_RIG)
    coordinator = Coordinator(rig, bridge)
    coordinator.start()
    module = rig.module_ids[0]
    token = bridge.token(keys.alive_module(rig.name, module))
    member = coordinator.core.membership.members[module]
    now = time.monotonic()
    assert _until(lambda: bool(coordinator.take_inputs(time.monotonic())) or member.alive)
    coordinator.core.on_alive(module, False)  # the late end of its old token
    states = bridge.publisher(keys.module_state(rig.name, module))
    seq = [0]

    def state_put() -> bool:
        seq[0] += 1
        states.put(ModuleState(id=module, seq=seq[0], mode=ModuleMode.STANDBY, tension=0.0,
                               tension_cmd=0.0, u=(1.0, 0.0, 0.0), length=1.0, speed=0.0,
                               current=0.0))
        coordinator.take_inputs(time.monotonic())
        return member.alive

    assert not member.alive
    assert _until(state_put, timeout=5.0), "taken back"
    assert time.monotonic() - now < 5.0
    token.undeclare()


def test_the_coordinator_takes_a_state_only_from_its_own_modules_key_or_computer(
        bridge: Bridge) -> None:
    """Access control checks who puts on a key, not what the message says: a state on
    another module's key, a batch on another computer's key, and a batch's state of a module
    the rig file does not give that computer are each dropped and counted."""
    import dataclasses

    from coordinator.service import Coordinator
    from schemas.messages import ModuleMode, ModuleState, ModuleStates
    from schemas.rigfile import load_rig
    from tests.support.rigs import PAPER_RIG

    plain = load_rig(PAPER_RIG)
    rig = dataclasses.replace(plain, modules=tuple(
        dataclasses.replace(m, computer=m.id.split("-")[0]) for m in plain.modules))
    coordinator = Coordinator(rig, bridge)
    coordinator.start()

    def state(module_id: str, seq: int) -> ModuleState:
        return ModuleState(id=module_id, seq=seq, mode=ModuleMode.STANDBY, tension=0.0,
                           tension_cmd=0.0, u=(1.0, 0.0, 0.0), length=1.0, speed=0.0,
                           current=0.0)

    name = rig.name
    bridge.publisher(keys.module_state(name, "left-up")).put(state("left-up", 1))  # its own
    bridge.publisher(keys.module_state(name, "left-low")).put(state("right-up", 1))
    left = bridge.publisher(keys.computer_states(name, "left"))
    left.put(ModuleStates(computer="left", states=(state("left-low", 2), state("right-low", 2))))
    left.put(ModuleStates(computer="right", states=(state("right-up", 3),)))
    taken: list[tuple[str, int]] = []
    invalid = bridge.invalid
    for _ in range(200):  # bounded: until all four messages have come
        rows = coordinator.checked_states()
        taken += list(zip(rows.ids, rows.seq.tolist(), strict=True))
        if bridge.invalid - invalid >= 3 and len(taken) >= 2:
            break
        time.sleep(0.01)
    assert sorted(taken) == [("left-low", 2), ("left-up", 1)]
    assert bridge.invalid - invalid == 3
