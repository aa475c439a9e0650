"""sim.link.HubFeed: a lockstep plant stepped by the bridge's client handler thread keeps
the threaded plant's start-up hold and liveness limit (DESIGN.md "Lockstep contract")."""

from __future__ import annotations

import threading
import time
import uuid

import can

from diffbot_hw.bus import BusConfig, open_bus, serve_hub
from diffbot_hw.protocol.codec import CanSimpleCodec, Cmd, SetAxisState, SetInputTorque
from diffbot_hw.protocol.enums import AxisState
from sim.link import HubFeed
from sim.plant import Plant
from sim.scenario import SimConfig


def _drain(bus: can.BusABC, codec: CanSimpleCodec, seconds: float) -> list:
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        f = bus.recv(0.01)
        if f is not None:
            out.append(codec.decode(f))
    return out


def test_handler_fed_plant_holds_then_keeps_liveness_when_the_host_goes_silent():
    codec = CanSimpleCodec()
    handle, local = serve_hub(f"feed-{uuid.uuid4().hex[:8]}", spin_us=100)
    plant = Plant(SimConfig(lockstep_timeout=0.05), local)
    feed = HubFeed(plant, handle.hub)
    host = open_bus(BusConfig(interface="remote", channel=handle.url, spin_us=100))
    runner = threading.Thread(target=feed.run, kwargs={"duration": 0.5})
    runner.start()
    try:
        idle = _drain(host, codec, 0.2)
        # holding: heartbeats only, no simulated time
        assert idle and {d.cmd for d in idle} == {Cmd.HEARTBEAT}
        assert plant.time == 0.0 and plant.stats.physics_steps == 0
        for node in (0, 1):
            host.send(codec.encode(node, SetAxisState(AxisState.CLOSED_LOOP_CONTROL)))
        armed = _drain(host, codec, 0.3)
        # cycle 0's feedback is out and it waits without a timeout (0.3 s > 0.05 s)
        assert [d.cmd for d in armed].count(Cmd.GET_ENCODER_ESTIMATES) == 2
        assert plant.time == 0.0 and plant.stats.armed_timeouts == 0
        host.send(codec.encode(0, SetInputTorque(0.2)))
        host.send(codec.encode(1, SetInputTorque(-0.2)))
        # the commands step cycle 0 in the handler; then the host is silent and the
        # watchdog completes each cycle after the liveness limit, commands held
        runner.join(30.0)
        assert not runner.is_alive()
        assert plant.handshake_done
        assert plant.time >= 0.5 - 1e-9
        s = plant.stats
        assert s.cycles >= 50 and s.lockstep_timeouts == s.cycles - 1  # all but cycle 0
        # armed while the commands were held, until the drives' own watchdogs acted
        assert 0 < s.armed_timeouts < s.lockstep_timeouts
        # run() ends with both drives IDLE
        assert all(a.state == AxisState.IDLE for a in plant.axes)
    finally:
        plant.request_stop()
        runner.join(5.0)
        host.shutdown()
        handle.stop(close_clients=False)
        plant.close()
        local.shutdown()
