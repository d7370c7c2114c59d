"""The coordinator's states as arrays (issue 33): the decoders into values give exactly the
messages' decodes and errors, and the core on arrays gives exactly the tensions and estimates
that it gave on one state at a time before, on every shipped rig."""

from __future__ import annotations

import dataclasses
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from co3mandr.shipped import shipped_rigs
from coordinator.intake import FEW
from coordinator.membership import Membership
from schemas.errors import SchemaError
from schemas.messages import ModuleMode, ModuleState, ModuleStates
from schemas.rig import Rig
from schemas.rows import OneState, StateBatch, StateRows
from tests.support import cycles
from tests.support.states import POSE, states_at
from tests.test_messages import MESSAGES, junk

batches = MESSAGES[ModuleStates]


def values(state: ModuleState) -> tuple[Any, ...]:
    return tuple(getattr(state, f.name) for f in dataclasses.fields(state))


@given(batches)
@settings(max_examples=150, deadline=None)
def test_a_batch_decodes_to_its_states_values(batch: ModuleStates) -> None:
    decoded = StateBatch.decode(batch.encode())
    assert decoded.computer == batch.computer
    assert decoded.values == [values(s) for s in batch.states]
    rows = StateRows(decoded.values)
    assert [rows.state(k) for k in range(len(rows))] == list(batch.states)


@given(batches, st.data())
@settings(max_examples=300, deadline=None)
def test_a_bad_batch_raises_what_the_message_raises(batch: ModuleStates,
                                                     data: st.DataObject) -> None:
    """A batch, or one of its states, with a field replaced by junk or dropped: the decode
    into values refuses exactly what ``ModuleStates.decode`` refuses, with its error, and
    gives what it gives otherwise."""
    plain = batch.to_dict()
    target = plain
    if plain["states"] and data.draw(st.booleans()):
        target = plain["states"][data.draw(st.integers(0, len(plain["states"]) - 1))]
    key = data.draw(st.sampled_from(sorted(target)))
    if data.draw(st.booleans()):
        del target[key]
    else:
        target[key] = data.draw(junk)
    try:
        wire = msgpack.packb(plain, use_bin_type=True)
    except (OverflowError, ValueError):
        return
    try:
        expected = ModuleStates.decode(wire)
    except SchemaError as exc:
        with pytest.raises(SchemaError) as got:
            StateBatch.decode(wire)
        assert str(got.value) == str(exc)
        return
    decoded = StateBatch.decode(wire)
    assert (decoded.computer, decoded.values) == \
        (expected.computer, [values(s) for s in expected.states])


def test_a_batch_that_repeats_a_module_is_refused_as_the_message_refuses_it() -> None:
    state = states_at_paper()[0]
    wire = msgpack.packb({"v": 1, "computer": "c", "states": [state.to_dict()] * 2})
    with pytest.raises(SchemaError, match="repeat"):
        StateBatch.decode(wire)


@given(MESSAGES[ModuleState])
@settings(max_examples=100, deadline=None)
def test_one_state_decodes_to_its_values(state: ModuleState) -> None:
    assert OneState.decode(state.encode()).values == values(state)
    assert OneState.decode(state.encode()).id == state.id


def test_one_bad_state_raises_what_the_message_raises() -> None:
    plain = states_at_paper()[0].to_dict()
    plain["u"] = [1.0, 1.0, 0.0]
    wire = msgpack.packb(plain)
    with pytest.raises(SchemaError) as exc:
        ModuleState.decode(wire)
    with pytest.raises(SchemaError, match=f"^{exc.value.message}") as got:
        OneState.decode(wire)
    assert str(got.value) == str(exc.value)


def states_at_paper() -> list[ModuleState]:
    from schemas.rigfile import load_rig

    return states_at(load_rig(shipped_rigs()["paper-planar4"]), POSE)


def test_a_modules_later_states_of_one_drain_are_taken_after_its_first(paper_rig: Rig) -> None:
    """One drain with a module's states twice (a late cycle): taken together, as one by one,
    the newest kept and each judged in its order."""
    first = states_at(paper_rig, POSE, seq=10)
    second = [dataclasses.replace(s, seq=12, tension=s.tension + 5.0) for s in first]
    one, many = Membership(paper_rig), Membership(paper_rig)
    for m in (one, many):
        for module_id in paper_rig.module_ids:
            m.on_alive(module_id, True)
    for s in first + second[:2]:
        one.on_state(s, 1.0)
    many.on_states(StateRows.of(first + second[:2]), 1.0)
    for a, b in ((one.newest.tension, many.newest.tension), (one.newest.seq, many.newest.seq),
                 (one.loop_hz, many.loop_hz)):
        np.testing.assert_array_equal(a, b)
    assert many.members[first[0].id].state == second[0]
    assert many.members[first[3].id].state == first[3]
    assert many.passes(StateRows.of(first + second[:2]))[1][0].tolist() == [0, 1]


def test_a_state_of_another_rigs_module_is_dropped(paper_rig: Rig) -> None:
    members = Membership(paper_rig)
    stranger = dataclasses.replace(states_at(paper_rig, POSE)[0], id="stranger")
    members.on_states(StateRows.of([stranger]), 0.0)
    assert all(m.state is None for m in members.members.values())


@pytest.mark.parametrize("rig_name", sorted(shipped_rigs()))
def test_the_array_path_gives_todays_tensions_and_estimates(rig_name: str) -> None:
    """Issue 33's check: the coordinator's calls recorded on each shipped rig by the core as
    it was before its states became arrays (tests/support/cycles.py), replayed open loop with
    each step's states as one batch of arrays and one state at a time: the same members,
    setpoints, QP tensions and pose estimate in every cycle, to 1e-9."""
    events = cycles.load(rig_name)
    recorded = cycles.cycles_of(events)
    solved = [c for c in recorded if c.tensions.size]
    assert len(solved) > 80, "the recording lifts the payload"
    for batched in (True, False):
        replayed = cycles.replay(rig_name, events, batched)
        assert len(replayed) == len(recorded)
        for then, now in zip(recorded, replayed, strict=True):
            assert now.ids == then.ids and now.safe == then.safe, then.now
            for a, b in ((then.setpoints, now.setpoints), (then.tensions, now.tensions),
                         (then.position, now.position), (then.quaternion, now.quaternion)):
                np.testing.assert_allclose(b, a, rtol=0.0, atol=1e-9, err_msg=str(then.now))


@pytest.fixture(scope="module")
def bridge_rig() -> Rig:
    from schemas.rigfile import load_rig

    return load_rig(shipped_rigs()["bridge32"])


@pytest.mark.parametrize("seed", range(4))
def test_a_pass_over_arrays_takes_states_as_one_by_one(bridge_rig: Rig, seed: int) -> None:
    """The membership's pass over arrays (the 32 modules of the bridge at once, at least
    FEW) against the same states one at a time, on random streams with modes changing,
    FAULTs with their reasons and resets, cut cables, gaps and modules going: the same newest
    states, rates, verdicts and reasons after every drain."""
    rng = np.random.default_rng(seed)
    ids = bridge_rig.module_ids
    assert len(ids) >= FEW, "the drains go over arrays"
    one, many = Membership(bridge_rig), Membership(bridge_rig)
    for m in (one, many):
        for module_id in ids:
            m.on_alive(module_id, True)
    base = {s.id: s for s in states_at(bridge_rig, np.asarray(
        bridge_rig.payload.home_position), tension=1200.0)}
    seq = dict.fromkeys(ids, 0)
    cut = dict.fromkeys(ids, 0)
    verdicts = 0
    modes = list(ModuleMode)
    for step in range(600):
        drain = []
        for module_id in ids:
            seq[module_id] += 2 if rng.random() < 0.95 else int(rng.integers(3, 30))
            cut[module_id] = int(rng.integers(2, 12)) if rng.random() < 0.004 else \
                max(cut[module_id] - 1, 0)
            mode = modes[1] if rng.random() < 0.93 else modes[int(rng.integers(len(modes)))]
            drain.append(dataclasses.replace(
                base[module_id], seq=seq[module_id], mode=mode, stamp=seq[module_id] / 1e3,
                tension=float(rng.uniform(0.0, 2.0)) if cut[module_id] else
                float(1200.0 + rng.normal(0.0, 20.0)), speed=float(rng.normal(0.0, 0.01)),
                faults=("sensor: stuck",) if mode is ModuleMode.FAULT else ()))
        now = step * 0.002
        for s in drain:
            one.on_state(s, now)
        many.on_states(StateRows.of(drain), now)
        if step % 200 == 199:  # a module's process goes, and comes back
            gone = ids[int(rng.integers(len(ids)))]
            for m in (one, many):
                m.on_alive(gone, False)
                m.on_alive(gone, True)
        for a, b in ((one.newest.readings, many.newest.readings),
                     (one.newest.seq, many.newest.seq), (one.newest.modes, many.newest.modes),
                     (one.loop_hz, many.loop_hz)):
            np.testing.assert_array_equal(a, b, err_msg=str(step))
        for i, module_id in enumerate(ids):
            a, b = one.members[module_id], many.members[module_id]
            assert (a.out_reason, one.watches.verdict(i)) == \
                (b.out_reason, many.watches.verdict(i)), (step, module_id)
            if step % 100 == 99:  # the whole memory (its next state then alone)
                assert repr(a.cable.memory()) == repr(b.cable.memory()), (step, module_id)
        verdicts += sum(bool(many.watches.verdict(i)) for i in range(len(ids)))
    assert verdicts > 0, "cables were judged broken"
