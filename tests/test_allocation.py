"""Wheel allocation (corrected eqs. 25, 27, 31) against statics."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from controller.allocation import resultant, wheel_forces

forces = st.floats(-1e4, 1e4)
positions = st.floats(-2.0, 2.0)
#: wheel lateral positions (y1, y2) [m], far enough apart for the allocation to exist
wheels = st.tuples(positions, positions).filter(lambda y: abs(y[0] - y[1]) >= 1e-2)


def statics(f1, f2, y1, y2):
    """Moment about {B} of forces along x at (0, y_i): tau = sum(x F_y - y F_x)."""
    total = np.cross([0.0, y1, 0.0], [f1, 0.0, 0.0]) + np.cross([0.0, y2, 0.0], [f2, 0.0, 0.0])
    return float(total[2]), f1 + f2


@given(forces, forces, wheels)
def test_allocation_after_resultant_is_identity(f1, f2, ys):
    y1, y2 = ys
    tau, fx = resultant(f1, f2, y1, y2)
    g1, g2 = wheel_forces(tau, fx, y1, y2)
    scale = 1.0 + abs(f1) + abs(f2)
    assert g1 == pytest.approx(f1, abs=1e-9 * scale / abs(y1 - y2))
    assert g2 == pytest.approx(f2, abs=1e-9 * scale / abs(y1 - y2))


@given(forces, forces, wheels)
def test_wheel_forces_reproduce_wrench_by_statics(tau, fx, ys):
    y1, y2 = ys
    f1, f2 = wheel_forces(tau, fx, y1, y2)
    t2, x2 = statics(f1, f2, y1, y2)
    scale = (1.0 + abs(tau) + abs(fx)) * (1.0 + abs(y1) + abs(y2)) / abs(y1 - y2)
    assert t2 == pytest.approx(tau, abs=1e-9 * scale)
    assert x2 == pytest.approx(fx, abs=1e-9 * scale)


def test_symmetric_closed_form_and_sign():
    f1, f2 = wheel_forces(30.0, 100.0, 0.3, -0.3)
    assert f1 == pytest.approx(100.0 / 2 - 30.0 / 0.6)
    assert f2 == pytest.approx(100.0 / 2 + 30.0 / 0.6)
    # Right wheel pushing harder turns left (positive tau).
    assert resultant(0.0, 10.0)[0] == pytest.approx(3.0)


def test_equal_positions_rejected():
    with pytest.raises(ValueError):
        wheel_forces(1.0, 1.0, 0.2, 0.2)
    with pytest.raises(ValueError):
        resultant(1.0, 1.0, 0.2, 0.2)
