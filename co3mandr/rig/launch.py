"""``co3mandr launch``: a whole simulated rig on this machine, one OS process each.

The rig is a zenoh peer mesh on 127.0.0.1: the launcher listens on ``--port`` (where any outside
zenoh client sees and commands the whole rig), every child listens on a port of its own and
connects to the launcher's, and gossip scouting (multicast off) links every peer to every
other. The sim's hardware bus (its link) is a UDP port on 127.0.0.1 that the launcher picks
and hands to the sim and to every agent. Children die with the launcher
(``PR_SET_PDEATHSIG``), so none outlives it.

With ``tls`` (a folder of ``co3mandr certs make``), every endpoint is ``tls/127.0.0.1:PORT``,
every child presents its role's certificate and enforces the rig's access control, and the
launcher's hub presents ``router``'s: the rig's own router, where outside clients land.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agents.backends import abilities, backends_with
from runtime.session import ZENOH_RUNTIME, endpoint
from schemas.rig import Rig

if TYPE_CHECKING:
    from co3mandr.rig.client import RigClient
    from co3mandr.rig.observe import RigObserver
    from runtime.bridge import Bridge

STOP_TIMEOUT = 15.0  # s a child gets to stop cleanly before it is killed (an agent hands its
# share over first, over ramp_in of the rig's time: 6 wall seconds at 0.1 of real time)
CLEAN_EXITS = (0, -signal.SIGINT)  # what a child stopped with SIGINT may exit with
TOOLS = ("recorder", "view")  # children that watch the rig: stopped after it
SECURE_TRANSPORTS = ("quic", "tls")
"""A secured rig's zenoh links: QUIC (TLS 1.3 over UDP; the default) or TLS over TCP. Over
TCP, a peer whose link goes silently dark (a cut cable) stalls every session linked to it for
up to 10 s when zenoh closes that link (a 10 s SO_LINGER on close, zenoh issues #1101 and
#2718; reproduced here with a module behind a cut veth link: every module went SAFE). QUIC
has no kernel linger: the others go on."""


_GIVEN: set[int] = set()


def _ephemeral_floor() -> int:
    """The lowest port the kernel hands out to sockets bound to port 0 (and to connections)."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def free_port() -> int:
    """A port on 127.0.0.1 that nothing uses now, over TCP and UDP both (for either use),
    below the kernel's ephemeral range and never given before by this process. A port the
    kernel itself chose (a bind to port 0) was taken again by some other socket before the
    child that was to listen on it had started (seen here: a QUIC agent's "address already in
    use", its UDP port an ephemeral one that a peer's QUIC client socket had bound
    meanwhile)."""
    import random

    top = _ephemeral_floor()
    for _ in range(500):
        port = random.randrange(min(10000, top - 1000), top)
        if port in _GIVEN:
            continue
        try:
            for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
                with socket.socket(socket.AF_INET, kind) as s:
                    s.bind(("127.0.0.1", port))
        except OSError:
            continue
        _GIVEN.add(port)
        return port
    raise RuntimeError(f"no free port below {top} on 127.0.0.1 after 500 tries")


def _die_with_parent() -> None:
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def child_env() -> dict[str, str]:
    """The environment of a rig process: one zenoh worker thread, unbuffered output."""
    env = dict(os.environ)
    env.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)
    env["PYTHONUNBUFFERED"] = "1"
    return env


SLOW_LIFT = 5.0  # on the sim's clock: wall seconds per rig second before a lift is given up


@dataclass
class Child:
    """One process of the rig."""

    name: str
    process: subprocess.Popen[bytes]


def module_groups(rig: Rig, modules: Sequence[str], group_by: str = "module"
                  ) -> dict[str, list[str]]:
    """The agent processes of a launch: one per module (``module``), or one per module
    computer (``stack``: the rig file's ``computer`` of each module, else the modules whose
    cables leave from the same post, the same x and y). Named by their modules."""
    if group_by not in ("module", "stack"):
        raise ValueError(f"group_by must be module or stack, got {group_by!r}")
    groups: dict[str, list[str]] = {}
    for module_id in modules:
        spec = rig.module(module_id)
        if group_by == "module":
            key = module_id
        else:
            key = spec.computer or f"post {spec.anchor[0]:.3f} {spec.anchor[1]:.3f}"
        groups.setdefault(key, []).append(module_id)
    return {"+".join(ids): ids for ids in groups.values()}


class RigProcesses:
    """Start, kill and stop the processes of a local simulated rig (for launch, the
    integration tests and the loop benchmark)."""

    def __init__(self, rig_file: str | Path, port: int, log_dir: Path | None = None,
                 realtime: bool = False, extra: Sequence[str] = (), hardware: str = "sim",
                 modules: Sequence[str] = (), groups: dict[str, list[str]] | None = None,
                 tls: Path | None = None, link_host: str = "127.0.0.1",
                 transport: str = "quic") -> None:
        self.rig_file = str(Path(rig_file).resolve())  # the children run in the project's folder
        self.port = port
        self.tls = tls.resolve() if tls else None
        if transport not in SECURE_TRANSPORTS:
            raise ValueError(f"a secured rig's transport is tls or quic, got {transport!r}")
        self.protocol_zenoh = transport if tls else "tcp"
        self.hub = endpoint(port, protocol=self.protocol_zenoh)
        self.log_dir = log_dir
        self.realtime = realtime
        self.extra = list(extra)
        self.link = endpoint(free_port(), link_host, protocol="udp")
        self.hardware = hardware
        # an emulated CAN drive per module: the bus its agent and the sim's drive share
        found = abilities(hardware)
        protocol = found.drive if found.emulated else ""
        self.protocol = protocol
        # a stack's modules share one bus (a node id each)
        self.groups = groups or {m: [m] for m in modules}
        self.buses: dict[str, str] = {}
        if protocol:
            for ids in self.groups.values():
                bus = endpoint(free_port(), protocol="udp")
                self.buses.update({m: bus for m in ids})
        self.children: dict[str, Child] = {}
        # start_agent's netns, host and hub of a module that runs elsewhere (co3mandr.rig.netns)
        self.agent_options: dict[str, dict[str, str]] = {}
        self.exited: list[tuple[str, int]] = []
        if log_dir is not None:
            log_dir.mkdir(parents=True, exist_ok=True)

    def _spawn(self, name: str, args: list[str], netns: str | None = None,
               host: str = "127.0.0.1", hub: str | None = None, tool: bool = False) -> Child:
        if name in self.children and self.children[name].process.poll() is None:
            raise RuntimeError(f"{name} is already running")
        port = free_port()  # free here: in another namespace, free there (nothing else runs)
        command = [sys.executable, "-m", "co3mandr", *args, "--rig", self.rig_file,
                   "--connect", hub or self.hub]
        if not tool:  # a rig process: it listens for its peers, with the launch's options
            command += ["--listen", endpoint(port, host, protocol=self.protocol_zenoh),
                        *self.extra]
        if netns:
            command = ["ip", "netns", "exec", netns, *command]
        if self.tls:
            command += ["--tls", str(self.tls)]
        if self.realtime and not tool:
            command.append("--realtime")
        log_path = None if self.log_dir is None else self.log_dir / f"{name}.log"
        with contextlib.ExitStack() as stack:
            out = subprocess.DEVNULL if log_path is None else \
                stack.enter_context(log_path.open("ab")).fileno()
            process = subprocess.Popen(command, env=child_env(), stdout=out,
                                       stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                       preexec_fn=_die_with_parent,
                                       cwd=str(Path(__file__).resolve().parents[2]))
        child = Child(name, process)
        self.children[name] = child
        return child

    def start_sim(self) -> Child:
        """The simulated world."""
        drives = [a for m, bus in self.buses.items()
                  for a in ("--drive", f"{m}={self.protocol}@{bus}")]
        return self._spawn("sim", ["sim", "--link", self.link, *drives])

    def start_agent(self, module_id: str, netns: str | None = None, host: str = "127.0.0.1",
                    hub: str | None = None) -> Child:
        """One module's agent, or (``a+b``) the agent process of a module computer; in
        network namespace ``netns`` (as root), listening on ``host``, connecting to ``hub``
        (an address of the hub's that the namespace reaches); by default as
        ``agent_options`` says for that module."""
        where = self.agent_options.get(module_id, {})
        netns, hub = netns or where.get("netns"), hub or where.get("hub")
        host = where.get("host", host)
        ids = module_id.split("+")
        args = ["agent", "--module", ",".join(ids), "--hardware-option", f"link={self.link}"]
        if ids[0] in self.buses:
            args += ["--hardware", self.hardware, "--hardware-option",
                     f"channel={self.buses[ids[0]]}"]
        elif self.hardware != "sim":  # a backend of the registry's (a lab's plugin)
            args += ["--hardware", self.hardware]
        return self._spawn(f"agent-{module_id}", args, netns, host, hub)

    def start_coordinator(self, name: str = "coordinator") -> Child:
        """The coordinator."""
        return self._spawn(name, ["coordinator", "run"])

    def start_recorder(self, out: Path) -> Child:
        """``co3mandr record`` of the rig into ``out`` (stopped last: it keeps the end)."""
        return self._spawn("recorder", ["record", "--out", str(out.resolve())], tool=True)

    def start_view(self, port: int) -> Child:
        """``co3mandr view`` of the rig on WebSocket port ``port``."""
        return self._spawn("view", ["view", "--port", str(port)], tool=True)

    def signal(self, name: str, sig: int) -> None:
        """Send ``sig`` to one child (SIGKILL to simulate a crash: the child is then reaped
        and gone from ``children``, its exit in ``exited``, and may be started again)."""
        self.children[name].process.send_signal(sig)
        if sig == signal.SIGKILL:
            child = self.children.pop(name)
            self.exited.append((name, child.process.wait(timeout=STOP_TIMEOUT)))

    def poll(self) -> list[tuple[str, int]]:
        """Children that exited since the last poll, with their exit codes."""
        gone = []
        for name, child in list(self.children.items()):
            code = child.process.poll()
            if code is not None:
                gone.append((name, code))
                self.exited.append((name, code))
                del self.children[name]
        return gone

    def stop(self, name: str, interrupt: bool = True) -> int:
        """Stop one child: SIGINT, then SIGKILL after STOP_TIMEOUT; its exit code."""
        child = self.children.pop(name)
        if interrupt and child.process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                child.process.send_signal(signal.SIGINT)
        try:
            code = child.process.wait(timeout=STOP_TIMEOUT)
        except subprocess.TimeoutExpired:
            child.process.kill()
            code = child.process.wait(timeout=STOP_TIMEOUT)
        self.exited.append((name, code))
        return code

    def stop_all(self) -> list[tuple[str, int]]:
        """Stop the coordinator first (the modules lock their cables), then the agents,
        then the world, then the recorder and the view; returns (name, exit code) of each."""
        names = list(self.children)
        tools = [n for n in names if n in TOOLS]
        ranks = [[n for n in names if n.startswith("coordinator")],
                 [n for n in names if n.startswith("agent-")]]
        ranks.append([n for n in names if n not in ranks[0] + ranks[1] + tools])
        ranks.append(tools)
        results: list[tuple[str, int]] = []
        for rank in ranks:
            for name in rank:  # interrupt a whole rank at once, then wait for each
                process = self.children[name].process
                if process.poll() is None:
                    with contextlib.suppress(ProcessLookupError):
                        process.send_signal(signal.SIGINT)
            results.extend((name, self.stop(name, interrupt=False)) for name in rank)
        return results


TRACEBACK = "Traceback (most recent call last)"


class LiveRig:
    """A local simulated rig as processes (:class:`RigProcesses`), started in the one order
    (a recorder first, then the sim, the agents, the coordinator, a live view) with a session
    on its hub and an observer of its wire: used by ``launch``, ``bench loop``, the live
    experiments, the fault report and the tests. ``stop`` stops every process, checks each
    exit and scans the logs for a traceback::

        with LiveRig("deploy/rigs/paper-planar4.toml", Path("logs")) as live:
            live.wait_lifted()

    ``modules`` (default all), ``hardware``, ``group_by``, ``tls``, ``transport``,
    ``realtime``, ``clock``: as ``launch``'s options; ``isolated`` (module, a
    :class:`co3mandr.rig.netns.Namespace`): that module's agent runs in the namespace, reaching
    the hub over its ``net`` link and the sim over its ``bus`` link; ``observe``: the
    observer's options (:class:`co3mandr.rig.observe.RigObserver`).
    """

    def __init__(self, rig_file: str | Path, log_dir: Path | None = None, *,
                 modules: Sequence[str] | None = None, hardware: str = "sim",
                 group_by: str | None = None, tls: Path | None = None,
                 transport: str = "quic", port: int | None = None, realtime: bool = False,
                 isolated: tuple[str, Any] | None = None,
                 observe: dict[str, Any] | None = None, clock: str = "wall") -> None:
        from runtime.security import Security, agent_role
        from schemas.link import checked_clock
        from schemas.rigfile import load_rig

        checked_clock(clock)
        if clock == "sim" and not abilities(hardware).sim_clock:
            raise ValueError(f"--clock sim steps the modules on the sim's frames: it needs "
                             f"--hardware {' or '.join(backends_with(sim_clock=True))}, not "
                             f"{hardware}")
        self.clock = clock

        self.rig = load_rig(rig_file)
        ids = list(modules) if modules else list(self.rig.module_ids)
        for module_id in ids:
            self.rig.module(module_id)  # KeyError naming an unknown module, before anything
        self.modules = tuple(ids)
        self.groups = module_groups(self.rig, ids, group_by or (
            "stack" if any(self.rig.module(m).computer for m in ids) else "module"))
        self.security = None
        if tls is not None:
            self.security = Security(tls, "router", self.rig)
            for members in self.groups.values():
                Security(tls, agent_role(self.rig, members), self.rig)  # each has its own
        self.log_dir = log_dir
        self.procs = RigProcesses(rig_file, port or free_port(), log_dir, realtime,
                                  extra=["--clock", clock] if clock != "wall" else [],
                                  hardware=hardware, modules=ids, groups=self.groups, tls=tls,
                                  link_host=isolated[1].bus[0] if isolated else "127.0.0.1",
                                  transport=transport)
        self.listen = [self.procs.hub]
        if isolated is not None:
            module_id, ns = isolated
            self.listen.append(endpoint(free_port(), ns.net[0], protocol=self.procs.protocol_zenoh))
            self.procs.agent_options[module_id] = {"netns": ns.name, "host": ns.net[1],
                                                   "hub": self.listen[-1]}
        self.observe = observe or {}
        self._bridge: Bridge | None = None
        self._observer: RigObserver | None = None
        self.results: list[tuple[str, int]] = []

    def open(self) -> Bridge:
        """The session on the rig's hub (where outside clients land) and its observer, opened
        on first use."""
        from co3mandr.rig.observe import RigObserver
        from runtime.bridge import open_bridge

        if self._bridge is None:
            self._bridge = open_bridge(self.listen, [], security=self.security)
            self._observer = RigObserver(self._bridge, self.rig.name, **self.observe)
        return self._bridge

    @property
    def bridge(self) -> Bridge:
        """The hub's session (:meth:`open`)."""
        return self.open()

    @property
    def observer(self) -> RigObserver:
        """The observer of the rig's wire, on the hub's session."""
        self.open()
        assert self._observer is not None
        return self._observer

    def start(self, record: Path | None = None, view: int | None = None,
              coordinator: bool = True) -> LiveRig:
        """Open the hub, then start the recorder (``record``: into this MCAP file; it
        subscribes before anything else runs), the sim, every agent, the coordinator (unless
        ``coordinator`` is False: the modules then hold their floors, for a calibration by
        hand) and the live view (``view``: its port)."""
        self.open()
        if record is not None:
            self.procs.start_recorder(record)
            self._wait_for_recorder(record)
        self.procs.start_sim()
        for name in self.groups:
            self.procs.start_agent(name)
        if coordinator:
            self.procs.start_coordinator()
        if view is not None:
            self.procs.start_view(view)
        return self

    def _wait_for_recorder(self, record: Path, timeout: float = 20.0) -> None:
        """Until the recorder has made its file (it subscribes first), or it has exited."""
        for _ in range(int(timeout / 0.05)):
            child = self.procs.children.get("recorder")
            if record.exists() or child is None or child.process.poll() is not None:
                break
            time.sleep(0.05)
        time.sleep(0.2)  # its subscription reaches the hub

    def client(self) -> RigClient:
        """An operator's client on the hub's session (closing it closes the session)."""
        from co3mandr.rig.client import RigClient

        return RigClient(self.rig.name, [], self.open())

    def lifted(self, modules: Sequence[str] | None = None) -> bool:
        """The payload has arrived at its hold pose with every one of ``modules`` (default:
        the rig's) a member."""
        s = self.observer.latest_status()
        return (s is not None and s.arrived and s.source == "goto"
                and set(modules or self.modules) <= set(s.members))

    def now(self) -> float | None:
        """The rig's time (:meth:`co3mandr.rig.observe.RigObserver.rig_time`); before the
        coordinator's first status, on the wall clock this machine's, on the sim's None."""
        t = self.observer.rig_time()
        if t is None and self.clock != "sim":
            return time.time()
        return t

    def wait_lifted(self, timeout: float = 40.0, modules: Sequence[str] | None = None) -> None:
        """Until :meth:`lifted` (a module joining late, under load, would change the tensions
        in the middle of a run); RuntimeError after ``timeout`` s of the rig's time, saying
        where the rig stood. On the sim's clock a slow machine is given the rig time a fast
        one is; the wall clock then stops waiting only after ``SLOW_LIFT`` times
        ``timeout``."""
        start = time.monotonic()
        first = None
        for _ in range(int(timeout * (SLOW_LIFT if self.clock == "sim" else 1.0) / 0.1) + 1):
            if self.lifted(modules):
                return
            now = self.now()
            if now is not None:
                first = now if first is None else first
                if now - first > timeout:
                    break
            time.sleep(0.1)
        pose, status = self.observer.pose(), self.observer.latest_status()
        raise RuntimeError(
            f"the live rig did not lift its payload to the hold pose with all of "
            f"{', '.join(modules or self.modules)} within {timeout:g} s of "
            f"{'its own' if self.clock == 'sim' else 'wall'} time "
            f"({time.monotonic() - start:.0f} s of wall clock); true pose "
            f"{pose.position if pose else None} at t={pose.t if pose else None}; "
            f"status: {status}")

    def stop(self) -> list[str]:
        """Stop every process (the coordinator first) and close the session; what went
        wrong: a process that did not exit cleanly, a traceback in a log."""
        self.results = self.procs.stop_all()
        if self._bridge is not None:
            self._bridge.close()
        return self.problems()

    def problems(self) -> list[str]:
        """The children stopped by :meth:`stop` that did not exit cleanly, and the logs with a
        traceback in them."""
        out = [f"{name} exited with status {code}" for name, code in self.results
               if code not in CLEAN_EXITS]
        if self.log_dir is not None and self.log_dir.is_dir():
            for log in sorted(self.log_dir.glob("*.log")):
                if TRACEBACK in log.read_text(errors="replace"):
                    out.append(f"{log.name} holds a traceback")
        return out

    def __enter__(self) -> LiveRig:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        import logging

        for problem in self.stop():
            logging.getLogger("co3mandr.rig.launch").warning("the rig's stop: %s", problem)


def run_launch(rig_file: str, modules: Sequence[str] | None, duration: float | None,
               port: int | None, realtime: bool = False, log_dir: Path | None = None,
               hardware: str = "sim", group_by: str | None = None,
               tls: Path | None = None, record: Path | None = None,
               view: int | None = None, transport: str = "quic", clock: str = "wall",
               coordinator: bool = True) -> int:
    """Start the sim, one agent per module and the coordinator (unless ``coordinator`` is
    False); show a live status line;
    stop every process on Ctrl-C or after ``duration`` s and print a summary (``tls``: a
    secured rig, the certificates' folder, over ``transport``; ``record``: record the run into
    this MCAP file; ``view``: serve the Foxglove live view on this port; ``clock``: what the
    rig steps on, ``wall`` or ``sim``). ValueError,
    KeyError and OSError say what of the arguments is wrong, before anything starts."""
    from co3mandr.rig.status import behind, format_status

    live = LiveRig(rig_file, log_dir, modules=modules, hardware=hardware, group_by=group_by,
                   tls=tls, transport=transport, port=port, realtime=realtime, clock=clock,
                   observe={"states": False, "setpoints": False, "poses": False,
                            "history": 2})
    if record is not None and record.exists():
        raise FileExistsError(f"--record {record} already exists: not overwritten")
    live.open()
    tty = sys.stdout.isatty()
    print(f"co3mandr launch: rig {live.rig.name}, modules {', '.join(live.modules)}; zenoh "
          f"endpoint {live.procs.hub}" + (f" (secured: certificates in {tls})" if tls else "")
          + (f"; logs in {log_dir}" if log_dir else ""), flush=True)
    start = time.monotonic()
    interrupted = False
    final = None
    problems: list[str] = []
    try:
        live.start(record, view, coordinator)
        if view is not None:
            print(f"Foxglove live view on ws://127.0.0.1:{view}", flush=True)
        last_line = last_warning = 0.0
        while duration is None or time.monotonic() - start < duration:
            time.sleep(0.1)
            for name, code in live.procs.poll():
                print(f"\n{name} exited with status {code}", flush=True)
            now = time.monotonic()
            status = live.observer.latest_status()
            if status is not None and now - last_line >= (0.25 if tty else 2.0):
                last_line = now
                line = f"{now - start:6.1f} s | " + format_status(status)
                if tty:
                    print("\r" + line[:200].ljust(200), end="", flush=True)
                else:
                    print(line, flush=True)
                warning = behind(status)
                if warning and now - last_warning >= 10.0:  # said again every 10 s
                    last_warning = now
                    print(("\n" if tty else "") + "warning: " + warning, flush=True)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        with contextlib.suppress(KeyboardInterrupt):
            final = live.observer.latest_status()
            problems = live.stop()  # closes the hub's session too
    print()
    print(f"stopped after {time.monotonic() - start:.1f} s" +
          (" (Ctrl-C)" if interrupted else ""))
    for name, code in live.procs.exited:
        print(f"  {name}: exit status {code}")
    for problem in problems:
        print(f"  problem: {problem}")
    if final is not None:
        print("last status: " + format_status(final))
        target = final.target
        print(f"payload at ({final.position[0]:.3f}, {final.position[1]:.3f}, "
              f"{final.position[2]:.3f}) m, target ({target[0]:.3f}, {target[1]:.3f}, "
              f"{target[2]:.3f}) m, error {final.pose_error * 1000:.1f} mm")
    else:
        print("no coordinator status was received")
    if record is not None and record.exists():
        from co3mandr.runs.record import read_run

        run = read_run(record)
        print(f"recorded {len(run.messages)} messages on {len({m[1] for m in run.messages})} "
              f"keys into {record}" + ("" if run.complete else " (cut off)"))
    return 1 if problems or final is None else 0
