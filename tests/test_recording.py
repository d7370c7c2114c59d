"""Keeping and seeing runs (issue 11): the JSON Schemas of the wire; the scene of the live
view; then a launched rig recorded for 5 s and read back with the ``mcap`` reader (every key,
the rates, every message valid against its schema, the rig attached), replayed into a fresh
observer, plotted, and a recorder killed with SIGKILL whose file is still read (and
recovered); the live view served and read by a WebSocket client."""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
import json
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jsonschema
import msgpack
import numpy as np
import pytest

from co3mandr.rig.launch import child_env, free_port
from co3mandr.runs.record import read_run, recover
from co3mandr.runs.view import Seen, panels, scene, tension_color
from schemas.catalog import MESSAGE_OF_TOPIC, json_schema, message_of
from schemas.errors import SchemaError
from schemas.messages import CoordinatorStatus, ModuleMode, ModuleState
from schemas.rig import Rig
from tests.support.commands import cli
from tests.support.rigs import PAPER_RIG, ROOT
from tests.support.running import RunningRig, start_rig, stop_rig

ALL = ("left-up", "left-low", "right-up", "right-low")


# --------------------------------------------------------------------------- pure


def _status(rig: Rig, source: str = "goto", external: tuple[float, ...] = (0.0,) * 6
            ) -> CoordinatorStatus:
    return CoordinatorStatus(
        epoch=1, mode="ACTIVE", members=rig.module_ids, tensions=(150.0, 100.0, 150.0, 100.0),
        wrench_des=(0.0,) * 6, wrench=(0.0,) * 6, residual=(0.0,) * 6, feasible=True,
        solve_us=30.0, qp_hz=500.0, position=(0.1, 0.0, 1.0), target=(0.2, 0.0, 1.0),
        source=source, external=external)


def test_every_message_validates_against_its_json_schema(paper_rig: Rig) -> None:
    status = _status(paper_rig)
    state = ModuleState(id="left-up", seq=3, mode=ModuleMode.ACTIVE, tension=120.0,
                        tension_cmd=121.0, u=(0.0, 0.0, 1.0), length=1.2, speed=0.0,
                        current=1.0, faults=("cable: slack",))
    for message in (status, state):
        schema = json_schema(type(message))
        jsonschema.Draft202012Validator.check_schema(schema)
        jsonschema.validate(message.to_dict(), schema)
    bad = {**state.to_dict(), "mode": "FLYING"}
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, json_schema(ModuleState))
    for cls in set(MESSAGE_OF_TOPIC.values()):
        jsonschema.Draft202012Validator.check_schema(json_schema(cls))
    assert message_of("co3mandr/r/module/a/setpoint").NAME == "TensionSetpoint"  # type: ignore[union-attr]
    assert message_of("co3mandr/r/alive/module/a") is None  # a token carries no message


def test_the_scene_draws_every_cable_coloured_by_its_tension(paper_rig: Rig) -> None:
    assert tension_color(30.0, 30.0, 330.0)[:2] == (0.0, 1.0)  # green at Tmin
    assert tension_color(400.0, 30.0, 330.0)[:2] == (1.0, 0.0)  # red at (and over) Tmax
    states = {m: ModuleState(id=m, seq=1, mode=ModuleMode.ACTIVE, tension=t, tension_cmd=t,
                             u=(0.0, 0.0, 1.0), length=1.0, speed=0.0, current=0.0)
              for m, t in zip(paper_rig.module_ids, (300.0, 40.0, 150.0, 100.0), strict=True)}
    seen = Seen(_status(paper_rig), states)
    entities = {e["id"]: e for e in scene(paper_rig, seen)}
    assert set(entities) == {"frame", "cables", "payload", "target", "external"}
    cables = entities["cables"]["lines"]
    assert len(cables) == len(paper_rig.modules)
    first, second = cables[0], cables[1]
    assert first["points"][0] == {"x": paper_rig.modules[0].anchor[0],
                                  "y": paper_rig.modules[0].anchor[1],
                                  "z": paper_rig.modules[0].anchor[2]}
    end = np.array([first["points"][1][k] for k in "xyz"])
    assert np.allclose(end, np.array((0.1, 0.0, 1.0)) + paper_rig.modules[0].attachment)
    assert first["color"]["r"] > second["color"]["r"]  # 300 N redder than 40 N
    assert entities["external"]["arrows"] == []  # amplify off: no arrow
    pushed = Seen(_status(paper_rig, "amplify", (20.0, 0.0, 0.0, 0.0, 0.0, 0.0)), states)
    arrow = next(e for e in scene(paper_rig, pushed) if e["id"] == "external")["arrows"][0]
    assert arrow["shaft_length"] == pytest.approx(20.0 * 0.02)
    tensions, status = panels(paper_rig, seen)
    assert [m["tension"] for m in tensions["modules"]] == [300.0, 40.0, 150.0, 100.0]
    assert status["qp_hz"] == 500.0 and status["mode"] == "ACTIVE"


def test_the_scene_draws_a_moving_base_where_the_coordinator_has_it(paper_rig: Rig) -> None:
    """A base that drives (issue 31) is drawn at the exit point the status gives for it now,
    its post and cable with it, the others where the rig file set them down."""
    anchors = [list(m.anchor) for m in paper_rig.modules]
    anchors[0][0] -= 1.5  # left-up's base driven 1.5 m out
    status = dataclasses.replace(_status(paper_rig),
                                 anchors=tuple(v for a in anchors for v in a))
    entities = {e["id"]: e for e in scene(paper_rig, Seen(status, {}))}
    cables = entities["cables"]["lines"]
    assert cables[0]["points"][0] == {"x": anchors[0][0], "y": anchors[0][1],
                                      "z": anchors[0][2]}
    assert cables[1]["points"][0]["x"] == paper_rig.modules[1].anchor[0]
    post = entities["frame"]["lines"][0]["points"][:2]
    assert post[0]["x"] == post[1]["x"] == anchors[0][0]
    assert CoordinatorStatus.decode(status.encode()).anchors == status.anchors
    with pytest.raises(SchemaError, match="anchors"):
        CoordinatorStatus.from_dict({**status.to_dict(), "anchors": [0.0, 0.0, 1.0]})


# --------------------------------------------------------------------------- a recorded rig


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[RunningRig, Path]]:
    """A launched rig, and 5 s of it recorded by ``co3mandr record`` once it holds."""
    work = tmp_path_factory.mktemp("recorded")
    rig = start_rig(work, ALL)
    try:
        out = work / "run.mcap"
        done = None
        for _ in range(400):  # until it holds: 40 s at most
            if rig.settled(ALL, 0.01):
                done = cli("record", "--rig", str(PAPER_RIG), "--connect", rig.procs.hub,
                           "--out", str(out), "--duration", "5", timeout=120)
                break
            time.sleep(0.1)
        assert done is not None, rig.where()
        assert done.returncode == 0, done.stdout + done.stderr
        assert "0 dropped" in done.stdout, done.stdout
        yield rig, out
    finally:
        stop_rig(rig)


@pytest.mark.integration
def test_a_recording_holds_every_message_of_every_key(recorded: tuple[RunningRig, Path],
                                                 paper_rig: Rig) -> None:
    from mcap.reader import make_reader

    _, out = recorded
    with out.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        channels = {c.topic: c for c in summary.channels.values()}
        schemas = summary.schemas
        counts = Counter()
        seqs_of: dict[str, list[int]] = {}
        modes_of: dict[str, list[str | None]] = {}
        validators = {sid: jsonschema.Draft202012Validator(json.loads(s.data))
                      for sid, s in schemas.items()}
        for schema, channel, message in reader.iter_messages():
            assert schema is not None and schema.encoding == "jsonschema"
            assert channel.message_encoding == "json"
            validators[schema.id].validate(json.loads(message.data))  # raises if not valid
            counts[channel.topic] += 1
            data = json.loads(message.data)
            seqs_of.setdefault(channel.topic, []).append(data["seq"])
            modes_of.setdefault(channel.topic, []).append(data.get("mode"))
        attachments = list(reader.iter_attachments())
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    k = f"co3mandr/{paper_rig.name}"
    expected = {f"{k}/coordinator/status", f"{k}/payload/state", f"{k}/sim/payload/pose",
                f"{k}/mocap/pose", *(f"{k}/module/{m}/state" for m in ALL),
                *(f"{k}/module/{m}/setpoint" for m in ALL)}
    assert expected <= set(channels), sorted(set(channels))
    # every message its publisher sent while it recorded, whatever pace the rig kept on this
    # machine: each key's seq counts its publisher's steps, one message every `stride` (and a
    # module's state once more on each change of its mode)
    rates = paper_rig.rates
    status_every = max(1, round(rates.qp / rates.status))
    strides = {f"{k}/coordinator/status": status_every, f"{k}/payload/state": 1,
               f"{k}/sim/payload/pose": round(rates.sim / rates.pose),
               f"{k}/mocap/pose": round(rates.sim / rates.pose),
               **{f"{k}/module/{m}/state": round(rates.tension / rates.state) for m in ALL},
               **{f"{k}/module/{m}/setpoint": 1 for m in ALL}}
    for topic, stride in strides.items():
        seqs, modes = sorted(seqs_of[topic]), modes_of[topic]
        changes = sum(a != b for a, b in itertools.pairwise(modes)) \
            if topic.endswith("/state") and "/module/" in topic else 0
        regular = (seqs[-1] - seqs[0]) // stride + 1  # a change may fall on a regular step
        assert 0.98 * regular <= counts[topic] <= regular + changes, \
            (topic, counts[topic], regular, changes)
    assert sum(counts.values()) == summary.statistics.message_count
    assert [a.name for a in attachments] == [PAPER_RIG.name]
    assert attachments[0].data == PAPER_RIG.read_bytes()
    assert metadata["co3mandr"]["rig"] == paper_rig.name
    assert "record" in metadata["co3mandr"]["command"] and metadata["co3mandr"]["version"]


@pytest.mark.integration
async def test_a_replay_shows_the_recorded_keys_and_counts(recorded: tuple[RunningRig, Path],
                                                           paper_rig: Rig, tmp_path: Path
                                                           ) -> None:
    from runtime.session import endpoint, open_session

    _, out = recorded
    run = read_run(out)
    recorded_counts = Counter(key for _, key, _, _ in run.messages)
    port = free_port()
    heard: Counter[str] = Counter()
    heard_seqs: dict[str, list[int]] = {}

    def hear(sample: Any) -> None:
        key = str(sample.key_expr)
        heard.update([key])
        if key.endswith("/state"):
            heard_seqs.setdefault(key, []).append(
                msgpack.unpackb(sample.payload.to_bytes())["seq"])

    session = open_session([], [endpoint(port)], mode="peer")
    replayer = None
    try:
        replayer = subprocess.Popen(
            [sys.executable, "-m", "co3mandr", "replay", str(out), "--port", str(port),
             "--wait", "30"],  # zenoh's connect retries back off: 5 s can pass first
            cwd=ROOT, env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        # this session dials the replayer's port until it listens (zenoh retries)
        session.declare_subscriber(f"co3mandr/{paper_rig.name}/**", hear)
        assert replayer.stdout is not None
        lines = replayer.stdout.read().decode()  # it ends when the run does (5 s)
        assert replayer.wait(timeout=60) == 0, lines
        assert "messages replayed" in lines, lines
    finally:
        if replayer is not None and replayer.poll() is None:
            replayer.kill()
            replayer.wait(timeout=10)
        session.close()
    assert set(heard) == set(recorded_counts), set(recorded_counts) ^ set(heard)
    counts = {key: (heard[key], n) for key, n in recorded_counts.items()}
    for key, n in recorded_counts.items():
        # the replayer waits for this subscriber and blocks rather than drop
        assert heard[key] >= 0.98 * n and heard[key] <= n, (
            key, counts, _missed(run, key, heard_seqs.get(key, [])), lines[-300:])
    out_status = cli("coordinator", "status", "--rig", str(PAPER_RIG), "--connect",
                     endpoint(port), "--timeout", "1", timeout=30)
    assert out_status.returncode != 0  # the replay is over: nothing answers now


def _missed(run: Any, key: str, seqs: list[int]) -> str:
    """Where the messages of ``key`` that a replay's listener missed lie in the run: the
    first, the last and how many, by seq (states only)."""
    if not key.endswith("/state"):
        return "no seq"
    recorded = [m["seq"] for _, k, _, m in run.messages if k == key]
    missed = sorted(set(recorded) - set(seqs))
    if not missed:
        return "none missed"
    return (f"recorded seq {recorded[0]}..{recorded[-1]}, missed {len(missed)}: "
            f"{missed[:5]} .. {missed[-5:]}")


@pytest.mark.integration
def test_plot_writes_pngs_and_a_summary(recorded: tuple[RunningRig, Path],
                                        tmp_path: Path) -> None:
    _, run = recorded
    out = cli("plot", str(run), "--out", str(tmp_path / "plots"), timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    for name in ("tensions.png", "position.png", "modes.png", "qp.png"):
        data = (tmp_path / "plots" / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, name
    summary = (tmp_path / "plots" / "summary.md").read_text()
    assert "modules: left-low, left-up, right-low, right-up" in summary
    assert "largest tension:" in summary and "duration: 5." in summary


@pytest.mark.integration
def test_a_killed_recorder_leaves_a_readable_file(recorded: tuple[RunningRig, Path],
                                                  tmp_path: Path) -> None:
    rig, _ = recorded
    out = tmp_path / "killed.mcap"
    recorder = subprocess.Popen(
        [sys.executable, "-m", "co3mandr", "record", "--rig", str(PAPER_RIG), "--connect",
         rig.procs.hub, "--out", str(out)], cwd=ROOT, env=child_env(),
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        for _ in range(200):  # until it has written a few chunks (one a second): 20 s at most
            if out.exists() and out.stat().st_size > 200_000:
                break
            time.sleep(0.1)
        time.sleep(2.5)
    finally:
        recorder.send_signal(signal.SIGKILL)
        recorder.wait(timeout=10)
    run = read_run(out)
    assert not run.complete  # no summary, no footer: cut off
    assert len(run.messages) > 1000 and PAPER_RIG.name in run.attachments
    assert {key.rsplit("/", 2)[-2] for _, key, _, _ in run.messages} >= set(ALL)
    fixed = recover(out, tmp_path / "fixed.mcap")
    again = read_run(tmp_path / "fixed.mcap")
    assert again.complete and len(again.messages) == len(fixed.messages)
    from mcap.reader import make_reader

    with (tmp_path / "fixed.mcap").open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == len(run.messages)
    done = cli("record", "--recover", str(out), timeout=60)
    assert done.returncode == 0 and "recovered" in done.stdout, done.stdout + done.stderr


@pytest.mark.integration
async def test_the_live_view_serves_the_scene(recorded: tuple[RunningRig, Path]) -> None:
    import websockets

    rig, _ = recorded
    port = free_port()
    view = subprocess.Popen(
        [sys.executable, "-m", "co3mandr", "view", "--rig", str(PAPER_RIG), "--connect",
         rig.procs.hub, "--port", str(port), "--duration", "60"], cwd=ROOT, env=child_env(),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        assert view.stdout is not None
        line = view.stdout.readline().decode()
        assert f"ws://127.0.0.1:{port}" in line, line
        channels: dict[int, str] = {}
        got: Counter[str] = Counter()
        async with websockets.connect(f"ws://127.0.0.1:{port}",
                                      subprotocols=["foxglove.sdk.v1"]) as ws:
            end = time.monotonic() + 20.0
            subscribed = False
            for _ in range(2000):  # bounded; the clock ends it
                if time.monotonic() > end or (subscribed and min(
                        got[t] for t in ("/co3mandr/scene", "/co3mandr/tensions")) >= 5):
                    break
                try:
                    frame = await asyncio.wait_for(ws.recv(), timeout=1.0)
                except TimeoutError:
                    continue
                if isinstance(frame, str):
                    op = json.loads(frame)
                    if op.get("op") == "advertise":
                        for c in op["channels"]:
                            channels[c["id"]] = c["topic"]
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": k, "channelId": c} for k, c in enumerate(channels)]}))
                        subscribed = True
                elif frame[0] == 1:  # a message: opcode, subscription id (u32), ...
                    sub = int.from_bytes(frame[1:5], "little")
                    got[channels[list(channels)[sub]]] += 1
        assert {"/co3mandr/scene", "/co3mandr/tensions", "/co3mandr/status"} <= set(
            channels.values()), channels
        assert got["/co3mandr/scene"] >= 5 and got["/co3mandr/tensions"] >= 5, got
    finally:
        view.send_signal(signal.SIGINT)
        try:
            view.wait(timeout=15)
        except subprocess.TimeoutExpired:
            view.kill()
            view.wait(timeout=10)


def test_the_foxglove_layout_shows_the_views_channels(paper_rig: Rig) -> None:
    layout = json.loads((ROOT / "deploy" / "foxglove" / "paper-planar4.json").read_text())
    panels_ = layout["configById"]
    assert panels_["3D!co3mandr"]["topics"]["/co3mandr/scene"]["visible"]
    paths = [p["value"] for c in panels_.values() for p in c.get("paths", [])]
    for module_id in paper_rig.module_ids:
        assert f'/co3mandr/tensions.modules[:]{{id=="{module_id}"}}.tension' in paths
    assert "/co3mandr/status.qp_hz" in paths
    ids = json.dumps(layout["layout"])
    assert all(panel in ids for panel in panels_)  # every panel is placed
