"""The rigid-body plant against independent references: a world-frame DAE solve,
energy balance, impulse-momentum, a steady circle and the motor window."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from controller.spatial import Inertia, forward_dynamics
from sim.rigid_body import PlantParams, PlantState, RigidBodyPlant, accelerations, motor_window


def rot(h):
    c, s = math.cos(h), math.sin(h)
    return np.array([[c, -s], [s, c]])


def cross2(a, b):
    return a[0] * b[1] - a[1] * b[0]


def dae_accelerations(p, heading, v, w, f1, f2, tau_e=0.0, f_xe=0.0, fw=(0.0, 0.0)):
    """Lagrange-multiplier solve in world coordinates q = (x_c, y_c, theta).

    M q'' = Q + A^T lambda with the no-slip constraint A q' = 0, A = n^T [I, -J R r_o],
    solved at acceleration level A q'' = -A' q' by numpy.
    """
    R = rot(heading)
    t_hat, n_hat = R[:, 0], R[:, 1]
    r_o = R @ [p.x_o, p.y_o]
    J = np.array([[0.0, -1.0], [1.0, 0.0]])
    pc_dot = v * t_hat + w * (J @ r_o)
    M = np.diag([p.m, p.m, p.I_o])
    A = np.array([n_hat[0], n_hat[1], -(n_hat @ (J @ r_o))])
    Adot_qdot = -w * (t_hat @ pc_dot)  # d/dt n = -w t
    force = (f1 + f2 + f_xe) * t_hat + np.asarray(fw)
    torque = tau_e
    for f, y in ((f1, 0.5 * p.track), (f2, -0.5 * p.track)):
        torque += cross2(R @ [0.0, y] - r_o, f * t_hat)
    torque += cross2(-r_o, f_xe * t_hat)
    K = np.zeros((4, 4))
    K[:3, :3] = M
    K[:3, 3] = -A
    K[3, :3] = A
    rhs = np.array([force[0], force[1], torque, -Adot_qdot])
    sol = np.linalg.solve(K, rhs)
    pc_dd, th_dd, lam = sol[:2], sol[2], sol[3]
    pb_dd = pc_dd - th_dd * (J @ r_o) + w * w * r_o
    return th_dd, float(t_hat @ pb_dd), lam


fl = st.floats(-400.0, 400.0)


@given(
    m=st.floats(10.0, 200.0),
    io=st.floats(1.0, 50.0),
    xo=st.floats(-0.5, 0.5),
    yo=st.floats(-0.5, 0.5),
    heading=st.floats(-3.1, 3.1),
    v=st.floats(-3.0, 3.0),
    w=st.floats(-2.0, 2.0),
    f1=fl,
    f2=fl,
    tau_e=st.floats(-50, 50),
    f_xe=st.floats(-100, 100),
    fwx=st.floats(-100, 100),
    fwy=st.floats(-100, 100),
)
def test_closed_form_matches_world_frame_dae(
    m, io, xo, yo, heading, v, w, f1, f2, tau_e, f_xe, fwx, fwy
):
    p = PlantParams(m=m, I_o=io, x_o=xo, y_o=yo)
    c, s = math.cos(heading), math.sin(heading)
    f_t, f_n = fwx * c + fwy * s, -fwx * s + fwy * c
    got = accelerations(p, v, w, f1, f2, tau_e, f_xe, f_t, f_n)
    ref = dae_accelerations(p, heading, v, w, f1, f2, tau_e, f_xe, (fwx, fwy))
    np.testing.assert_allclose(got, ref, rtol=1e-8, atol=1e-8)


@given(v=st.floats(-3.0, 3.0), w=st.floats(-2.0, 2.0), f1=fl, f2=fl)
def test_plant_agrees_with_controller_spatial_model(v, w, f1, f2):
    """Two derivations (COM Newton-Euler here, spatial algebra in controller) agree."""
    p = PlantParams()
    add, a, _ = accelerations(p, v, w, f1, f2)
    tau, fx = -0.3 * f1 + 0.3 * f2, f1 + f2
    ref = forward_dynamics(Inertia(p.m, p.I_o, p.x_o, p.y_o), tau, fx, v, w)
    np.testing.assert_allclose([add, a], ref, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("method,rtol", [("rk4", 1e-6), ("semi_implicit", 2e-2)])
def test_energy_balance(method, rtol):
    """Work of the wheel forces equals the change of kinetic energy (the lateral
    constraint force does no work)."""
    plant = RigidBodyPlant(PlantParams(method=method), heading=0.3, v=0.5, omega=0.2)
    e0 = plant.kinetic_energy()
    work = 0.0
    y1 = 0.3
    for k in range(3000):
        f1 = 60.0 * math.sin(0.01 * k)
        f2 = 40.0 + 30.0 * math.cos(0.013 * k)
        v0, w0 = plant.state.v, plant.state.omega
        st_ = plant.step(f1, f2, duration=0.001)
        # Trapezoid of power over the 1 ms substep (forces held across it).
        p0 = f1 * (v0 - w0 * y1) + f2 * (v0 + w0 * y1)
        p1 = f1 * (st_.v - st_.omega * y1) + f2 * (st_.v + st_.omega * y1)
        work += 0.5e-3 * (p0 + p1)
        assert (st_.f_left, st_.f_right) == (f1, f2)  # inside the window all along
    de = plant.kinetic_energy() - e0
    assert abs(de) > 10.0
    assert de == pytest.approx(work, rel=rtol)


def test_impulse_momentum_with_centred_mass():
    p = PlantParams(x_o=0.0, y_o=0.0)
    plant = RigidBodyPlant(p)
    st_ = plant.step(50.0, 50.0, duration=2.0)
    assert st_.v == pytest.approx(100.0 * 2.0 / 70.0, rel=1e-9)
    assert st_.omega == pytest.approx(0.0, abs=1e-12)
    assert st_.x == pytest.approx(0.5 * 100.0 / 70.0 * 4.0, rel=1e-9)
    # A pure couple from rest: angular impulse over I_o.
    plant = RigidBodyPlant(p)
    st_ = plant.step(-20.0, 20.0, duration=1.0)
    assert st_.omega == pytest.approx(2 * 20.0 * 0.3 / 21.0, rel=1e-9)
    assert st_.v == pytest.approx(0.0, abs=1e-12)


def test_steady_circle_with_offset_com():
    """Forces that cancel the velocity-product terms keep v and omega constant; the
    axle midpoint then runs on a circle of radius v/omega (no lateral slip)."""
    p = PlantParams()
    v, w = 1.0, 0.4
    # Solve accelerations(v, w, f1, f2) = 0 for the wheel forces (linear in f).
    a0 = np.array(accelerations(p, v, w, 0.0, 0.0)[:2])
    cols = [np.array(accelerations(p, v, w, *e)[:2]) - a0 for e in ((1.0, 0.0), (0.0, 1.0))]
    f = np.linalg.solve(np.column_stack(cols), -a0)
    plant = RigidBodyPlant(p, v=v, omega=w)
    for _ in range(1000):
        st_ = plant.step(*f, duration=0.01)
    assert st_.v == pytest.approx(v, abs=1e-8)
    assert st_.omega == pytest.approx(w, abs=1e-8)
    r = v / w
    assert math.hypot(st_.x - 0.0, st_.y - r) == pytest.approx(r, abs=1e-8)
    assert st_.heading == pytest.approx(math.remainder(w * 10.0, 2 * math.pi), abs=1e-8)


def test_motor_window_eq33():
    assert motor_window(0.0, 300.0, 5.0) == (-300.0, 300.0)
    assert motor_window(2.5, 300.0, 5.0) == (-300.0, 150.0)
    assert motor_window(-2.5, 300.0, 5.0) == (-150.0, 300.0)
    assert motor_window(5.0, 300.0, 5.0) == (-300.0, 0.0)
    assert motor_window(12.0, 300.0, 5.0) == (-300.0, -300.0)
    assert motor_window(-12.0, 300.0, 5.0) == (300.0, 300.0)


def test_plant_applies_true_motor_window():
    plant = RigidBodyPlant(PlantParams(f_stall=150.0), v=2.5)
    st_ = plant.step(1000.0, -1000.0, duration=0.001)
    assert st_.f_left == pytest.approx(75.0)  # hi at 2.5 m/s
    assert st_.f_right == pytest.approx(-150.0)


def test_resistance_and_environment():
    """Rolling resistance stops a coasting robot; a constant push is balanced by statics."""
    p = PlantParams(rolling_coeff=0.02, viscous=1.0, x_o=0.0, y_o=0.0)
    plant = RigidBodyPlant(p, v=1.0)
    st_ = plant.step(0.0, 0.0, duration=5.0)
    assert abs(st_.v) < 0.01 and st_.x > 0.5
    push = PlantParams(env_body=(0.0, 40.0), x_o=0.0, y_o=0.0)
    plant = RigidBodyPlant(push)
    st_ = plant.step(-20.0, -20.0, duration=1.0)
    assert st_.v == pytest.approx(0.0, abs=1e-12)
    # A world-frame side force on an offset COM only yaws the robot (no slip).
    side = PlantParams(env_world=(0.0, 50.0), x_o=-0.2, y_o=0.0)
    plant = RigidBodyPlant(side)
    st_ = plant.step(0.0, 0.0, duration=0.01)
    assert st_.omega < 0.0 and abs(st_.y) < 1e-9
    calls = []

    def env_fn(t, s):
        calls.append(t)
        assert isinstance(s, PlantState)
        return 0.0, 10.0

    plant = RigidBodyPlant(PlantParams(env_fn=env_fn, x_o=0.0, y_o=0.0))
    st_ = plant.step(0.0, 0.0, duration=1.0)
    assert st_.v == pytest.approx(10.0 / 70.0, rel=1e-9) and calls


def test_rejects_non_finite_command_and_bad_params():
    with pytest.raises(ValueError):
        RigidBodyPlant().step(math.nan, 0.0)
    with pytest.raises(ValueError):
        PlantParams(m=-1.0)
    with pytest.raises(ValueError):
        PlantParams(method="euler")
