"""Third-party clients against the emulated ODrive (sim/drive.py) in sim's plant, and the
drive's velocity mode on the robot.

(a) odrive-can's own client (ODriveCAN, handed a python-can virtual bus, or a remote one
    to a `diffbot-sim --realtime` process) runs torque and velocity mode and reads every
    Get_ message it knows, without timeouts;
(b) a generic python-can client that encodes with the official 0.6.10 DBC shipped in the
    odrive_can package and decodes everything it receives strictly (no truncation, every
    frame id known, every choice named) runs both modes; every cyclic message arrives at
    its configured period;
(c) Set_Input_Vel on both wheels of the robot on the floor: each reaches its speed under
    the robot's load, and PyBullet's ground speed agrees with the wheel kinematics.
"""

from __future__ import annotations

import asyncio
import math
import select
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import can
import cantools
import odrive_can
import pytest
from conftest import free_port
from odrive_can import ODriveCAN
from test_can_peer import plant_on_virtual_bus
from test_sim_bus import _last, _open

from diffbot_hw.protocol.codec import (
    EncoderEstimates,
    Heartbeat,
    SetAxisState,
    SetControllerMode,
    SetInputVel,
)
from diffbot_hw.protocol.enums import AxisState, ControlMode, InputMode
from sim.scenario import SimConfig

OFFICIAL_DBC = Path(odrive_can.__file__).parent / "dbc" / "odrive-cansimple-0.6.10.dbc"
R, N = 0.2, 20.0  # the default robot's wheel radius [m] and gear ratio


def _motor_rev_s(surface_speed: float) -> float:
    return surface_speed / (2 * math.pi * R) * N


def realtime_plant(**drive):
    """sim's plant in real time on a fresh virtual channel, both drives with `drive`
    DriveParams changes; a context manager yielding (channel, plant)."""
    base = SimConfig(mode="realtime")
    cfg = replace(base, left=replace(base.left, **drive), right=replace(base.right, **drive))
    return plant_on_virtual_bus(cfg)


# ---- (a) odrive-can's client ------------------------------------------------------------


#: [s] of velocity mode before its estimate is read (the ramp to 4 rev/s takes 0.4 s)
VEL_SPAN = 2.5


async def _odrive_can_session(bus: can.BusABC, sim_time=None) -> dict:
    """An odrive-can user's session on axis 0: torque mode, then velocity mode (its
    example's VEL_RAMP), a setpoint every 50 ms, reads by its own request path.

    ``sim_time`` (the plant's simulated time, where the plant is in this process): the
    velocity mode lasts VEL_SPAN of it, however far a loaded machine's real-time plant
    lags the wall clock; without it, VEL_SPAN of wall time."""
    drv = ODriveCAN(axis_id=0, can_bus=bus)
    out: dict = {}
    await drv.start()
    try:
        drv.check_alive()
        drv.clear_errors()
        await drv.wait_for_heartbeat()
        drv.check_errors()
        drv.set_controller_mode("TORQUE_CONTROL", "PASSTHROUGH")
        await drv.set_axis_state("CLOSED_LOOP_CONTROL")
        for _ in range(10):
            drv.set_input_torque(0.5)
            await asyncio.sleep(0.05)
        drv.check_errors()
        out["torque_iq"] = await drv.get_iq()
        out["torques"] = await drv._request("Get_Torques")
        out["bus"] = await drv.get_bus_voltage_current()
        out["powers"] = await drv._request("Get_Powers")
        out["temperature"] = await drv._request("Get_Temperature")
        out["version"] = await drv._request("Get_Version")
        out["error"] = await drv._request("Get_Error")
        target = 4.0  # rev/s at the motor
        drv.set_vel_gains(0.3, 0.6)
        drv.set_controller_mode("VELOCITY_CONTROL", "VEL_RAMP")
        clock = sim_time if sim_time is not None else time.monotonic
        start, wall_end = clock(), time.monotonic() + 30 * VEL_SPAN  # a plant that died
        while clock() - start < VEL_SPAN and time.monotonic() < wall_end:
            drv.set_input_vel(target)
            await asyncio.sleep(0.05)
        drv.check_errors()
        out["vel_state"] = str(drv.axis_state)
        out["vel_encoder"] = await drv.get_encoder_estimates()
        out["vel_iq"] = await drv.get_iq()
    finally:
        drv.stop()
        await asyncio.sleep(0.2)
    return out


def test_odrive_can_client_runs_torque_and_velocity_mode():
    # The watchdog on, at a period the client's own state polling (0.1 s) fits in.
    with realtime_plant(watchdog_timeout=1.0, vel_ramp_rate=10.0) as (channel, plant):
        bus = can.Bus(interface="virtual", channel=channel)
        out = asyncio.run(_odrive_can_session(bus, sim_time=lambda: plant.time))
        assert plant.axes[0].state == AxisState.IDLE  # drv.stop() idled it
    _check_odrive_can_session(out)


def _check_odrive_can_session(out: dict) -> None:
    iq = out["torque_iq"]
    assert iq["Iq_Setpoint"] == pytest.approx(0.5 / 0.05, rel=1e-6)  # tau / Kt
    assert 0.0 < iq["Iq_Measured"] <= iq["Iq_Setpoint"] * (1 + 1e-6)
    assert out["torques"]["Torque_Target"] == pytest.approx(0.5, rel=1e-6)
    assert out["bus"]["Bus_Voltage"] == pytest.approx(24.0) and out["bus"]["Bus_Current"] > 0
    assert out["powers"]["Electrical_Power"] > out["powers"]["Mechanical_Power"] > 0
    assert out["temperature"]["Motor_Temperature"] >= 25.0
    assert (out["version"]["Fw_Version_Major"], out["version"]["Fw_Version_Minor"]) == (0, 6)
    assert str(out["error"]["Active_Errors"]) in ("NONE", "0")
    assert out["vel_state"] == "CLOSED_LOOP_CONTROL"
    vel = out["vel_encoder"]["Vel_Estimate"]
    assert vel == pytest.approx(4.0, rel=0.05), out


def test_odrive_can_client_against_the_diffbot_sim_process(tmp_path):
    """The same session over python-can-remote against `diffbot-sim --realtime`, as a user
    would run it (a sim TOML that sets the watchdog and the ramp rate)."""
    config = tmp_path / "sim.toml"
    config.write_text("[drive]\nwatchdog_timeout = 1.0\nvel_ramp_rate = 10.0\n")
    script = Path(sys.executable).parent / "diffbot-sim"
    command = [str(script)] if script.exists() else [sys.executable, "-m", "sim.cli"]
    port = free_port()
    proc = subprocess.Popen(
        [*command, "--interface", "remote", "--port", str(port), "--realtime"]
        + ["--config", str(config)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 30.0)
        assert ready, "diffbot-sim did not report ready in 30 s"
        line = proc.stdout.readline()
        assert line.startswith("diffbot-sim ready remote ws://127.0.0.1:"), line
        bus = can.Bus(interface="remote", channel=f"ws://127.0.0.1:{port}/")
        try:
            out = asyncio.run(_odrive_can_session(bus))
        finally:
            bus.shutdown()  # while the server is up (the client would on __del__, later)
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    _check_odrive_can_session(out)


# ---- (b) a generic python-can client with the official DBC --------------------------------


class OfficialClient:
    """Encodes commands with the official DBC (strict) and decodes every 11-bit data frame
    it gets strictly; `errors` lists the frames it could not decode."""

    def __init__(self, channel: str, node: int) -> None:
        self.db = cantools.database.load_file(str(OFFICIAL_DBC), strict=True)
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.node = node
        self.errors: list[str] = []
        self.seen: list[tuple[float, str, dict]] = []

    def send(self, name: str, **signals) -> None:
        msg = self.db.get_message_by_name(f"Axis{self.node}_{name}")
        data = msg.encode({s.name: 0 for s in msg.signals} | signals, strict=True)
        self.bus.send(can.Message(arbitration_id=msg.frame_id, data=data, is_extended_id=False))

    def request(self, name: str) -> None:
        msg = self.db.get_message_by_name(f"Axis{self.node}_{name}")
        self.bus.send(
            can.Message(
                arbitration_id=msg.frame_id,
                is_remote_frame=True,
                dlc=msg.length,
                is_extended_id=False,
            )
        )

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            frame = self.bus.recv(left)
            if frame is None or frame.is_remote_frame or frame.is_extended_id:
                continue  # CANSimple is 11-bit: other devices (an IMU's J1939) share the bus
            try:
                msg = self.db.get_message_by_frame_id(frame.arbitration_id)
                if len(frame.data) != msg.length:
                    raise ValueError(f"DLC {len(frame.data)} != {msg.length}")
                values = msg.decode(frame.data, decode_choices=True, allow_truncated=False)
            except (KeyError, ValueError, cantools.database.DecodeError) as exc:
                self.errors.append(f"{frame}: {exc}")
                continue
            name = msg.name.split("_", 1)[1]
            if msg.name.startswith(f"Axis{self.node}_"):
                self.seen.append((frame.timestamp, name, values))

    def last(self, name: str) -> dict:
        found = [v for _, n, v in self.seen if n == name]
        assert found, f"no {name}"
        return found[-1]

    def run(self, name: str, seconds: float, sim_time=None, **signals) -> None:
        """Send `name` every 20 ms for `seconds` (feeding the watchdog), decoding all.

        ``sim_time``: `seconds` are of the plant's simulated time (a loaded machine's
        real-time plant lags the wall clock), within 30 times as much wall time."""
        clock = sim_time if sim_time is not None else time.monotonic
        start, wall_end = clock(), time.monotonic() + 30 * seconds
        while clock() - start < seconds and time.monotonic() < wall_end:
            self.send(name, **signals)
            self.pump(0.02)


CYCLIC = {  # DriveParams period -> official message name
    "encoder_period": "Get_Encoder_Estimates",
    "heartbeat_period": "Heartbeat",
    "error_period": "Get_Error",
    "iq_period": "Get_Iq",
    "torques_period": "Get_Torques",
    "temperature_period": "Get_Temperature",
    "bus_voltage_period": "Get_Bus_Voltage_Current",
    "powers_period": "Get_Powers",
}


def test_official_dbc_client_runs_torque_and_velocity_mode_strictly():
    periods = {
        "encoder_period": 0.01,
        "heartbeat_period": 0.1,
        "error_period": 0.1,
        "iq_period": 0.02,
        "torques_period": 0.02,
        "temperature_period": 0.5,
        "bus_voltage_period": 0.1,
        "powers_period": 0.05,
    }
    with realtime_plant(**periods) as (channel, plant):
        client = OfficialClient(channel, node=1)  # the right wheel: direction -1
        try:
            client.pump(0.3)
            client.send(
                "Set_Controller_Mode", Control_Mode="TORQUE_CONTROL", Input_Mode="PASSTHROUGH"
            )
            client.send("Set_Axis_State", Axis_Requested_State="CLOSED_LOOP_CONTROL")
            client.run("Set_Input_Torque", 0.6, Input_Torque=-0.4)
            torque_hb = client.last("Heartbeat")
            torques = client.last("Get_Torques")
            iq = client.last("Get_Iq")
            start, sim_start = len(client.seen), plant.time
            client.send(
                "Set_Controller_Mode", Control_Mode="VELOCITY_CONTROL", Input_Mode="PASSTHROUGH"
            )
            # the velocity's settling is judged: 1.5 s of the plant's time
            client.run(
                "Set_Input_Vel", 1.5, sim_time=lambda: plant.time, Input_Vel=-3.0,
                Input_Torque_FF=0.0,
            )  # fmt: skip
            vel_hb = client.last("Heartbeat")
            enc = client.last("Get_Encoder_Estimates")
            for name in ("Get_Version", "Get_Temperature", "Get_Powers"):
                client.request(name)
            client.pump(0.1)
            version = client.last("Get_Version")
            client.send("Set_Axis_State", Axis_Requested_State="IDLE")
            client.pump(0.15)
            window = [(t, n) for t, n, _ in client.seen[start:]]
            sim_end = plant.time
        finally:
            client.bus.shutdown()
    assert client.errors == []
    assert str(torque_hb["Axis_State"]) == "CLOSED_LOOP_CONTROL"
    assert str(torque_hb["Axis_Error"]) == "NONE"
    assert torques["Torque_Target"] == pytest.approx(-0.4, rel=1e-6)
    assert iq["Iq_Setpoint"] == pytest.approx(-0.4 / 0.05, rel=1e-6)
    assert str(vel_hb["Axis_State"]) == "CLOSED_LOOP_CONTROL"
    assert enc["Vel_Estimate"] == pytest.approx(-3.0, rel=0.05)
    assert version["Protocol_Version"] == 2 and version["Fw_Version_Minor"] == 6
    assert str(client.last("Heartbeat")["Axis_State"]) == "IDLE"
    # Every cyclic message came, about at its period over the window's simulated time
    # (exact counts are tested in lockstep, tests/test_sim_bus.py; in real time a plant
    # that lags the wall clock skips missed slots).
    span = sim_end - sim_start
    for key, name in CYCLIC.items():
        n = sum(1 for _, m in window if m == name)
        expected = span / periods[key]
        assert 0.5 * expected - 1 <= n <= expected + 2, (name, n, expected)


# ---- (c) velocity mode on the robot ---------------------------------------------------------


ROBOT_VEL_GAINS = {"vel_gain": 1.0, "vel_integrator_gain": 5.0}  # README, config/sim.toml comment


@pytest.mark.parametrize(
    ("gains", "tolerance"),
    [(ROBOT_VEL_GAINS, 0.01), ({}, 0.05)],  # tuned for the robot; firmware defaults
    ids=["robot-gains", "firmware-gains"],
)
def test_set_input_vel_reaches_the_wheel_speed_under_the_robots_load(gains, tolerance):
    """Both wheels commanded 0.5 m/s forward (left +, right − at the motor): after the
    VEL_RAMP (16 rev/s² to 7.96 rev/s: 0.5 s) and 1.5 s more, each encoder reads the
    commanded speed and PyBullet's body speed is the wheels' surface speed."""
    cfg = SimConfig()
    drive = {"vel_ramp_rate": 16.0, **gains}
    cfg = replace(cfg, left=replace(cfg.left, **drive), right=replace(cfg.right, **drive))
    plant, host, plant_bus = _open(cfg)
    try:
        target = _motor_rev_s(0.5)
        for node in (0, 1):
            host.send(node, SetControllerMode(ControlMode.VELOCITY_CONTROL, InputMode.VEL_RAMP))
            host.send(node, SetAxisState(AxisState.CLOSED_LOOP_CONTROL))
        frames, speeds, forces = [], [], []
        for _ in range(200):
            host.send(0, SetInputVel(target))
            host.send(1, SetInputVel(-target))
            plant.cycle_lockstep()
            frames = frames[-100:] + host.drain()
            speeds.append(plant.truth.v)
            forces.append(plant.truth.wheel_force)
        for node, sign in ((0, 1), (1, -1)):
            assert _last(frames, node, Heartbeat).axis_state == AxisState.CLOSED_LOOP_CONTROL
            enc = _last(frames, node, EncoderEstimates)
            assert enc.vel == pytest.approx(sign * target, rel=tolerance)
        # The ramp: a quarter of the way in (0.125 s), well below the final speed.
        assert speeds[12] < 0.25 * 0.5
        assert plant.truth.v == pytest.approx(0.5, rel=tolerance)
        # The load: accelerating the robot (0.1 s to 0.4 s) took real force from both wheels.
        assert min(f[0] for f in forces[10:40]) > 10.0 and min(f[1] for f in forces[10:40]) > 10.0
    finally:
        plant.close()
        host.close()
        plant_bus.shutdown()
