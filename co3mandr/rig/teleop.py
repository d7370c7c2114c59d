"""``co3mandr teleop``: keyboard teleoperation in the terminal (a live panel drawn with rich).

Keys: arrows and page up/down jog along the rig's axes (planar x-z rig: left/right x, up/down
z; spatial rig: left/right x, up/down y, page up/down z); ``+``/``-`` step the speed; ``h``
holds; ``a`` toggles force amplification; the space bar engages the e-stop, ``r`` releases
it; ``f`` resets every module's faults (refused, with the reason, while a cause persists);
``q`` quits. A jog is renewed every 0.1 s with a 300 ms ttl while its key is held (the
terminal's auto-repeat), so releasing the key, closing the terminal or killing this process
stops the payload within the ttl.
"""

from __future__ import annotations

import contextlib
import os
import select
import sys
import termios
import time
import tty
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from rich.panel import Panel
from rich.table import Table

from co3mandr.rig.client import JOG_TTL_MS, ClientError, RigClient, late_renewal
from co3mandr.rig.status import behind, clock_words
from runtime.security import Security
from schemas.messages import CoordinatorStatus
from schemas.rig import Rig

RENEW = 0.1  # s between two jogs while a key is held
FIRST_REPEAT = 0.6  # s a key counts as held after its first press (auto-repeat's delay)
REPEAT = 0.15  # s it counts as held after a repeat
SPEEDS = (0.02, 0.05, 0.1, 0.15, 0.2, 0.25)  # m/s

KEYS = {b"\x1b[A": "up", b"\x1b[B": "down", b"\x1b[C": "right", b"\x1b[D": "left",
        b"\x1b[5~": "page_up", b"\x1b[6~": "page_down", b"\x1bOA": "up", b"\x1bOB": "down",
        b"\x1bOC": "right", b"\x1bOD": "left"}


def parse_keys(data: bytes) -> list[str]:
    """Key names in a chunk of terminal input (escape sequences for arrows and pages)."""
    out, i = [], 0
    while i < len(data):
        for seq, name in KEYS.items():
            if data.startswith(seq, i):
                out.append(name)
                i += len(seq)
                break
        else:
            ch = data[i:i + 1]
            out.append({b" ": "space", b"\x1b": "escape"}.get(ch, ch.decode("latin-1")))
            i += 1
    return out


def directions(rig: Rig) -> dict[str, np.ndarray]:
    """Which unit velocity each movement key asks for on this rig."""
    planar = 1 not in rig.dof
    x, y, z = np.eye(3)
    table = {"right": x, "left": -x}
    if planar:
        table.update({"up": z, "down": -z})
    else:
        table.update({"up": y, "down": -y, "page_up": z, "page_down": -z})
    return table


@dataclass
class Keyboard:
    """Which movement keys count as held now, from their press and repeat events."""

    first: dict[str, float] = field(default_factory=dict)
    last: dict[str, float] = field(default_factory=dict)

    def press(self, key: str, now: float) -> None:
        """A press or an auto-repeat of ``key``."""
        if key not in self.last or now - self.last[key] > FIRST_REPEAT:
            self.first[key] = now
        self.last[key] = now

    def held(self, now: float) -> list[str]:
        """The keys held at ``now``."""
        out = []
        for key, last in list(self.last.items()):
            repeating = last > self.first[key]
            if now - last <= (REPEAT if repeating else FIRST_REPEAT):
                out.append(key)
            else:
                del self.last[key], self.first[key]
        return out


@contextlib.contextmanager
def raw_terminal(fd: int) -> Iterator[None]:
    """cbreak mode without echo on ``fd`` (restored on exit)."""
    old = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        yield
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, old)


def panel(rig: Rig, status: CoordinatorStatus | None, speed: float, message: str,
          estopped: bool) -> Panel:
    """The live panel: pose, target, modules, QP rate, the keys."""

    table = Table.grid(padding=(0, 2))
    table.add_column(justify="right")
    table.add_column()
    if status is None:
        table.add_row("rig", f"{rig.name}: waiting for the coordinator's status")
    else:
        p, t = status.position, status.target
        clock = f"  {clock_words(status)}" if status.clock else ""
        table.add_row("mode", f"{status.mode}  source {status.source or '-'}  QP "
                      f"{status.qp_hz:.0f} Hz{clock}" + ("  E-STOP" if estopped else ""))
        warning = behind(status)
        if warning:
            table.add_row("behind", f"[bold yellow]{warning}[/]")
        table.add_row("pose", f"({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f}) m")
        table.add_row("target", f"({t[0]:+.3f}, {t[1]:+.3f}, {t[2]:+.3f}) m")
        modes = status.modes or ("?",) * len(status.members)
        for member, tension, mode in zip(status.members, status.tensions, modes, strict=True):
            table.add_row(member, f"{tension:7.1f} N  {mode}")
    table.add_row("speed", f"{speed:.2f} m/s  (+/- to change)")
    table.add_row("keys", "arrows" + ("" if 1 not in rig.dof else ", page up/down") +
                  ": move   h: hold   a: amplify   space: e-stop   r: release   "
                  "f: fault reset   q: quit")
    table.add_row("", message)
    return Panel(table, title=f"co3mandr teleop - {rig.name}")


def run_teleop(rig: Rig, connect: list[str], duration: float | None = None,
               security: Security | None = None) -> int:
    """Teleoperate until ``q``, Ctrl-C, the end of input or ``duration`` seconds."""
    from rich.console import Console
    from rich.live import Live

    fd = sys.stdin.fileno()
    if not os.isatty(fd):
        print("co3mandr teleop: needs a terminal on its standard input", file=sys.stderr)
        return 2
    moves = directions(rig)
    keyboard = Keyboard()
    speed_index = 2
    message = "ready"
    estopped = False
    amplifying = False
    jogging = False
    last_jog = 0.0
    start = time.monotonic()
    with RigClient(rig.name, connect, security=security) as client, raw_terminal(fd), \
            Live(panel(rig, None, SPEEDS[speed_index], message, estopped),
                 console=Console(), refresh_per_second=10, transient=True) as live:
        while duration is None or time.monotonic() - start < duration:
            ready, _, _ = select.select([fd], [], [], 0.05)
            now = time.monotonic()
            if ready:
                data = os.read(fd, 1024)
                if not data:
                    break  # the terminal is gone: the jog expires on its own
                for key in parse_keys(data):
                    if key in moves:
                        keyboard.press(key, now)
                    elif key == "q":
                        return _quit(client, jogging)
                    elif key in ("+", "="):
                        speed_index = min(speed_index + 1, len(SPEEDS) - 1)
                    elif key == "-":
                        speed_index = max(speed_index - 1, 0)
                    else:
                        message, estopped, amplifying = _action(client, rig, key, estopped,
                                                                amplifying, message)
            held = keyboard.held(now)
            try:
                if held and now - last_jog >= RENEW:
                    velocity = sum((moves[k] for k in held), np.zeros(3))
                    reply = client.command("jog", {
                        "velocity": (velocity * SPEEDS[speed_index]).tolist(),
                        "ttl_ms": JOG_TTL_MS}, timeout=1.0)
                    message = (late_renewal(reply) or reply.message) if reply.ok else \
                        f"refused: {reply.message}"
                    last_jog, jogging = now, reply.ok
                elif not held and jogging:
                    client.command("stop", timeout=1.0)
                    jogging, message = False, "released: stopping"
            except ClientError as exc:
                message = str(exc)
            live.update(panel(rig, client.observer.latest_status(), SPEEDS[speed_index],
                              message, estopped))
    return _quit(client, jogging)


def _action(client: RigClient, rig: Rig, key: str, estopped: bool, amplifying: bool,
            message: str) -> tuple[str, bool, bool]:
    try:
        if key == "space":
            client.estop(True, "teleop space bar")
            return "E-STOP engaged (r releases)", True, False
        if key == "r":
            client.estop(False, "teleop release")
            return "e-stop released", False, amplifying
        if key == "f":
            replies = client.reset(rig.module_ids, timeout=1.0)
            refused = [r.message for r in replies if not r.ok]
            return ("fault reset refused: " + "; ".join(refused) if refused
                    else "faults reset"), estopped, amplifying
        if key == "h":
            reply = client.command("hold", timeout=1.0)
            return reply.message, estopped, False
        if key == "a":
            reply = client.command("amplify", {"on": not amplifying}, timeout=1.0)
            return (reply.message if reply.ok else f"refused: {reply.message}", estopped,
                    (not amplifying) if reply.ok else amplifying)
    except ClientError as exc:
        return str(exc), estopped, amplifying
    return message, estopped, amplifying


def _quit(client: RigClient, jogging: bool) -> int:
    if jogging:
        with contextlib.suppress(ClientError):
            client.command("stop", timeout=1.0)
    return 0
