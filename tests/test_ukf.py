"""III.H: the environmental-force UKF."""

import math

import numpy as np
import pytest

from controller.spatial import TABLE_I_INERTIA, Inertia, bias_force, forward_dynamics
from controller.ukf import EnvironmentUKF
from sim.rigid_body import PlantParams, accelerations

TRUE = PlantParams()


def measured(v, w, f1, f2, env):
    """Accelerations of the true robot (the independent plant model) with env (tau, fx)."""
    add, a, _ = accelerations(TRUE, v, w, f1, f2, env[0], env[1])
    return add, a


def model_input(v, w, f1, f2, inertia):
    b = bias_force(v, w, inertia)
    return -0.3 * f1 + 0.3 * f2 - b[0], f1 + f2 - b[1], -b[2]


def run(ukf, inertia, env, n=300, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    for k in range(n):
        v, w = 1.0 + 0.5 * math.cos(0.01 * k), 0.4 * math.sin(0.02 * k)
        f1, f2 = 50.0 + 20.0 * math.sin(0.05 * k), 40.0 - 30.0 * math.cos(0.03 * k)
        z = np.array(measured(v, w, f1, f2, env)) + noise * rng.normal(size=2)
        est = ukf.step(z[0], z[1], *model_input(v, w, f1, f2, inertia), inertia)
    return est, (v, w, f1, f2)


@pytest.mark.parametrize("model", ["constrained", "paper"])
def test_fast_filter_equals_stock_filterpy(model):
    fast = EnvironmentUKF(model=model)
    stock = EnvironmentUKF(model=model, fast=False)
    rng = np.random.default_rng(3)
    inertia = Inertia(40.0, 10.0, 0.2, -0.1)
    for _ in range(50):
        z = rng.normal(size=2)
        u = rng.normal(scale=50.0, size=3)
        a = fast.step(z[0], z[1], *u, inertia)
        b = stock.step(z[0], z[1], *u, inertia)
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-7)
        np.testing.assert_allclose(fast.covariance, stock.covariance, rtol=1e-7, atol=1e-9)


def test_set_estimate_moves_the_mean_of_both_filters_alike():
    fast = EnvironmentUKF()
    stock = EnvironmentUKF(fast=False)
    rng = np.random.default_rng(4)
    for k in range(30):
        if k == 10:
            for f in (fast, stock):
                f.set_estimate(12.5, -30.0)
                assert f.estimate == (12.5, -30.0)
        z = rng.normal(size=2)
        u = rng.normal(scale=50.0, size=3)
        a = fast.step(z[0], z[1], *u, TABLE_I_INERTIA)
        b = stock.step(z[0], z[1], *u, TABLE_I_INERTIA)
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-7)


def test_converges_to_constant_environment_with_true_inertia():
    ukf = EnvironmentUKF()
    env = (12.0, -35.0)
    inertia = Inertia(TRUE.m, TRUE.I_o, TRUE.x_o, TRUE.y_o)
    est, _ = run(ukf, inertia, env)
    np.testing.assert_allclose(est, env, atol=1e-6)


def test_noisy_measurements_average_out():
    ukf = EnvironmentUKF()
    env = (12.0, -35.0)
    inertia = TABLE_I_INERTIA
    ests = []
    rng = np.random.default_rng(7)
    for _ in range(2000):
        v, w = 1.0, 0.3
        f1, f2 = 50.0, 60.0
        z = np.array(measured(v, w, f1, f2, env)) + 0.05 * rng.normal(size=2)
        ests.append(ukf.step(z[0], z[1], *model_input(v, w, f1, f2, inertia), inertia))
    mean = np.mean(ests[500:], axis=0)
    # 0.05 rad/s^2 and m/s^2 noise through a gain near 1: a few N, zero mean.
    np.testing.assert_allclose(mean, env, atol=1.0)


def test_wrong_inertia_is_absorbed_into_the_estimate():
    """With a corrupted inertia the estimate is not the true force, but the model with
    the estimate reproduces the measured accelerations: what the controller needs."""
    wrong = Inertia(17.5, 5.25, -0.51, 0.30)
    env = (5.0, -20.0)
    v, w, f1, f2 = 1.2, 0.3, 60.0, 80.0
    ukf = EnvironmentUKF()
    z = measured(v, w, f1, f2, env)
    for _ in range(300):
        est = ukf.step(z[0], z[1], *model_input(v, w, f1, f2, wrong), wrong)
    tau, fx = -0.3 * f1 + 0.3 * f2 + est[0], f1 + f2 + est[1]
    np.testing.assert_allclose(forward_dynamics(wrong, tau, fx, v, w), z, atol=1e-9)
    assert abs(est[1] - env[1]) > 5.0  # it is not the true environmental force


def test_paper_model_is_biased_on_the_constrained_robot():
    env = (12.0, -35.0)
    inertia = Inertia(TRUE.m, TRUE.I_o, TRUE.x_o, TRUE.y_o)
    est, _ = run(EnvironmentUKF(model="paper"), inertia, env)
    assert abs(est[0] - env[0]) > 0.5 or abs(est[1] - env[1]) > 0.5


def test_non_finite_measurement_resets_instead_of_poisoning():
    ukf = EnvironmentUKF()
    ukf.step(0.1, 0.1, 1.0, 1.0, 0.0, TABLE_I_INERTIA)
    ukf.step(math.nan, 0.1, 1.0, 1.0, 0.0, TABLE_I_INERTIA)
    assert ukf.estimate == (0.0, 0.0)
    np.testing.assert_allclose(ukf.covariance, 50.0 * np.eye(2))
    est = ukf.step(0.1, 0.1, 1.0, 1.0, 0.0, TABLE_I_INERTIA)
    assert all(math.isfinite(e) for e in est)


def test_unknown_model():
    with pytest.raises(ValueError):
        EnvironmentUKF(model="linear")
