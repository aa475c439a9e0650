"""Spatial algebra (eqs. 1-7, 24) against Newton-Euler at the COM and numeric inverses."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from controller.spatial import (
    TABLE_I_INERTIA,
    Inertia,
    bias_force,
    corrupted,
    force_cross,
    forward_dynamics,
    forward_dynamics_paper,
    inverse_dynamics,
    inverse_spatial_inertia,
    spatial_inertia,
)

inertias = st.builds(
    Inertia,
    m=st.floats(1.0, 500.0),
    I_o=st.floats(0.1, 100.0),
    x_o=st.floats(-1.0, 1.0),
    y_o=st.floats(-1.0, 1.0),
)
speeds = st.floats(-5.0, 5.0)
rates = st.floats(-3.0, 3.0)


def newton_euler_wrench(inertia, add, a, v, w):
    """Wrench at {B} that gives the body accelerations, from Newton-Euler at the COM.

    Point B moves with (v, 0) in rotating body axes, so its classical acceleration is
    (a, v w); the COM at r_o adds alpha_dd x r_o - w^2 r_o.
    """
    m, io, xo, yo = inertia.m, inertia.I_o, inertia.x_o, inertia.y_o
    acx = a - add * yo - w * w * xo
    acy = v * w + add * xo - w * w * yo
    fx, fy = m * acx, m * acy
    # Moment about B = moment about COM + r_o x F.
    tau = io * add + xo * fy - yo * fx
    return np.array([tau, fx, fy])


@given(inertias)
def test_inverse_matches_numeric_inverse(inertia):
    I_b = spatial_inertia(inertia)
    np.testing.assert_allclose(
        inverse_spatial_inertia(inertia) @ I_b, np.eye(3), atol=1e-8 * np.linalg.cond(I_b)
    )
    np.testing.assert_allclose(
        inverse_spatial_inertia(inertia), np.linalg.inv(I_b), rtol=1e-7, atol=1e-9
    )
    assert np.linalg.det(I_b) == pytest.approx(inertia.m**2 * inertia.I_o, rel=1e-7)


@given(inertias, speeds, rates)
def test_momentum_matches_com_kinematics(inertia, v, w):
    """I_B v_hat is [angular momentum about B, linear momentum] of the body."""
    m, xo, yo = inertia.m, inertia.x_o, inertia.y_o
    vc = np.array([v - w * yo, w * xo])  # COM velocity in body axes
    h_b = inertia.I_o * w + m * (xo * vc[1] - yo * vc[0])
    expected = np.array([h_b, m * vc[0], m * vc[1]])
    np.testing.assert_allclose(spatial_inertia(inertia) @ [w, v, 0.0], expected, atol=1e-9)


@given(inertias, speeds, rates, st.floats(-5, 5), st.floats(-3, 3))
def test_inverse_dynamics_matches_newton_euler(inertia, v, w, add, a):
    expected = newton_euler_wrench(inertia, add, a, v, w)
    got = inverse_dynamics(inertia, add, a, v, w)
    scale = 1.0 + np.abs(expected).max()
    np.testing.assert_allclose(got, expected, atol=1e-9 * scale)
    # The same through the general spatial equation (6) with the corrected (7).
    vh = np.array([w, v, 0.0])
    eq6 = spatial_inertia(inertia) @ [add, a, 0.0] + force_cross(vh) @ spatial_inertia(inertia) @ vh
    np.testing.assert_allclose(eq6, expected, atol=1e-9 * scale)


@given(inertias, speeds, rates)
def test_bias_force_closed_form(inertia, v, w):
    m, xo, yo = inertia.m, inertia.x_o, inertia.y_o
    expected = [m * xo * v * w, -m * xo * w * w, m * v * w - m * yo * w * w]
    np.testing.assert_allclose(bias_force(v, w, inertia), expected, atol=1e-9)


def test_force_cross_is_dual_of_motion_cross():
    """v x* = -(v x)^T with Featherstone's planar motion cross product."""
    rng = np.random.default_rng(1)
    for _ in range(20):
        w, vx, vy = rng.normal(size=3)
        motion_cross = np.array([[0, 0, 0], [vy, 0, -w], [-vx, w, 0]])
        np.testing.assert_allclose(force_cross(np.array([w, vx, vy])), -motion_cross.T)


@given(inertias, speeds, rates, st.floats(-500, 500), st.floats(-500, 500))
def test_forward_dynamics_inverts_inverse_dynamics(inertia, v, w, tau, fx):
    add, a = forward_dynamics(inertia, tau, fx, v, w)
    back = newton_euler_wrench(inertia, add, a, v, w)
    scale = 1.0 + abs(tau) + abs(fx) + np.abs(back).max()
    np.testing.assert_allclose(back[:2], [tau, fx], atol=1e-8 * scale)


def test_forward_dynamics_env_force_adds():
    inertia = TABLE_I_INERTIA
    add, a = forward_dynamics(inertia, 10.0, 20.0, 1.0, 0.5)
    f = inverse_dynamics(inertia, add, a, 1.0, 0.5, f_env=(3.0, -4.0))
    np.testing.assert_allclose(f[:2], [7.0, 24.0], atol=1e-9)


def test_paper_model_is_free_body_not_constrained():
    """The paper's G ignores the lateral constraint: it differs whenever x_o != 0."""
    inertia = TABLE_I_INERTIA
    con = forward_dynamics(inertia, 10.0, 50.0, 1.0, 0.5)
    pap = forward_dynamics_paper(inertia, 10.0, 50.0, 1.0, 0.5)
    assert abs(con[0] - pap[0]) > 1e-3
    # It is exact for a free body: Phi_B applied to the free-body Newton-Euler wrench.
    centred = Inertia(70.0, 21.0, 0.0, 0.1)
    np.testing.assert_allclose(
        forward_dynamics(centred, 10.0, 50.0, 0.0, 0.0),
        forward_dynamics_paper(centred, 10.0, 50.0, 0.0, 0.0),
        atol=1e-12,
    )


def test_corruption_schedule_follows_section_iv_a():
    real = TABLE_I_INERTIA
    factors_m = [0.25, 0.5, 1.0, 2.0, 4.0]
    factors_c = [3.0, 2.0, 1.0, 0.0, -1.0]
    for lap, (fm, fc) in enumerate(zip(factors_m, factors_c, strict=True)):
        est = corrupted(lap)
        assert est.m == pytest.approx(fm * real.m)
        assert est.I_o == pytest.approx(fm * real.I_o)
        assert est.x_o == pytest.approx(fc * real.x_o)
        assert est.y_o == pytest.approx(fc * real.y_o)
    assert corrupted(2) == real
    with pytest.raises(ValueError):
        corrupted(-1)


@pytest.mark.parametrize("kwargs", [{"m": 0.0}, {"I_o": -1.0}, {"x_o": math.nan}, {"m": math.inf}])
def test_inertia_rejects_bad_values(kwargs):
    with pytest.raises(ValueError):
        Inertia(**kwargs)
