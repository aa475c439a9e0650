"""diffbot_hw.arming.Armed: arms with confirmation, and ends in zero torque then IDLE on
every way out (normal end, an exception in the body, a failure while arming)."""

from __future__ import annotations

import pytest
from conftest import wait_for
from drive_peer import DriveRig, bench_axes

from diffbot_hw.arming import Armed, ArmingError
from diffbot_hw.protocol import codec as C
from diffbot_hw.protocol.enums import AxisState


@pytest.fixture
def drives(request):
    with bench_axes(request.param, "arming") as (peer, axes):
        yield peer, axes


def _ends_in_zero_then_idle(peer: DriveRig, node: int) -> None:
    seq = peer.commands(node)
    idles = [i for i, m in enumerate(seq) if m == C.SetAxisState(AxisState.IDLE)]
    assert idles, f"node {node}: no IDLE request"
    before = [m for m in seq[: idles[-1]] if isinstance(m, C.SetInputTorque)]
    assert before and before[-1] == C.SetInputTorque(0.0), seq[-6:]
    assert not [m for m in seq[idles[-1] :] if isinstance(m, C.SetInputTorque) and m.torque]


@pytest.mark.parametrize("drives", [[(1,), (2,)]], indirect=True)
def test_arms_both_and_disarms_on_an_exception_in_the_body(drives):
    peer, axes = drives
    with pytest.raises(RuntimeError, match="boom"):  # noqa: PT012
        with Armed(axes, startup_timeout=2.0, state_timeout=1.0) as armed:
            assert armed.armed
            assert [peer.by_node[n].state for n in (1, 2)] == [AxisState.CLOSED_LOOP_CONTROL] * 2
            assert all(a.expected_state == AxisState.CLOSED_LOOP_CONTROL for a in axes)
            axes[0].set_torque(0.5)
            raise RuntimeError("boom")
    assert wait_for(lambda: all(peer.by_node[n].state == AxisState.IDLE for n in (1, 2)))
    assert sorted(armed.idle_confirmed) == [1, 2] and armed.unconfirmed == []
    for node in (1, 2):
        _ends_in_zero_then_idle(peer, node)
        assert peer.by_node[node].input_torque == 0.0


@pytest.mark.parametrize("drives", [[(1,), (2, "refuse")]], indirect=True)
def test_a_drive_that_does_not_arm_fails_arming_and_both_end_idle(drives):
    peer, axes = drives
    with pytest.raises(ArmingError, match="node 2"):
        with Armed(axes, startup_timeout=2.0, state_timeout=0.2):
            pytest.fail("the body must not run")
    assert wait_for(lambda: peer.by_node[1].state == AxisState.IDLE)
    for node in (1, 2):
        _ends_in_zero_then_idle(peer, node)


@pytest.mark.parametrize("drives", [[(1,), (3, "silent")]], indirect=True)
def test_a_missing_heartbeat_names_the_node(drives):
    _peer, axes = drives
    with pytest.raises(ArmingError, match=r"no heartbeat from node\(s\) 3 within 0.2 s"):
        with Armed(axes, startup_timeout=0.2):
            pass
