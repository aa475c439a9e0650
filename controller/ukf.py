"""Environmental-force estimation for the next control cycle (III.H, eq. 32).

State ``w = [tau_B,env, f_Bx,env]`` [Nm, N], a random walk (``fx`` is the identity,
``Q = PNC I``). Measurement ``z = [alpha_ddot_B, a_B]`` [rad/s^2, m/s^2], the robot's
measured accelerations, with ``R = MNC I``; ``P_0 = P_init I``; sigma points of Van der
Merwe with Table I's ``alpha, beta, kappa``. The UKF also absorbs the effect of a wrong
inertia estimate into ``w``, which is the point of the paper.

Measurement models ``G``:

``"constrained"`` (default)
    The constrained forward dynamics (DESIGN.md): ``[alpha_ddot, a]`` from the 2x2 solve
    with ``[tau, f_x] = f_cl + w - b``.
``"paper"``
    The paper's literal ``[Phi_B (f_cl + f_env - b)]_top2`` of a free body (ablation).

The model input ``u = f_cl - b`` is passed per call through filterpy's ``update(**hx_args)``
so no closure is rebuilt each cycle.

Speed: filterpy's generic code costs about 330 us a cycle on the development machine,
mostly scipy's Cholesky wrapper, per-point Python loops and ``np.outer``. For this
2-state, 2-measurement filter the subclasses below replace exactly those pieces with
closed-form 2x2 algebra (Cholesky, inverse, weighted sums) and write the predict step of
the identity process model in closed form (``P += Q``); the update, the weights and the
filter equations remain filterpy's. ``tests/test_ukf.py`` checks the result
against the stock filterpy objects.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from controller.spatial import Inertia, forward_dynamics_paper_scalar, forward_dynamics_scalar

__all__ = ["EnvironmentUKF"]


def _chol2(a: float, b: float, c: float) -> tuple[float, float, float]:
    """Upper Cholesky factor ``[[r, q], [0, t]]`` of the SPD matrix ``[[a, b], [b, c]]``."""
    if not a > 0.0:
        raise np.linalg.LinAlgError("covariance is not positive definite")
    r = math.sqrt(a)
    q = b / r
    t2 = c - q * q
    if not t2 > 0.0:
        raise np.linalg.LinAlgError("covariance is not positive definite")
    return r, q, math.sqrt(t2)


def _sqrt2(P: np.ndarray) -> np.ndarray:
    """Upper Cholesky factor ``U`` (``U.T @ U = P``) of a 2x2 SPD matrix, as scipy returns."""
    r, q, t = _chol2(float(P[0, 0]), float(P[0, 1]), float(P[1, 1]))
    return np.array(((r, q), (0.0, t)))


def _inv2(S: np.ndarray) -> np.ndarray:
    a, b, c, d = float(S[0, 0]), float(S[0, 1]), float(S[1, 0]), float(S[1, 1])
    det = a * d - b * c
    return np.array(((d / det, -b / det), (-c / det, a / det)))


def _unscented_transform(sigmas, Wm, Wc, noise_cov=None, mean_fn=None, residual_fn=None):
    """filterpy's ``unscented_transform`` for five 2-D sigma points, in scalar arithmetic."""
    pts = sigmas.tolist()
    wm = Wm.tolist()
    wc = Wc.tolist()
    m0 = m1 = 0.0
    for w, (p0, p1) in zip(wm, pts, strict=True):
        m0 += w * p0
        m1 += w * p1
    c00 = c01 = c11 = 0.0
    for w, (p0, p1) in zip(wc, pts, strict=True):
        d0 = p0 - m0
        d1 = p1 - m1
        c00 += w * d0 * d0
        c01 += w * d0 * d1
        c11 += w * d1 * d1
    if noise_cov is not None:
        c00 += noise_cov[0, 0]
        c01 += noise_cov[0, 1]
        c11 += noise_cov[1, 1]
    return np.array((m0, m1)), np.array(((c00, c01), (c01, c11)))


class _MerwePoints2(MerweScaledSigmaPoints):
    """Van der Merwe's scaled sigma points (filterpy weights), in scalar arithmetic for n = 2."""

    def __init__(self, alpha: float, beta: float, kappa: float) -> None:
        super().__init__(n=2, alpha=alpha, beta=beta, kappa=kappa, sqrt_method=_sqrt2)
        self._gamma2 = alpha**2 * (2 + kappa)  # lambda + n

    def sigma_points(self, x, P):
        g = self._gamma2
        r, q, t = _chol2(g * float(P[0, 0]), g * float(P[0, 1]), g * float(P[1, 1]))
        x0, x1 = float(x[0]), float(x[1])
        return np.array(((x0, x1), (x0 + r, x1 + q), (x0, x1 + t), (x0 - r, x1 - q), (x0, x1 - t)))


class _UKF2(UnscentedKalmanFilter):
    """filterpy's UKF with a vectorised cross covariance (plain residuals) and the
    closed form of its predict step for the identity (random-walk) process model."""

    def predict(self, dt=None, UT=None, fx=None, **fx_args):
        if fx is not None and fx is not _fx:
            return super().predict(dt, UT, fx, **fx_args)
        # The unscented transform of the sigma points of (x, P) through the identity is
        # (x, P) exactly; filterpy then adds Q and redraws the sigma points.
        self.P = self.P + self.Q
        self.sigmas_f = self.points_fn.sigma_points(self.x, self.P)
        self.x_prior = self.x.copy()
        self.P_prior = self.P.copy()

    def cross_variance(self, x, z, sigmas_f, sigmas_h):
        return ((sigmas_f - x).T * self.Wc) @ (sigmas_h - z)


def _fx(x: np.ndarray, dt: float) -> np.ndarray:
    return x


def _hx_constrained(
    w: np.ndarray, u_tau: float, u_fx: float, u_fy: float, inertia: Inertia
) -> tuple[float, float]:
    # A tuple: filterpy stacks the five sigma-point results with np.atleast_2d anyway.
    return forward_dynamics_scalar(u_tau + w[0], u_fx + w[1], inertia)


def _hx_paper(
    w: np.ndarray, u_tau: float, u_fx: float, u_fy: float, inertia: Inertia
) -> tuple[float, float]:
    return forward_dynamics_paper_scalar(u_tau + w[0], u_fx + w[1], u_fy, inertia)


class EnvironmentUKF:
    """filterpy UKF over ``[tau_env, f_x,env]`` (III.H).

    ``fast=False`` uses the stock filterpy objects (reference for the tests).

    ``step(z_alpha_ddot, z_a, u_tau, u_fx, u_fy, inertia)``: ``u`` is the bias-free model
    input ``f_cl - b`` [Nm, N, N] that was acting while ``z`` was measured.
    """

    def __init__(
        self,
        p_init: float = 50.0,
        pnc: float = 100.0,
        mnc: float = 0.5,
        alpha: float = 0.1,
        beta: float = 2.0,
        kappa: float = 0.0,
        dt: float = 0.01,
        model: str = "constrained",
        fast: bool = True,
    ) -> None:
        if model not in ("constrained", "paper"):
            raise ValueError(f"unknown UKF model {model!r}; expected 'constrained' or 'paper'")
        self._p_init = p_init
        hx = _hx_constrained if model == "constrained" else _hx_paper
        if fast:
            points = _MerwePoints2(alpha=alpha, beta=beta, kappa=kappa)
            self._ukf = _UKF2(dim_x=2, dim_z=2, dt=dt, hx=hx, fx=_fx, points=points)
            self._ukf.inv = _inv2
            self._ut = _unscented_transform
        else:
            points = MerweScaledSigmaPoints(n=2, alpha=alpha, beta=beta, kappa=kappa)
            self._ukf = UnscentedKalmanFilter(dim_x=2, dim_z=2, dt=dt, hx=hx, fx=_fx, points=points)
            self._ut = None
        self._ukf.Q = pnc * np.eye(2)
        self._ukf.R = mnc * np.eye(2)
        self.reset()

    def reset(self) -> None:
        """Back to ``w_0 = 0`` with ``P = P_init I``."""
        self._ukf.x = np.zeros(2)
        self._ukf.P = self._p_init * np.eye(2)

    @property
    def estimate(self) -> tuple[float, float]:
        """Current ``(tau_env [Nm], f_x,env [N])``."""
        x = self._ukf.x
        return float(x[0]), float(x[1])

    @property
    def covariance(self) -> np.ndarray:
        return self._ukf.P.copy()

    def step(
        self,
        z_alpha_ddot: float,
        z_a: float,
        u_tau: float,
        u_fx: float,
        u_fy: float,
        inertia: Inertia,
    ) -> tuple[float, float]:
        """Predict (random walk) and update with one measurement; returns the estimate."""
        ukf = self._ukf
        try:
            ukf.predict(UT=self._ut)
            ukf.update(
                (z_alpha_ddot, z_a),  # a tuple: filterpy deep-copies z
                UT=self._ut,
                u_tau=u_tau,
                u_fx=u_fx,
                u_fy=u_fy,
                inertia=inertia,
            )
        except np.linalg.LinAlgError:
            self.reset()
        x = ukf.x
        if not (math.isfinite(x[0]) and math.isfinite(x[1]) and np.isfinite(ukf.P).all()):
            # A non-finite measurement must not poison every later cycle.
            self.reset()
        return self.estimate
