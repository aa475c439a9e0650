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

Speed: filterpy's generic code costs about 330 us a cycle on the development machine
(scipy's Cholesky wrapper, per-point Python loops, ``np.outer``, copies of x, P and z).
For this 2-state, 2-measurement filter :class:`_ScalarUKF2` writes filterpy's equations
out in float arithmetic (closed-form 2x2 Cholesky and inverse, the identity process
model's predict ``P += Q``), with filterpy's weights; the five sigma points are written
out too, each sum still taken in filterpy's order (61k -> 37k instructions an update
under callgrind, issue 14). ``fast=False`` runs the stock filterpy objects;
``tests/test_ukf.py`` checks the two agree. filterpy is imported only for those:
``filterpy.kalman`` imports ``scipy.stats``, about 1 s of a daemon's start-up that the
written-out filter does not need.
"""

from __future__ import annotations

import copy
import math

import numpy as np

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


class _ScalarUKF2:
    """filterpy's UKF (Van der Merwe points) with its equations written out for n = 2
    in float arithmetic: no arrays, copies or dispatch per cycle (the per-cycle cost of
    the controller is mostly this filter). ``x`` (2), ``P`` (row-major 2x2) as floats.

    Per cycle (filterpy's order): ``P += Q``; sigma points of ``(x, P)``; ``z_k = G(chi_k)``;
    ``z_hat, S`` their weighted mean and covariance plus ``R``; ``P_xz`` the cross
    covariance; ``K = P_xz S^-1``; ``x += K (z - z_hat)``; ``P -= K S K^T``.
    """

    def __init__(self, alpha, beta, kappa, q, r, paper) -> None:
        n = 2
        lam = alpha**2 * (n + kappa) - n
        self.wm0 = lam / (n + lam)
        self.wc0 = self.wm0 + (1.0 - alpha**2 + beta)
        self.wi = 0.5 / (n + lam)
        self.gamma2 = n + lam
        self.q, self.r, self.paper = q, r, paper
        self.x0 = self.x1 = 0.0
        self.p = (0.0, 0.0, 0.0, 0.0)

    def step(self, z0, z1, u_tau, u_fx, u_fy, inertia) -> None:
        q, g = self.q, self.gamma2
        wm0, wc0, wi = self.wm0, self.wc0, self.wi
        p00, p01, p10, p11 = self.p
        p00 += q
        p11 += q
        r, c, t = _chol2(g * p00, g * p01, g * p11)
        x0, x1 = self.x0, self.x1
        # Sigma points chi_0..chi_4: x, then x plus and minus the columns of
        # sqrt((n + lambda) P), and their images z_k = G(chi_k), the accelerations of
        # the force u + chi_k (the model's function called directly: no wrapper a point)
        a1, b1 = x0 + r, x1 + c
        a2, b2 = x0, x1 + t
        a3, b3 = x0 - r, x1 - c
        a4, b4 = x0, x1 - t
        if self.paper:
            fd = forward_dynamics_paper_scalar
            h00, h01 = fd(u_tau + x0, u_fx + x1, u_fy, inertia)
            h10, h11 = fd(u_tau + a1, u_fx + b1, u_fy, inertia)
            h20, h21 = fd(u_tau + a2, u_fx + b2, u_fy, inertia)
            h30, h31 = fd(u_tau + a3, u_fx + b3, u_fy, inertia)
            h40, h41 = fd(u_tau + a4, u_fx + b4, u_fy, inertia)
        else:
            fd = forward_dynamics_scalar  # constrained: no lateral force
            h00, h01 = fd(u_tau + x0, u_fx + x1, inertia)
            h10, h11 = fd(u_tau + a1, u_fx + b1, inertia)
            h20, h21 = fd(u_tau + a2, u_fx + b2, inertia)
            h30, h31 = fd(u_tau + a3, u_fx + b3, inertia)
            h40, h41 = fd(u_tau + a4, u_fx + b4, inertia)
        # z_hat = sum W^m_k z_k, summed in point order as filterpy does
        m0 = wm0 * h00 + wi * h10 + wi * h20 + wi * h30 + wi * h40
        m1 = wm0 * h01 + wi * h11 + wi * h21 + wi * h31 + wi * h41
        # deviations z_k - z_hat (d) and chi_k - x (e)
        d00, d01 = h00 - m0, h01 - m1
        d10, d11 = h10 - m0, h11 - m1
        d20, d21 = h20 - m0, h21 - m1
        d30, d31 = h30 - m0, h31 - m1
        d40, d41 = h40 - m0, h41 - m1
        # chi_k - x: exactly zero for chi_0 and, in the first coordinate, for chi_2 and
        # chi_4 (x is finite: a non-finite estimate is reset); those terms add 0.0 and
        # are left out of P_xz below
        e10, e11 = a1 - x0, b1 - x1
        e21 = b2 - x1
        e30, e31 = a3 - x0, b3 - x1
        e41 = b4 - x1
        # S = sum W^c_k d_k d_k^T + R and P_xz = sum W^c_k (chi_k - x) d_k^T, each sum
        # started at 0.0 and taken in point order (filterpy's accumulation, bit for bit)
        s00 = (
            0.0
            + wc0 * d00 * d00
            + wi * d10 * d10
            + wi * d20 * d20
            + wi * d30 * d30
            + wi * d40 * d40
        )
        s01 = (
            0.0
            + wc0 * d00 * d01
            + wi * d10 * d11
            + wi * d20 * d21
            + wi * d30 * d31
            + wi * d40 * d41
        )
        s11 = (
            0.0
            + wc0 * d01 * d01
            + wi * d11 * d11
            + wi * d21 * d21
            + wi * d31 * d31
            + wi * d41 * d41
        )
        c00 = 0.0 + wi * e10 * d10 + wi * e30 * d30
        c01 = 0.0 + wi * e10 * d11 + wi * e30 * d31
        c10 = 0.0 + wi * e11 * d10 + wi * e21 * d20 + wi * e31 * d30 + wi * e41 * d40
        c11 = 0.0 + wi * e11 * d11 + wi * e21 * d21 + wi * e31 * d31 + wi * e41 * d41
        s00 += self.r
        s11 += self.r
        det = s00 * s11 - s01 * s01
        i00, i01, i11 = s11 / det, -s01 / det, s00 / det
        k00 = c00 * i00 + c01 * i01
        k01 = c00 * i01 + c01 * i11
        k10 = c10 * i00 + c11 * i01
        k11 = c10 * i01 + c11 * i11
        y0, y1 = z0 - m0, z1 - m1
        self.x0 = x0 + k00 * y0 + k01 * y1
        self.x1 = x1 + k10 * y0 + k11 * y1
        # P - K S K^T, as filterpy forms it
        a00 = s00 * k00 + s01 * k01
        a01 = s00 * k10 + s01 * k11
        a10 = s01 * k00 + s11 * k01
        a11 = s01 * k10 + s11 * k11
        self.p = (
            p00 - (k00 * a00 + k01 * a10),
            p01 - (k00 * a01 + k01 * a11),
            p10 - (k10 * a00 + k11 * a10),
            p11 - (k10 * a01 + k11 * a11),
        )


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
        self._scalar: _ScalarUKF2 | None = None
        self._ukf = None
        if fast:
            self._scalar = _ScalarUKF2(alpha, beta, kappa, pnc, mnc, model == "paper")
        else:
            from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

            points = MerweScaledSigmaPoints(n=2, alpha=alpha, beta=beta, kappa=kappa)
            self._ukf = UnscentedKalmanFilter(dim_x=2, dim_z=2, dt=dt, hx=hx, fx=_fx, points=points)
            self._ukf.Q = pnc * np.eye(2)
            self._ukf.R = mnc * np.eye(2)
        self._ut = None
        self.reset()

    def reset(self) -> None:
        """Back to ``w_0 = 0`` with ``P = P_init I``."""
        if self._scalar is not None:
            self._scalar.x0 = self._scalar.x1 = 0.0
            self._scalar.p = (self._p_init, 0.0, 0.0, self._p_init)
        else:
            self._ukf.x = np.zeros(2)
            self._ukf.P = self._p_init * np.eye(2)

    def copy(self) -> EnvironmentUKF:
        """An independent filter in the same state: stepping either leaves the other as it
        was (:meth:`controller.follower.PathFollower.rehearse`)."""
        twin = copy.copy(self)
        if self._scalar is not None:
            twin._scalar = copy.copy(self._scalar)  # floats and tuples: a shallow copy is whole
        else:
            twin._ukf = copy.deepcopy(self._ukf)
        return twin

    def set_estimate(self, tau_env: float, fx_env: float) -> None:
        """Put the estimate at ``(tau_env [Nm], f_x,env [N])``, covariance unchanged (the
        follower's rewind at the start of a slip)."""
        if self._scalar is not None:
            self._scalar.x0, self._scalar.x1 = float(tau_env), float(fx_env)
        else:
            self._ukf.x = np.array([tau_env, fx_env], dtype=float)

    @property
    def estimate(self) -> tuple[float, float]:
        """Current ``(tau_env [Nm], f_x,env [N])``."""
        if self._scalar is not None:
            return self._scalar.x0, self._scalar.x1
        x = self._ukf.x
        return float(x[0]), float(x[1])

    @property
    def covariance(self) -> np.ndarray:
        if self._scalar is not None:
            p = self._scalar.p
            return np.array(((p[0], p[1]), (p[2], p[3])))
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
        sc = self._scalar
        if sc is not None:
            try:
                sc.step(float(z_alpha_ddot), float(z_a), u_tau, u_fx, u_fy, inertia)
            except (np.linalg.LinAlgError, ZeroDivisionError):
                self.reset()
            isfinite, (p0, p1, p2, p3) = math.isfinite, sc.p
            if not (
                isfinite(sc.x0)
                and isfinite(sc.x1)
                and isfinite(p0)
                and isfinite(p1)
                and isfinite(p2)
                and isfinite(p3)
            ):
                # A non-finite measurement must not poison every later cycle.
                self.reset()
            return sc.x0, sc.x1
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
