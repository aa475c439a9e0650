"""DESIGN.md "Lockstep contract": a lockstep run is a pure function of its configuration.

Two two-process runs through the demo's own code path (diffbot-sim and diffbotd over the
python-can-remote bridge, :func:`tools.demo.drive`) and two in-process runs of setup B
(:func:`tools.experiments.scenarios.run_scenario`) must give the same telemetry, every
column but the wall-clock ``period`` and ``latency``, row for row and bit for bit (as
written to the CSV). Short runs: a few seconds of simulated time each.
"""

from __future__ import annotations

import csv
import os
import signal
import threading
import time
from pathlib import Path

from sim.plant import Plant
from sim.scenario import SimConfig
from tools.demo import drive
from tools.experiments.scenarios import SCENARIOS, run_scenario

WALL_COLUMNS = {"period", "latency"}


def _table(path: Path) -> tuple[list[str], list[tuple[str, ...]]]:
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    keep = [i for i, name in enumerate(header) if name not in WALL_COLUMNS]
    return [header[i] for i in keep], [tuple(r[i] for i in keep) for r in body]


def _assert_same(a: Path, b: Path, min_rows: int) -> None:
    ha, ra = _table(a)
    hb, rb = _table(b)
    assert ha == hb
    assert len(ra) >= min_rows, f"only {len(ra)} rows"
    for k, (x, y) in enumerate(zip(ra, rb, strict=False)):
        if x != y:
            diff = [(ha[i], x[i], y[i]) for i in range(len(x)) if x[i] != y[i]]
            raise AssertionError(f"row {k} differs: {diff[:6]}")
    assert len(ra) == len(rb)
    # It drove: the rows are not a standing robot's.
    i_v = ha.index("v")
    assert max(abs(float(r[i_v])) for r in ra) > 0.5


def _children(cmd_part: str) -> list[int]:
    """Pids of this process's children whose command line contains ``cmd_part``."""
    pids = []
    for task in Path(f"/proc/{os.getpid()}/task").iterdir():
        try:
            kids = (task / "children").read_text().split()
        except OSError:
            continue
        for pid in kids:
            try:
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            if cmd_part in cmd:
                pids.append(int(pid))
    return pids


def _stall_plant_once(csv_path: Path, after_rows: int, seconds: float, done: list) -> None:
    """SIGSTOP the plant's process for ``seconds`` of wall time once the daemon has written
    ``after_rows`` rows: an overloaded machine, 3x the daemon's feedback timeout."""
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        try:
            rows = csv_path.read_text().count("\n") - 1
        except OSError:
            rows = 0
        if rows >= after_rows:
            pids = _children("sim.cli")
            for pid in pids:
                os.kill(pid, signal.SIGSTOP)
            time.sleep(seconds)
            for pid in pids:
                os.kill(pid, signal.SIGCONT)
            done.append(pids)
            return
        time.sleep(0.01)


def test_two_process_demo_runs_are_identical(tmp_path):
    """The second run's plant is stopped for 0.6 s of wall time mid-run (robot-sim.toml's
    clock = "feedback" counts ages in simulated time): still the same telemetry. The first
    runs without the bridge's spin (a plant thread), the second with it (both ends spin,
    the bridge's handler steps the plant: sim.link.HubFeed): the same trajectory too."""
    runs = []
    stalled: list = []
    for name in ("a", "b"):
        staller = None
        if name == "b":
            csv_b = tmp_path / name / "telemetry.csv"
            staller = threading.Thread(target=_stall_plant_once, args=(csv_b, 100, 0.6, stalled))
            staller.start()
        spin = 0 if name == "a" else 200
        csv_path, status, _wall = drive(tmp_path / name, laps=1, duration=3.0, spin_us=spin)
        if staller is not None:
            staller.join()
        assert status == 0, (tmp_path / name / "sim.log").read_text()[-2000:]
        runs.append(csv_path)
    assert stalled and stalled[0], "the plant's process was not found to stall it"
    _assert_same(*runs, min_rows=290)


def test_in_process_setup_b_runs_are_identical(tmp_path):
    outs = [run_scenario(SCENARIOS["B"], tmp_path / name, laps=1, duration=3.0) for name in "ab"]
    for out in outs:
        assert out.exit_code == 0, out.reason
    _assert_same(outs[0].csv, outs[1].csv, min_rows=290)


def test_plant_link_gives_the_trajectory_of_the_virtual_bus(tmp_path):
    """sim.link.PlantLink (the daemon's frames drive the plant in the daemon's threads)
    against the plant in its own thread over python-can's virtual bus: the same run."""
    sc = SCENARIOS["B"]
    link = run_scenario(sc, tmp_path / "link", laps=1, duration=3.0, transport="link")
    virtual = run_scenario(sc, tmp_path / "virtual", laps=1, duration=3.0, transport="virtual")
    assert link.exit_code == virtual.exit_code == 0, (link.reason, virtual.reason)
    _assert_same(link.csv, virtual.csv, min_rows=290)


def test_plant_holds_until_both_axes_are_armed_and_commanded():
    """The handshake: no simulated time passes, and no encoder frame is sent, before both
    axes are in closed loop; then cycle 0 waits for a command of each, however long."""
    import time
    import uuid

    import can

    from diffbot_hw.protocol.codec import CanSimpleCodec, Cmd, SetAxisState, SetInputTorque
    from diffbot_hw.protocol.enums import AxisState

    codec = CanSimpleCodec()
    channel = f"hold-{uuid.uuid4().hex}"
    plant_bus = can.Bus(interface="virtual", channel=channel)
    host = can.Bus(interface="virtual", channel=channel)
    plant = Plant(SimConfig(lockstep_timeout=0.05), plant_bus)
    seen: list = []

    def drain(seconds: float) -> list:
        out, end = [], time.monotonic() + seconds
        while time.monotonic() < end:
            f = host.recv(0.01)
            if f is not None:
                out.append(codec.decode(f))
        seen.extend(out)
        return out

    try:
        plant.start()
        idle = drain(0.3)  # six lockstep timeouts' worth of wall time
        assert plant.time == 0.0 and plant.stats.physics_steps == 0
        assert {d.cmd for d in idle} == {Cmd.HEARTBEAT}
        host.send(codec.encode(0, SetAxisState(AxisState.CLOSED_LOOP_CONTROL)))
        host.send(codec.encode(0, SetInputTorque(0.5)))
        one = drain(0.3)
        assert plant.time == 0.0 and Cmd.GET_ENCODER_ESTIMATES not in {d.cmd for d in one}
        host.send(codec.encode(1, SetAxisState(AxisState.CLOSED_LOOP_CONTROL)))
        both = drain(0.3)
        # Armed: cycle 0's feedback is out, and it waits (no timeout) for both commands.
        assert [d.cmd for d in both].count(Cmd.GET_ENCODER_ESTIMATES) == 2
        assert plant.time == 0.0 and not plant.handshake_done
        host.send(codec.encode(0, SetInputTorque(0.5)))
        drain(0.3)
        assert plant.time == 0.0
        host.send(codec.encode(1, SetInputTorque(-0.5)))
        deadline = time.monotonic() + 5
        while not plant.handshake_done and time.monotonic() < deadline:
            time.sleep(0.01)
        assert plant.handshake_done and plant.time > 0.0
    finally:
        plant.stop()
        plant.close()
        plant_bus.shutdown()
        host.shutdown()
