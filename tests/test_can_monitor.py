"""diffbot-can monitor: in a pseudo-terminal (keys, ANSI refresh, terminal restored),
as a one-shot table for scripts, and over a log; against sim's plant."""

from __future__ import annotations

import _thread
import os
import re
import sys
import termios
import threading
import time

import can
import pytest
from test_can_peer import bad_dlc_frame, fresh_channel, plant  # noqa: F401  (fixture)

from diffbot_hw.protocol.codec import CanSimpleCodec, ClearErrors, Estop
from tools.can_cli import main

CODEC = CanSimpleCodec()


def bus_args(channel: str) -> list[str]:
    return ["-i", "virtual", "-c", channel]


class Terminal:
    """A pty whose slave end is the monitor's stdin/stdout; a thread drains the master."""

    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        self.stdin = os.fdopen(os.dup(self.slave), "r")
        self.stdout = os.fdopen(os.dup(self.slave), "w")
        self.data = b""
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._drain, daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        import select

        while not self._stop.is_set():
            ready, _, _ = select.select([self.master], [], [], 0.02)
            if ready:
                try:
                    chunk = os.read(self.master, 65536)
                except OSError:
                    return
                with self._lock:
                    self.data += chunk

    def text(self) -> str:
        with self._lock:
            return self.data.decode(errors="replace")

    def wait_for(self, predicate, timeout: float = 5.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate(self.text()):
                return True
            time.sleep(0.02)
        return False

    def type(self, keys: bytes) -> None:
        os.write(self.master, keys)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.stdin.close()
        self.stdout.close()
        os.close(self.slave)
        os.close(self.master)


@pytest.fixture
def terminal():
    term = Terminal()
    try:
        yield term
    finally:
        term.close()


def main_on(term: Terminal, argv: list[str]) -> int:
    """main() with the pty as stdin/stdout (set in the test's call phase: pytest's own
    capture replaces sys.stdout when the call phase starts)."""
    saved = sys.stdin, sys.stdout
    sys.stdin, sys.stdout = term.stdin, term.stdout
    try:
        return main(argv)
    finally:
        sys.stdin, sys.stdout = saved


def both_rows(text: str) -> bool:
    return bool(re.search(r"\n\s+0 IDLE", text)) and bool(re.search(r"\n\s+1 IDLE", text))


def finished(text: str) -> bool:
    """The monitor restored the screen and printed its last table."""
    return "\x1b[?1049l" in text and text.rstrip().endswith("failed")


def shown_for(text: str) -> float:
    """Largest monitor time t= drawn so far."""
    return max((float(m) for m in re.findall(r"t=\s*(\d+\.\d) s", text)), default=0.0)


def run_in_thread_when(term: Terminal, predicate, action) -> threading.Thread:
    def target():
        if term.wait_for(predicate):
            action()

    t = threading.Thread(target=target, daemon=True)
    t.start()
    return t


def test_monitor_in_a_terminal_refreshes_and_quits_on_q(plant, terminal):  # noqa: F811
    channel, _ = plant
    before = termios.tcgetattr(terminal.slave)
    # q once the table has been drawn with both axes for more than half a second (so
    # that rates cover several heartbeats).
    t = run_in_thread_when(
        terminal,
        lambda s: both_rows(s) and shown_for(s) >= 0.6,
        lambda: terminal.type(b"q"),
    )
    status = main_on(
        terminal, ["monitor", *bus_args(channel), "--refresh", "20", "--duration", "10"]
    )
    t.join()
    assert terminal.wait_for(finished)  # the drain thread may lag behind the writes
    text = terminal.text()
    assert status == 0
    assert text.startswith("\x1b[?1049h")  # alternate screen
    assert text.count("\x1b[H") >= 3  # redrawn in place
    assert "(ended: key)" in text
    assert text.rstrip().endswith("failed")  # last table printed on the normal screen
    assert "\x1b[?25h\x1b[?1049l" in text  # cursor and screen restored
    assert termios.tcgetattr(terminal.slave) == before  # cbreak undone
    final = text.split("\x1b[?1049l")[-1]
    for node in (0, 1):
        row = re.search(rf"^\s+{node} IDLE\s+none\s+.*$", final, re.M)
        assert row, final
        fields = row.group(0).split()
        hb_rate, enc_rate = float(fields[-3]), float(fields[-2])
        assert 0 < hb_rate < enc_rate  # encoder every 10 ms, heartbeat every 100 ms
    assert re.search(r"bus:\s+\d+\.\d frames/s\s+load\s+\d+\.\d %", final)


def test_monitor_ctrl_c_exits_cleanly(plant, terminal):  # noqa: F811
    channel, _ = plant
    before = termios.tcgetattr(terminal.slave)
    t = run_in_thread_when(terminal, both_rows, _thread.interrupt_main)
    status = main_on(
        terminal, ["monitor", *bus_args(channel), "--refresh", "20", "--duration", "10"]
    )
    t.join()
    assert status == 0
    assert terminal.wait_for(finished)
    assert "(ended: interrupt)" in terminal.text()
    assert termios.tcgetattr(terminal.slave) == before


def test_monitor_once_shows_polled_values_errors_and_counters(plant, capsys):  # noqa: F811
    """--poll RTRs fill torques and bus voltage (the plant's drives report 24 V); an
    estopped axis shows its error by name; corrupt frames and error frames are counted."""
    channel, _ = plant

    def inject():
        with can.Bus(interface="virtual", channel=channel) as bus:
            # The monitor's first poll (an RTR) says it is listening and knows the drives.
            end = time.monotonic() + 10
            while time.monotonic() < end:
                f = bus.recv(0.05)
                if f is not None and f.is_remote_frame:
                    break
            bus.send(CODEC.encode(1, Estop()))
            for _ in range(3):
                bus.send(bad_dlc_frame(0))
            bus.send(can.Message(is_error_frame=True, arbitration_id=0x040, dlc=8))

    t = threading.Thread(target=inject)
    t.start()
    try:
        status = main(["monitor", *bus_args(channel), "--once", "--duration", "1", "--poll", "5"])
        t.join()
    finally:
        with can.Bus(interface="virtual", channel=channel) as bus:
            bus.send(CODEC.encode(1, ClearErrors()))
    out = capsys.readouterr().out
    assert status == 0
    assert "\x1b" not in out  # plain for scripts
    row0 = re.search(r"^\s+0 IDLE\s+none\s+.*$", out, re.M).group(0)
    assert "0.000/0.000" in row0 and "24.00" in row0
    assert float(row0.split()[-1]) > 0  # RTR answers per second
    row1 = re.search(r"^\s+1 IDLE\s+(\S+)", out, re.M)
    assert row1.group(1) == "ESTOP_REQUESTED"
    assert "disarm reason: ESTOP_REQUESTED" in out
    assert re.search(r"error frames 1\s+bus-off 1", out)
    assert "bad dlc 3" in out


def test_monitor_without_drives_fails(capsys):
    status = main(["monitor", *bus_args(fresh_channel()), "--once", "--duration", "0.3"])
    assert status == 1
    assert "no drive answered" in capsys.readouterr().err


def test_monitor_of_a_log(tmp_path, capsys):
    """Node 2 heartbeat (closed loop) then its encoder: pos 1.5 rev, vel -0.25 rev/s;
    at the log's end the heartbeat is 0.5 s old. A controller error frame with the error
    counters (class 0x204) shows them."""
    import struct

    enc = struct.pack("<ff", 1.5, -0.25).hex().upper()
    log = tmp_path / "m.log"
    log.write_text(
        "(1.000000) can0 041#0000000008000100\n"
        f"(1.010000) can0 049#{enc}\n"
        "(1.200000) can0 20000204#0010000000006081\n"  # controller: RX passive, tec 96 rec 129
        f"(1.500000) can0 049#{enc}\n"
    )
    assert main(["monitor", "--log", str(log)]) == 0
    out = capsys.readouterr().out
    assert re.search(r"error frames 1\b.*tec 96 rec 129", out)
    row = re.search(r"^\s+2 CLOSED_LOOP_CONTROL\s+none\s+.*$", out, re.M)
    fields = row.group(0).split()
    assert float(fields[3]) == 1.5 and float(fields[4]) == -0.25
    assert "0.50s" in fields


def test_monitor_rates_and_load_from_exact_timestamps(tmp_path, capsys):
    """Over a log the times are exact. Node 0: heartbeat every 100 ms and encoder every
    10 ms for 0.5 s (6 and 51 frames) -> 10.0 and 100.0 per second. Node 1: its heartbeats
    stopped 0.5 s before the end (two, 0.1 s apart): 1 interval over the 0.5 s since the
    last one -> 2.0 per second, decaying instead of showing a stale 10."""
    enc = "0000803F00000000"
    lines = [f"({10 + 0.1 * k:.6f}) can0 001#0000000001000100" for k in range(6)]
    lines += [f"({10 + 0.01 * k:.6f}) can0 009#{enc}" for k in range(51)]
    lines += ["(9.900000) can0 021#0000000001000100", "(10.000000) can0 021#0000000001000100"]
    lines.sort(key=lambda ln: float(ln[1 : ln.index(")")]))
    log = tmp_path / "rates.log"
    log.write_text("\n".join(lines) + "\n")
    assert main(["monitor", "--log", str(log), "--bitrate", "500000"]) == 0
    out = capsys.readouterr().out
    row0 = re.search(r"^\s+0 IDLE.*$", out, re.M).group(0).split()
    assert float(row0[-3]) == pytest.approx(10.0) and float(row0[-2]) == pytest.approx(100.0)
    row1 = re.search(r"^\s+1 IDLE.*$", out, re.M).group(0).split()
    assert float(row1[-3]) == pytest.approx(2.0)
    assert "of 500000 bit/s" in out


def test_monitor_cuts_lines_to_the_terminal_width(plant, terminal):  # noqa: F811
    import fcntl
    import struct

    channel, _ = plant
    fcntl.ioctl(terminal.slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 60, 0, 0))
    t = run_in_thread_when(terminal, both_rows, lambda: terminal.type(b"q"))
    status = main_on(terminal, ["monitor", *bus_args(channel), "--duration", "10"])
    t.join()
    assert status == 0
    assert terminal.wait_for(finished)
    screen = terminal.text().split("\x1b[?1049l")[0]
    drawn = [ln.split("\x1b[K")[0].split("\x1b[H")[-1] for ln in screen.split("\n")]
    assert max(len(ln) for ln in drawn if "\x1b" not in ln) <= 60
    assert any(len(ln) == 60 for ln in drawn)
