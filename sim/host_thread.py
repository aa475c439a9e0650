"""The plant against a host in a thread: a lockstep run over a python-can virtual bus.

Benchmarks and tests drive the plant with a small host of their own (a responder that
answers each pair of encoder frames with torques). This holds the part they share: the
two buses on one channel, the host thread, the run and the teardown.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import can

from sim.plant import GroundTruth, Plant
from sim.scenario import SimConfig

__all__ = ["run_against_host"]


def run_against_host(
    config: SimConfig,
    seconds: float,
    host: Callable[[can.BusABC, threading.Event], None],
    *,
    channel: str,
    on_cycle: Callable[[GroundTruth], None] | None = None,
    before_run: Callable[[], None] | None = None,
) -> int:
    """Runs a :class:`Plant` of ``config`` for ``seconds`` [s] of simulated time on the
    virtual ``channel``, with ``host(bus, done)`` in a thread on a second bus of that
    channel; ``done`` is set once the run ends, and the host is expected to return soon
    after. ``on_cycle`` goes to the plant; ``before_run`` is called just before the run
    starts. Returns the plant's lockstep timeouts."""
    plant_bus = can.Bus(interface="virtual", channel=channel)
    host_bus = can.Bus(interface="virtual", channel=channel)
    plant = Plant(config, plant_bus, on_cycle=on_cycle)
    done = threading.Event()
    th = threading.Thread(target=host, args=(host_bus, done), daemon=True)
    th.start()
    try:
        if before_run is not None:
            before_run()
        plant.run(seconds)
    finally:
        done.set()
        th.join()
        timeouts = plant.stats.lockstep_timeouts
        plant.close()
        plant_bus.shutdown()
        host_bus.shutdown()
    return timeouts
