"""diffbot-can knows the J1939 IMU: dump, busload, scan and monitor over hand-written logs.

The frames, worked out by hand (DESIGN.md, "A gyro on the bus"):
  0CF02A80  priority 3, PGN 0xF02A (ARI), source address 0x80 = 128:
            00 7D -> 32000 / 128 - 250 = 0 deg/s; FF FF -> not available;
            00 82 -> 33280 / 128 - 250 = +10 deg/s; CC: FOM y = 0b11 (not available) and
            the reserved bits; 0A -> 10 * 0.5 = 5 ms latency.
  0CF02D2A  priority 3, PGN 0xF02D (ACCS), source address 0x2A = 42:
            D5 80 -> 32981 * 0.01 - 320 = 9.81; CE 7C -> -0.5; 00 7D -> 0 m/s^2;
            latency FF: not available.
"""

from __future__ import annotations

import re

import pytest

from tools.can_cli import main

ARI = "0CF02A80#007DFFFF0082CC0A"
ACCS = "0CF02D2A#D580CE7C007DC0FF"
HB = "001#0000000001000000"  # node 0 heartbeat, IDLE


def _log(tmp_path, with_drive: bool = True) -> str:
    lines = []
    for k in range(10):  # 100 Hz, 10 samples
        t = 1.0 + 0.01 * k
        lines.append(f"({t:.6f}) can0 {ARI}")
        lines.append(f"({t + 0.001:.6f}) can0 {ACCS}")
    if with_drive:
        lines += ["(1.000500) can0 " + HB, "(1.090500) can0 " + HB]
    path = tmp_path / "imu.log"
    path.write_text("".join(ln + "\n" for ln in sorted(lines, key=lambda ln: float(ln[1:9]))))
    return str(path)


def test_dump_names_and_decodes_the_imu_frames(tmp_path, capsys):
    log = _log(tmp_path)
    assert main(["dump", "--log", log]) == 0
    out = capsys.readouterr().out.splitlines()
    ari = [ln for ln in out if "0x0CF02A80" in ln]
    accs = [ln for ln in out if "0x0CF02D2A" in ln]
    assert len(ari) == len(accs) == 10
    line = ari[0]
    assert "imu 128 ARI" in line
    for text in (
        "Rate_X=0 deg/s",
        "Rate_Y=n/a",
        "Rate_Z=10 deg/s",
        "Rate_X_FOM=FULLY_FUNCTIONAL",
        "Rate_Y_FOM=NOT_AVAILABLE",
        "Rate_Latency=5 ms",
    ):
        assert text in line, (text, line)
    assert "Reserved" not in line
    assert "imu 42  ACCS" in accs[0]
    for text in ("Accel_X=9.81 m/s^2", "Accel_Y=-0.5 m/s^2", "Accel_Z=0 m/s^2", "Latency=n/a"):
        assert text in accs[0], (text, accs[0])


@pytest.mark.parametrize(
    "flags, expect",
    [
        (["--message", "accs"], {"ACCS"}),
        (["--message", "imu"], {"ARI", "ACCS"}),
        (["--message", "ARI,heartbeat"], {"ARI", "Heartbeat"}),
        (["--message", "heartbeat"], {"Heartbeat"}),
        (["--node", "42"], {"ACCS"}),
        (["--node", "0"], {"Heartbeat"}),
    ],
)
def test_dump_filters_imu_frames(tmp_path, capsys, flags, expect):
    assert main(["dump", "--log", _log(tmp_path), *flags]) == 0
    out = capsys.readouterr().out.splitlines()
    names = {re.search(r"(ARI|ACCS|Heartbeat)", ln).group(1) for ln in out}
    assert names == expect


def test_busload_names_the_imu_messages(tmp_path, capsys):
    assert main(["busload", "--log", _log(tmp_path, with_drive=False), "-b", "500000"]) == 0
    out = capsys.readouterr().out
    rows = {ln.split()[0]: ln.split() for ln in out.splitlines() if ln.strip()[:1].isdigit()}
    assert rows["0CF02A80"][1:4] == ["128", "ARI", "10"]
    assert rows["0CF02D2A"][1:4] == ["42", "ACCS", "10"]
    # 29-bit frames of 8 bytes: between 131 and 160 bits each on the wire.
    assert 131 <= float(rows["0CF02A80"][5]) <= float(rows["0CF02A80"][6]) == 160


def test_scan_lists_imus_with_their_rates(tmp_path, capsys):
    assert main(["scan", "--log", _log(tmp_path)]) == 0
    out = capsys.readouterr().out
    rows = {
        int(m.group(1)): m.groups()[1:]
        for m in re.finditer(
            r"^\s+(\d+)\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)$", out.split(" drive(s) ")[1], re.M
        )
    }
    assert rows[128] == ("100", "-", "0.00/n/a/10.00", "-")
    assert rows[42] == ("-", "100", "-", "9.81/-0.50/0.00")
    assert "2 IMU(s)" in out
    # A bus with IMUs but no drive: the IMUs are listed, the exit status says "no drive".
    assert main(["scan", "--log", _log(tmp_path, with_drive=False)]) == 1
    captured = capsys.readouterr()
    assert re.search(r"^\s+128\s+100\s", captured.out, re.M)
    assert "no drive answered" in captured.err


def test_monitor_has_an_imu_row_and_does_not_count_it_as_unknown(tmp_path, capsys):
    assert main(["monitor", "--log", _log(tmp_path)]) == 0
    out = capsys.readouterr().out
    imu = next(ln for ln in out.splitlines() if ln.startswith(" imu 128"))
    assert "rate x/y/z 0.00/n/a/10.00 deg/s" in imu
    assert re.search(r"ARI/s\s+100\.0\s+ACCS/s\s+0\.0", imu)
    acc = next(ln for ln in out.splitlines() if ln.startswith(" imu 42"))
    assert "accel x/y/z 9.81/-0.50/0.00 m/s^2" in acc and re.search(r"ACCS/s\s+100\.0", acc)
    assert "extended 0" in out
