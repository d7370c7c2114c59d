"""The ``co3mandr`` command as a user types it: in this process where no rig is needed (every
subcommand's help, its clear errors), as a subprocess of the installed script where it starts
processes (marked integration), and once as a smoke test of the script itself."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from co3mandr.cli import build_parser
from co3mandr.rig.launch import free_port
from runtime.session import endpoint
from schemas.rigfile import load_rig
from tests.support.commands import cli, cli_here
from tests.support.commands import cli_here as run
from tests.support.rigs import PAPER_RIG, weight

SUBCOMMANDS = [("solve",), ("bench", "qp"), ("bench", "loop"), ("sim",), ("agent",),
               ("coordinator", "run"), ("coordinator", "status"), ("coordinator", "goto"),
               ("coordinator", "path"), ("coordinator", "jog"), ("coordinator", "amplify"),
               ("coordinator", "hold"), ("coordinator", "stop"), ("coordinator", "relocate"),
               ("carry",), ("estop",), ("launch",),
               ("router",), ("teleop",), ("workspace",), ("experiment",), ("certs", "make"),
               ("record",), ("replay",), ("view",), ("plot",), ("docs",), ("hw", "scan"),
               ("hw", "check"), ("hw", "monitor"), ("reset",), ("calibrate",),
               ("bench", "calibrate")]


@pytest.mark.integration
def test_the_installed_command_lists_every_subcommand() -> None:
    out = cli("--help")
    assert out.returncode == 0
    parser_names = set(build_parser()._subparsers._group_actions[0].choices)  # type: ignore[union-attr]
    assert parser_names == {words[0] for words in SUBCOMMANDS}
    for name in parser_names:
        assert name in out.stdout


@pytest.mark.parametrize("words", SUBCOMMANDS, ids=" ".join)
def test_every_subcommand_has_help(words: tuple[str, ...]) -> None:
    out = cli_here(*words, "--help")
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("usage: co3mandr " + " ".join(words))


def test_the_hardware_help_reads_the_registry() -> None:
    from agents.backends import HARDWARE

    HARDWARE.register("lab-winch", "nowhere:Nothing")  # a lab's plugin, as its entry point
    try:
        for words in (("agent",), ("launch",)):
            out = cli_here(*words, "--help")
            assert "lab-winch" in " ".join(out.stdout.split()), out.stdout
    finally:
        HARDWARE.unregister("lab-winch")


def test_launch_refuses_an_unknown_backend_naming_the_known() -> None:
    out = cli_here("launch", "--rig", str(PAPER_RIG), "--hardware", "nope", "--duration", "1")
    assert out.returncode == 2
    assert out.stderr.startswith("co3mandr launch: --hardware: unknown hardware backend 'nope'")
    assert "mit-can-emulated" in out.stderr


@pytest.mark.integration
@pytest.mark.parametrize("words", [("sim",), ("agent", "--module", "left-up"),
                                   ("coordinator", "run")], ids=" ".join)
def test_each_process_runs_for_its_duration_and_exits_cleanly(words: tuple[str, ...]) -> None:
    # alone on a free port: a sim with no agent, an agent with no sim, a coordinator with no
    # modules; each starts, runs its second and stops with status 0
    out = cli(*words, "--rig", str(PAPER_RIG), "--listen", endpoint(free_port()),
              "--duration", "1", timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "Traceback" not in out.stderr


@pytest.mark.integration
def test_the_router_runs_for_its_duration() -> None:
    out = cli("router", "--listen", endpoint(free_port()), "--duration", "1", timeout=60)
    assert out.returncode == 0, out.stderr
    assert "zenoh router listening" in out.stdout


@pytest.mark.parametrize("words", [("coordinator", "status"), ("estop",)], ids=" ".join)
def test_clients_without_a_rig_say_so(words: tuple[str, ...]) -> None:
    out = cli_here(*words, "--rig", str(PAPER_RIG), "--connect", endpoint(free_port()))
    assert out.returncode == 2, out.stdout + out.stderr
    assert "cannot open a zenoh session" in out.stderr and "Traceback" not in out.stderr


@pytest.mark.integration
def test_launch_runs_the_rig_for_its_duration(tmp_path: Path) -> None:
    logs = tmp_path / "new" / "logs"  # made on the way
    out = cli("launch", "--rig", str(PAPER_RIG), "--port", str(free_port()), "--duration",
              "8", "--log-dir", str(logs), timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "last status: ACTIVE" in out.stdout
    assert {p.name for p in logs.iterdir()} == {
        "sim.log", "coordinator.log", *(f"agent-{m}.log" for m in
                                        ("left-up", "left-low", "right-up", "right-low"))}


@pytest.mark.integration
def test_bench_loop_measures_a_short_run() -> None:
    """On the sim's clock beside one CPU hog: every figure is there, the CPU per step of each
    process among them, with the machine's calibration."""
    out = cli("bench", "loop", "--seconds", "2", "--settle", "4", "--json", "--clock", "sim",
              "--hogs", "1", "--port", str(free_port()), timeout=180)
    assert out.returncode == 0, out.stderr
    figures = json.loads(out.stdout)
    assert set(figures["loop_hz"]) == {"left-up", "left-low", "right-up", "right-low"}
    # a benchmark measures; it does not assert speed: the loops and the QP ran, at some rate
    assert all(hz > 0.0 for hz in figures["loop_hz"].values())
    assert figures["qp_hz"] > 0.0 and len(figures["cycle_us"]) == 4
    assert set(figures["cpu"]) == {"sim", "coordinator", "agent-left-up", "agent-left-low",
                                   "agent-right-up", "agent-right-low"}
    assert set(figures["cpu_per_step_us"]) == set(figures["cpu"])
    assert all(us > 0.0 for us in figures["cpu_per_step_us"].values())
    assert figures["clock"] == "sim" and figures["hogs"] == 1
    assert 0.0 < figures["realtime_factor"] <= 1.1
    assert figures["calibration"]["python_loop_s"] > 0.0
    assert figures["calibration"]["daqp_8x6_p50_us"] > 0.0
    # a held rig beside a hog trips nothing (the figure: false trips must be 0)
    assert figures["false_trips"] == {"module FAULT": 0, "module SAFE": 0,
                                      "coordinator SAFE": 0, "module out": 0}, figures
    assert figures["hold_flips"] >= 0 and figures["late_cycles"] >= 0


def test_solve_table() -> None:
    out = run("solve", "--rig", str(PAPER_RIG), "--position", "0", "0", "1")
    assert out.returncode == 0, out.stderr
    assert "left-up" in out.stdout and "feasible" in out.stdout


def test_solve_json() -> None:
    out = run("solve", "--rig", str(PAPER_RIG), "--position", "0.2", "0", "1.1", "--json",
              "--modules", "left-up,right-up")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert set(data["tensions"]) == {"left-up", "right-up"}
    assert data["feasible"] is True
    assert data["wrench"]["z"] == pytest.approx(weight(load_rig(PAPER_RIG)), rel=0.01)


def test_solve_infeasible_exits_3() -> None:
    out = run("solve", "--rig", str(PAPER_RIG), "--position", "0", "0", "1",
              "--wrench", "0", "0", "5000", "0", "0", "0")
    assert out.returncode == 3
    assert "NOT feasible" in out.stdout


@pytest.mark.parametrize(("args", "code", "message"), [
    (["--position", "0", "0", "nan"], 2, "not finite"),
    (["--position", "0", "0"], 2, "--position"),
    (["--position", "0", "0", "1", "--modules", "left-up,nobody"], 2, "nobody"),
])
def test_solve_bad_input(args: list[str], code: int, message: str) -> None:
    out = run("solve", "--rig", str(PAPER_RIG), *args)
    assert out.returncode == code
    assert message in out.stderr


def test_solve_coincident_pose_is_a_clear_error() -> None:
    out = run("solve", "--rig", str(PAPER_RIG), "--position", "-1.85", "0", "2.35")
    assert out.returncode == 2  # bad input: a pose on an anchor
    assert out.stderr.startswith("co3mandr solve: at position") and "coincides" in out.stderr


def test_bad_rig_file(tmp_path: Path) -> None:
    rig = tmp_path / "broken.toml"
    rig.write_text(PAPER_RIG.read_text().replace('mass = "27.2 kg"', 'mass = "27.2 furlongs"'))
    out = run("solve", "--rig", str(rig), "--position", "0", "0", "1")
    assert out.returncode == 2
    assert "broken.toml: payload.mass" in out.stderr
    assert "Traceback" not in out.stderr


def test_bench_qp_prints_a_table() -> None:
    out = run("bench", "qp", "--sizes", "2,4", "--steps", "30", "--reference-steps", "10",
              "--edge", "40")
    assert out.returncode == 0, out.stderr
    assert "feasible=True with tensions out of tolerance: 0;" in out.stdout, out.stdout
    rows = [line.split("|")[1:-1] for line in out.stdout.splitlines()
            if line.startswith("| ") and "backend" not in line]
    assert [(r[0].strip(), r[1].strip(), r[2].strip()) for r in rows] == [
        (dof, n, backend) for dof in ("3", "6") for n in ("2", "4")
        for backend in ("daqp", "osqp", "scipy")]
    for row in rows:
        p50, p99 = float(row[4]), float(row[5])
        assert 0.0 < p50 <= p99
        bare = row[9].strip()
        assert (bare != "") is (row[2].strip() == "daqp")  # DAQP's rows time it bare too


def test_bench_scale_times_the_cycle_and_checks_the_qp(tmp_path: Path) -> None:
    """Two sizes, a short window: every part timed, the QP the reference's, the plot made."""
    png = tmp_path / "scale.png"
    out = run("bench", "scale", "--no-launch", "--harness", "4,8", "--seconds", "0.2", "--plot",
              str(png), "--json")
    assert out.returncode == 0, out.stderr
    figures = json.loads(out.stdout)
    assert figures["calibration"].startswith("machine calibration:")
    rows = figures["rows"]
    assert [(r["modules"], r["members"]) for r in rows] == [(4, 4), (8, 8)]
    for r in rows:
        assert 0.0 < r["cycle_p50_us"] <= r["cycle_p99_us"]
        assert all(v > 0.0 for v in r["parts_p50_us"].values()), r
        assert sum(r["parts_p50_us"].values()) < 1.5 * r["cycle_p50_us"], r
        assert r["qp_difference_n"] < 1e-3, r  # the QP exact: scipy's answer to 1 mN
    assert png.stat().st_size > 10_000
    assert figures["launched"] == []
    bad = run("bench", "scale", "--harness", "6")
    assert bad.returncode == 2 and "no sizes" in bad.stderr
    bad = run("bench", "scale", "--modules", "12")
    assert bad.returncode == 2 and "no rig file of 12 modules" in bad.stderr


def test_launch_on_a_port_in_use_is_a_clear_error() -> None:
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        out = run("launch", "--rig", str(PAPER_RIG), "--port", str(port), "--duration", "1")
    assert out.returncode == 2
    assert "already in use" in out.stderr and "Traceback" not in out.stderr


def test_a_rig_is_a_path_or_a_shipped_rigs_name(tmp_path: Path) -> None:
    from co3mandr.shipped import missing_rig, rig_path, shipped_rigs

    assert {"paper-planar4", "spatial-box8", "bridge32"} <= set(shipped_rigs())
    assert Path(rig_path("paper-planar4")) == PAPER_RIG.resolve()
    mine = tmp_path / "paper-planar4.toml"  # a file as given wins over a shipped name
    mine.write_text("")
    assert rig_path(str(mine)) == str(mine)
    assert rig_path("elsewhere/paper-planar4.toml") == "elsewhere/paper-planar4.toml"
    assert rig_path("nowhere") == "nowhere"
    assert "no rig file 'nowhere'" in missing_rig("nowhere")
    assert "paper-planar4" in missing_rig("nowhere")
