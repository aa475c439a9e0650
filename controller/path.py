"""The target's path: a piecewise cubic Bézier spline and its arc-length tables (III.A).

Offline (III.A.1) the spline B(u) = [x_T(u), y_T(u)] is sampled at ``samples_per_metre``
(30 in the paper) points per metre of arc length, at least ``min_samples_per_segment``
intervals per segment. The arc length s(u) is the Legendre–Gauss quadrature of |B'(u)|
(composite, refined until it no longer changes), and the sample values of u are found by
Newton's method on s(u) so that the rows are evenly spaced in s within each segment.

At run time (III.A.2) :meth:`BezierPath.at` interpolates the table linearly in s, the
paper's assumption, and turns the u-derivatives into s-derivatives with eq. (8):

    du/ds    = |B'|^-1,                 d²u/ds² = -(B'·B'') / |B'|^4,
    x_T'     = x_u du/ds,               x_T''   = x_uu (du/ds)² + x_u d²u/ds²   (same for y),
    c_T      = α_T' = (x_u y_uu - y_u x_uu) / |B'|^3,
    c_T'     = α_T'' = (dc/du) du/ds,   dc/du from B''' (constant on a cubic).

The paper's printed (8) omits d²u/ds²; it is derived here from du/ds = |B'|^-1.

Parameter. The paper writes u ∈ [0, 1] for one curve; here u is the *global* parameter
u ∈ [0, n] of an n-segment spline, segment i covering [i, i+1] with local t = u - i.
Derivatives with respect to u equal those with respect to t.

Table columns (:attr:`BezierPath.table`, ``TABLE_COLUMNS``): s [m], u [-], x, y [m],
dx/du, dy/du [m], d²x/du², d²y/du² [m], c [1/m], dc/du [1/m]. Each segment contributes its
own rows, both end rows included, so the s of a joint appears twice (once for each side;
c and |B'| may differ there). s is strictly increasing within a segment.

Accuracy of at(). Linear interpolation between rows h <= 1/30 m apart errs by at most
h²/8 · max|f''(s)| for a tabulated f; for the position that is the sagitta c_max h²/8.
On the default figure eight (h = 0.0332 m, |c| <= 0.96 1/m) the measured worst errors
against the exact curve are 1.3e-4 m in position, 3.6e-5 rad in α_T, 2.7e-4 1/m in c_T
and 5.8e-4 1/m² in c_T' (tests/test_path.py). Table rows themselves are exact. The
unit tangent (dx, dy) has norm 1 to rounding. :meth:`BezierPath.nearest` works on the
exact curve, not the interpolated one.

Cost (bench/path_at.py, shared 2-core machine): at() median 4.9 µs, p99 7 µs;
nearest() median 50-60 µs.

Input (:class:`BezierPath`): control points (n, 4, 2) [m]; path files are read by
:mod:`diffbot_hw.pathfile` (this package reads no files). Rejected
(:class:`PathGeometryError`, the offending segment index in ``.segment``): wrong shapes,
empty input, non-finite numbers, coordinates beyond ``MAX_COORDINATE`` (1e6 m),
zero-length segments, segments whose derivative B'(u) vanishes (a cusp; includes a handle
coinciding with its end point), gaps between consecutive segments (and, when closed, last
to first), tangent reversals at a joint and, unless ``max_kink`` is raised, corners at a
joint.
"""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "MAX_COORDINATE",
    "TABLE_COLUMNS",
    "BezierPath",
    "PathGeometryError",
    "PathPoint",
    "figure_eight",
]

TABLE_COLUMNS = ("s", "u", "x", "y", "dx_du", "dy_du", "d2x_du2", "d2y_du2", "c", "dc_du")

# Legendre–Gauss nodes for one quadrature panel; panels are doubled until the segment
# length changes by less than _QUAD_RTOL.
_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(16)
_QUAD_RTOL = 1e-13
_QUAD_MAX_PANELS = 4096
# |B'| below this fraction of the control-polygon length counts as vanishing (a cusp).
_CUSP_RTOL = 1e-6
# A segment shorter than this [m] is treated as having zero length.
_MIN_SEGMENT_LENGTH = 1e-9
# Control points farther out than this [m] are rejected: a robot's path is not 1000 km
# long, and coordinates near 1e308 overflow the arc-length and cusp arithmetic.
MAX_COORDINATE = 1e6


class PathGeometryError(ValueError):
    """Control points that do not make a followable path: ``segment i: problem``.

    ``segment`` names the offending segment (None when the problem is not a segment's),
    ``detail`` the problem alone (:mod:`diffbot_hw.pathfile` adds the file to it).
    """

    def __init__(self, message: str, segment: int | None = None) -> None:
        where = "" if segment is None else f"segment {segment}: "
        super().__init__(where + " ".join(str(message).split()))
        self.segment = segment
        self.detail = message


class PathPoint(NamedTuple):
    """The target {T} on the path at arc length s (III.A.2, eq. 8).

    s [m]; x, y [m]; alpha = α_T [rad] in (-π, π]; c = c_T = α_T' [1/m];
    dc = c_T' = α_T'' [1/m²]; dx, dy = x_T', y_T' (unit tangent);
    ddx, ddy = x_T'', y_T'' [1/m].

    A named tuple, immutable as a frozen dataclass is, because :meth:`BezierPath.at`
    builds one every control cycle: one tuple allocation (about 4k instructions) where
    the frozen dataclass's ``object.__setattr__`` per field cost 16k (issue 14).
    """

    s: float
    x: float
    y: float
    alpha: float
    c: float
    dc: float
    dx: float
    dy: float
    ddx: float
    ddy: float


def _bezier_power(segments: NDArray[np.float64]) -> NDArray[np.float64]:
    """Power-basis coefficients (n, 4, 2): B(t) = a0 + a1 t + a2 t² + a3 t³."""
    p0, p1, p2, p3 = (segments[:, k, :] for k in range(4))
    return np.stack(
        [p0, 3.0 * (p1 - p0), 3.0 * (p0 - 2.0 * p1 + p2), p3 - p0 + 3.0 * (p1 - p2)], axis=1
    )


def _eval(coef: NDArray[np.float64], t: NDArray[np.float64]) -> tuple[NDArray, ...]:
    """B, B', B'', B''' of one segment's power coefficients (4, 2) at local t (m,)."""
    a0, a1, a2, a3 = coef
    t = t[:, None]
    b = a0 + t * (a1 + t * (a2 + t * a3))
    d1 = a1 + t * (2.0 * a2 + t * (3.0 * a3))
    d2 = 2.0 * a2 + t * (6.0 * a3)
    d3 = np.broadcast_to(6.0 * a3, b.shape)
    return b, d1, d2, d3


def _speed(coef: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.float64]:
    """|B'(t)| of one segment (the quadrature integrand, so kept lean)."""
    (_, _), (bx, by), (cx, cy), (dx, dy) = coef.tolist()
    return np.hypot(bx + t * (2.0 * cx + 3.0 * dx * t), by + t * (2.0 * cy + 3.0 * dy * t))


class _ArcLength:
    """s(t) of one segment by composite Legendre–Gauss quadrature of |B'(t)|."""

    def __init__(self, coef: NDArray[np.float64]) -> None:
        self.coef = coef
        panels = 8
        total = self._panel_lengths(panels).sum()
        while panels < _QUAD_MAX_PANELS:
            finer = self._panel_lengths(2 * panels)
            converged = abs(finer.sum() - total) <= _QUAD_RTOL * finer.sum()
            panels, total = 2 * panels, finer.sum()
            if converged:
                break
        self.panels = panels
        self.cum = np.concatenate([[0.0], np.cumsum(self._panel_lengths(panels))])
        self.length = float(self.cum[-1])

    def _panel_lengths(self, panels: int) -> NDArray[np.float64]:
        edges = np.linspace(0.0, 1.0, panels + 1)
        return self._integral(edges[:-1], edges[1:])

    def _integral(self, lo: NDArray[np.float64], hi: NDArray[np.float64]) -> NDArray[np.float64]:
        half = 0.5 * (hi - lo)
        t = (lo + half)[:, None] + half[:, None] * _GL_NODES[None, :]
        speed = _speed(self.coef, t.ravel()).reshape(t.shape)
        return half * (speed @ _GL_WEIGHTS)

    def __call__(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        k = np.clip(np.floor(t * self.panels).astype(int), 0, self.panels - 1)
        return self.cum[k] + self._integral(k / self.panels, t)

    def inverse(self, s: NDArray[np.float64]) -> NDArray[np.float64]:
        """t with s(t) = s: Newton's method kept inside each target's quadrature panel."""
        k = np.clip(np.searchsorted(self.cum, s, side="right") - 1, 0, self.panels - 1)
        lo, hi = k / self.panels, (k + 1) / self.panels
        t = lo + (hi - lo) * (s - self.cum[k]) / (self.cum[k + 1] - self.cum[k])
        for _ in range(100):
            err = self(t) - s
            if np.max(np.abs(err)) <= 1e-14 * max(self.length, 1.0):
                break
            lo = np.where(err <= 0.0, t, lo)
            hi = np.where(err >= 0.0, t, hi)
            new = t - err / _speed(self.coef, t)
            # A step leaving the bracket falls back to bisection, so this always converges.
            t = np.where((new > lo) & (new < hi), new, 0.5 * (lo + hi))
        return t


def _curvature(d1: NDArray, d2: NDArray, d3: NDArray) -> tuple[NDArray, NDArray]:
    """c = (x'y'' - y'x'')/|B'|³ and dc/du (uses B''', eq. 8 notes in DESIGN.md)."""
    q = d1[:, 0] ** 2 + d1[:, 1] ** 2
    cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    dcross = d1[:, 0] * d3[:, 1] - d1[:, 1] * d3[:, 0]
    dot = d1[:, 0] * d2[:, 0] + d1[:, 1] * d2[:, 1]
    c = cross / q**1.5
    dc = dcross / q**1.5 - 3.0 * cross * dot / q**2.5
    return c, dc


def _as_segments(segments: Any) -> NDArray[np.float64]:
    """Control points as a float array (n, 4, 2); a bad one names its segment."""
    if isinstance(segments, str | bytes):
        raise PathGeometryError("segments must be numbers (n, 4, 2), not a string")
    try:
        out = np.array(segments, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise PathGeometryError(f"segments must be numbers of shape (n, 4, 2): {exc}") from None
    if out.ndim != 3 or out.shape[1:] != (4, 2):
        if out.size == 0:
            raise PathGeometryError("a path needs at least one segment")
        raise PathGeometryError(f"segments must have shape (n, 4, 2), got {out.shape}")
    bad = ~(np.abs(out) <= MAX_COORDINATE)  # also catches NaN
    if bad.any():
        i, k, _ = (int(v) for v in np.argwhere(bad)[0])
        pt = out[i, k].tolist()
        what = "is non-finite" if not np.isfinite(out[i, k]).all() else "lies beyond"
        raise PathGeometryError(
            f"control point {k} = {pt} {what} (limit +-{MAX_COORDINATE:g} m)", i
        )
    return out


def _check_segment(i: int, seg: NDArray[np.float64], coef: NDArray[np.float64]) -> None:
    polygon = float(np.sum(np.hypot(*np.diff(seg, axis=0).T)))
    if polygon <= _MIN_SEGMENT_LENGTH:
        raise PathGeometryError("zero length (all four control points coincide)", i)
    # |B'(t)|² is a quartic; its minimum on [0, 1] is at an end or a real root of its
    # derivative, so this finds a cusp exactly rather than by sampling.
    a, b, c = coef[1], 2.0 * coef[2], 3.0 * coef[3]  # B'(t) = a + b t + c t²
    deriv = [4.0 * c @ c, 6.0 * b @ c, 2.0 * (b @ b + 2.0 * a @ c), 2.0 * a @ b]
    cands = [0.0, 1.0]
    if any(abs(v) > 0.0 for v in deriv):
        for r in np.roots(np.trim_zeros(np.array(deriv), "f")):
            if abs(r.imag) < 1e-9 and 0.0 <= r.real <= 1.0:
                cands.append(float(r.real))
    t = np.array(cands)
    speed = _speed(coef, t)
    k = int(np.argmin(speed))
    if speed[k] <= _CUSP_RTOL * polygon:
        where = (
            "control point 1 equals control point 0"
            if t[k] == 0.0
            else ("control point 2 equals control point 3" if t[k] == 1.0 else "a cusp")
        )
        raise PathGeometryError(f"B'(u) vanishes at local u = {t[k]:.6g} ({where})", i)


def _check_joint(
    prev: int, nxt: int, segments: NDArray[np.float64], joint_tol: float, max_kink: float
) -> None:
    end, start = segments[prev, 3], segments[nxt, 0]
    gap = float(np.hypot(*(start - end)))
    label = f"(joint with segment {prev}{', closing the path' if nxt < prev else ''})"
    if gap > joint_tol:
        raise PathGeometryError(
            f"starts at {start.tolist()} but segment {prev} ends at {end.tolist()}, "
            f"gap {gap:.3g} m > joint_tol {joint_tol:g} m {label}",
            nxt,
        )
    t_in = segments[prev, 3] - segments[prev, 2]
    t_out = segments[nxt, 1] - segments[nxt, 0]
    turn = math.atan2(float(t_in[0] * t_out[1] - t_in[1] * t_out[0]), float(t_in @ t_out))
    if abs(turn) >= math.pi / 2:
        raise PathGeometryError(
            f"tangent reversal (cusp) of {math.degrees(turn):.1f} deg {label}", nxt
        )
    if abs(turn) > max_kink:
        raise PathGeometryError(
            f"corner of {math.degrees(turn):.3g} deg > max_kink "
            f"{math.degrees(max_kink):.3g} deg {label}",
            nxt,
        )


class BezierPath:
    """A closed or open piecewise cubic Bézier path with arc-length tables (III.A).

    ``segments``: control points (n, 4, 2) [m]. ``closed``: the last segment ends where
    the first starts and s wraps modulo :attr:`length`; otherwise s is clamped to
    [0, length]. ``joint_tol`` [m]: largest accepted gap at a joint. ``max_kink`` [rad]:
    largest accepted tangent-direction change at a joint (a reversal, ≥ π/2, is always
    rejected).
    """

    def __init__(
        self,
        segments: ArrayLike,
        closed: bool,
        *,
        samples_per_metre: float = 30.0,
        min_samples_per_segment: int = 4,
        joint_tol: float = 1e-6,
        max_kink: float = math.radians(1.0),
    ) -> None:
        if not isinstance(closed, bool | np.bool_):
            raise PathGeometryError(f"closed must be true or false, not {type(closed).__name__}")
        if not (math.isfinite(samples_per_metre) and samples_per_metre > 0):
            raise PathGeometryError(f"samples_per_metre must be > 0, got {samples_per_metre!r}")
        if min_samples_per_segment < 1:
            raise PathGeometryError("min_samples_per_segment must be >= 1")
        if not (max_kink >= 0.0 and joint_tol >= 0.0):
            raise PathGeometryError("max_kink and joint_tol must be >= 0")
        seg = _as_segments(segments)
        coefs = _bezier_power(seg)
        for i in range(len(seg)):
            _check_segment(i, seg[i], coefs[i])
        n = len(seg)
        for i in range(n - 1):
            _check_joint(i, i + 1, seg, joint_tol, max_kink)
        if closed:
            _check_joint(n - 1, 0, seg, joint_tol, max_kink)

        self._segments = seg
        self._segments.flags.writeable = False
        self._closed = bool(closed)
        self._coef = coefs
        self._samples_per_metre = float(samples_per_metre)

        rows, seg_start = [], 0.0
        for i in range(n):
            arc = _ArcLength(coefs[i])
            if arc.length <= _MIN_SEGMENT_LENGTH:
                raise PathGeometryError(f"zero arc length ({arc.length:.3g} m)", i)
            m = max(min_samples_per_segment, math.ceil(arc.length * samples_per_metre))
            s_local = arc.length * np.arange(m + 1) / m
            s_local[-1] = arc.length  # so the joint rows of both segments share one s
            t = arc.inverse(s_local)
            t[0], t[-1] = 0.0, 1.0
            b, d1, d2, d3 = _eval(coefs[i], t)
            c, dc = _curvature(d1, d2, d3)
            rows.append(np.column_stack([seg_start + s_local, i + t, b, d1, d2, c, dc]))
            seg_start += arc.length
        self._length = seg_start
        self._table = np.concatenate(rows)
        self._table.flags.writeable = False

        # Hot-path form of the table: per interval (s0, 1/h, value0, delta, ...) as plain
        # Python floats, so at() is a bisect plus scalar arithmetic.
        self._knots: list[float] = []
        self._iv: list[tuple[float, ...]] = []
        for r in rows:
            for a, b_ in zip(r[:-1], r[1:], strict=True):
                vals = []
                for col in range(2, 10):
                    vals += [float(a[col]), float(b_[col] - a[col])]
                self._knots.append(float(a[0]))
                self._iv.append((float(a[0]), 1.0 / float(b_[0] - a[0]), *vals))

        # nearest(): the distinct knots (a joint once) and, per knot interval, |B'| at
        # both ends as seen from the interval's own segment (for Hermite s(u)).
        speeds = [np.hypot(r[:, 4], r[:, 5]) for r in rows]
        k = np.concatenate([rows[0]] + [r[1:] for r in rows[1:]])
        self._ks, self._ku, self._kx, self._ky = (np.ascontiguousarray(k[:, j]) for j in range(4))
        self._max_spacing = float(np.max(np.diff(self._ks)))
        self._ks_l: list[float] = self._ks.tolist()
        self._ku_l: list[float] = self._ku.tolist()
        self._kx_l: list[float] = self._kx.tolist()
        self._ky_l: list[float] = self._ky.tolist()
        self._kv0: list[float] = np.concatenate([v[:-1] for v in speeds]).tolist()
        self._kv1: list[float] = np.concatenate([v[1:] for v in speeds]).tolist()
        self._pcoef = [tuple(map(float, c.ravel())) for c in coefs]

    # ------------------------------------------------------------------ properties
    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def length(self) -> float:
        """Total arc length [m]."""
        return self._length

    @property
    def n_segments(self) -> int:
        return len(self._segments)

    @property
    def segments(self) -> NDArray[np.float64]:
        """Control points (n, 4, 2), read-only."""
        return self._segments

    @property
    def samples_per_metre(self) -> float:
        return self._samples_per_metre

    @property
    def table(self) -> NDArray[np.float64]:
        """The offline table (rows, 10), columns ``TABLE_COLUMNS``, read-only."""
        return self._table

    # ------------------------------------------------------------------ run time
    def wrap(self, s: float) -> float:
        """s modulo length (closed) or clamped to [0, length] (open)."""
        s = float(s)
        if self._closed:
            s %= self._length
            return 0.0 if s >= self._length else s
        return min(max(s, 0.0), self._length)

    def at(self, s: float) -> PathPoint:
        """{T} at arc length s [m]: linear interpolation of the table in s, then eq. (8).

        s wraps modulo :attr:`length` on a closed path and is clamped to [0, length] on
        an open one; the returned ``PathPoint.s`` is the wrapped/clamped value. At a joint
        the later segment's row applies. Non-finite s raises ValueError.
        """
        s = float(s)
        if s - s != 0.0:
            raise ValueError(f"s must be finite, got {s}")
        length = self._length
        if self._closed:
            s %= length
            if s >= length:  # -tiny % L rounds to L
                s = 0.0
        elif s < 0.0:
            s = 0.0
        elif s > length:
            s = length
        s0, ih, x, ex, y, ey, bx, ebx, by, eby, bxx, ebxx, byy, ebyy, c, ec, dcu, edcu = self._iv[
            bisect_right(self._knots, s) - 1
        ]
        w = (s - s0) * ih
        x += w * ex
        y += w * ey
        bx += w * ebx
        by += w * eby
        bxx += w * ebxx
        byy += w * ebyy
        inv = 1.0 / math.sqrt(bx * bx + by * by)  # du/ds
        inv2 = inv * inv
        d2u = -(bx * bxx + by * byy) * inv2 * inv2
        alpha = math.atan2(by, bx)
        if alpha <= -math.pi:
            alpha = math.pi
        return PathPoint(
            s,
            x,
            y,
            alpha,
            c + w * ec,
            (dcu + w * edcu) * inv,
            bx * inv,
            by * inv,
            bxx * inv2 + bx * d2u,
            byy * inv2 + by * d2u,
        )

    def nearest(
        self, x: float, y: float, s_hint: float | None = None, window: float | None = None
    ) -> tuple[float, float]:
        """Arc length s [m] of the exact path point nearest to (x, y), and its distance [m].

        Without ``window`` the whole path is searched (exact ties broken towards
        ``s_hint`` if given). With ``window`` [m] only s ∈ [s_hint - window,
        s_hint + window] is searched (wrapping on closed paths, clamped on open ones),
        e.g. to stay on one branch at a figure-eight crossing. Table rows give the
        candidates; each is refined on the exact Bézier by Newton steps on
        g(u) = (B(u) - p)·B'(u) = 0 kept inside a bracket, and s(u) is the cubic Hermite
        interpolant of the table with ds/du = |B'| (error far below 1 µm at 30 rows/m).
        """
        px, py = float(x), float(y)
        if not (math.isfinite(px) and math.isfinite(py)):
            raise ValueError(f"point must be finite, got ({x}, {y})")
        length = self._length
        if s_hint is not None:
            s_hint = float(s_hint)
            if not math.isfinite(s_hint):
                raise ValueError(f"s_hint must be finite, got {s_hint}")
            s_hint = self.wrap(s_hint)
        if window is not None:
            if s_hint is None:
                raise ValueError("window needs s_hint")
            window = float(window)
            if not window >= 0.0:
                raise ValueError(f"window must be >= 0, got {window}")

        if window is None or (self._closed and 2.0 * window >= length):
            brackets = self._global_brackets(px, py)
        elif self._closed:
            brackets = self._window_brackets(px, py, s_hint - window, s_hint + window)
        else:
            lo_s, hi_s = max(0.0, s_hint - window), min(length, s_hint + window)
            brackets = self._window_brackets(px, py, lo_s, hi_s)

        best_d, best_s, best_gap = math.inf, 0.0, math.inf
        for u_lo, u0, u_hi in brackets:
            u, dist = self._refine(px, py, u_lo, u0, u_hi)
            s = self._s_of_u(u)
            if self._closed:
                s %= length
                if s >= length:
                    s = 0.0
            gap = 0.0
            if s_hint is not None:
                gap = abs(s - s_hint)
                if self._closed:
                    gap = min(gap, length - gap)
            if dist < best_d - 1e-9 or (dist <= best_d + 1e-9 and gap < best_gap):
                best_d, best_s, best_gap = dist, s, gap
        return best_s, best_d

    # ------------------------------------------------------------------ nearest() helpers
    def _global_brackets(self, px: float, py: float) -> list[tuple[float, float, float]]:
        dx, dy = self._kx - px, self._ky - py
        return self._brackets(dx * dx + dy * dy, self._ku)

    def _window_brackets(
        self, px: float, py: float, lo_s: float, hi_s: float
    ) -> list[tuple[float, float, float]]:
        """Brackets over s ∈ [lo_s, hi_s], both ends included. On a closed path the range
        may leave [0, length]; knots of the neighbouring laps are then shifted by ±n in u.
        Plain Python: a window holds tens of knots, too few for numpy to pay off."""
        ks, ku, kx, ky = self._ks_l, self._ku_l, self._kx_l, self._ky_l
        length, last, n = self._length, len(ks) - 1, float(len(self._segments))
        u_lo, u_hi = self._u_of_s(lo_s), self._u_of_s(hi_s)
        seq_u, seq_d = [u_lo], [self._dist_at(u_lo, px, py) ** 2]
        for lap in (-1, 0, 1) if self._closed else (0,):
            a, b = lo_s - lap * length, hi_s - lap * length
            i0, i1 = bisect_right(ks, a), bisect_left(ks, b)
            # s = length of one lap is s = 0 of the next: keep it once (in lap 0).
            if lap == -1:
                i1 = min(i1, last)
            elif lap == 1:
                i0 = max(i0, 1)
            if i1 > i0:
                shift = lap * n
                seq_u += [v + shift for v in ku[i0:i1]] if shift else ku[i0:i1]
                seq_d += [
                    (x - px) * (x - px) + (y - py) * (y - py)
                    for x, y in zip(kx[i0:i1], ky[i0:i1], strict=True)
                ]
        seq_u.append(u_hi)
        seq_d.append(self._dist_at(u_hi, px, py) ** 2)
        m = len(seq_d)
        limit = (math.sqrt(min(seq_d)) + self._max_spacing) ** 2
        cands = [
            j
            for j in range(m)
            if seq_d[j] <= limit
            and (j == 0 or seq_d[j] <= seq_d[j - 1])
            and (j == m - 1 or seq_d[j] <= seq_d[j + 1])
        ]
        return self._parabola_starts(cands, seq_d, seq_u)

    def _brackets(self, d: NDArray, u: NDArray) -> list[tuple[float, float, float]]:
        """(u_lo, u_start, u_hi) around each sample that is a local minimum of the squared
        distance d."""
        m = len(d)
        local_min = np.empty(m, bool)
        local_min[0] = True
        local_min[1:] = d[1:] <= d[:-1]
        local_min[:-1] &= d[:-1] <= d[1:]
        # A closer point may hide between samples up to one spacing beyond the best one.
        limit = (math.sqrt(float(d[d.argmin()])) + self._max_spacing) ** 2
        cands = np.flatnonzero(local_min & (d <= limit))
        return self._parabola_starts(cands.tolist(), d, u)

    @staticmethod
    def _parabola_starts(
        cands: list[int], d: Sequence[float] | NDArray, u: Sequence[float] | NDArray
    ) -> list[tuple[float, float, float]]:
        """(u_lo, u_start, u_hi) per candidate sample j: the neighbours' u and the vertex
        of the parabola through the three squared distances (Newton then needs 1-2 steps).
        At most 8 candidates: the nearest ones if there are more."""
        if len(cands) > 8:
            cands = sorted(cands, key=lambda j: d[j])[:8]
        m = len(d)
        out = []
        for j in cands:
            a, c = max(j - 1, 0), min(j + 1, m - 1)
            ua, ub, uc = float(u[a]), float(u[j]), float(u[c])
            start = ub
            if a < j < c:
                da, db, dc = float(d[a]), float(d[j]), float(d[c])
                p, q = (ub - ua) * (db - dc), (ub - uc) * (db - da)
                if p != q:
                    v = ub - 0.5 * ((ub - ua) * p - (ub - uc) * q) / (p - q)
                    if ua < v < uc:
                        start = v
            out.append((ua, start, uc))
        return out

    def _u_of_s(self, s: float) -> float:
        """Unwrapped global u at (possibly unwrapped) s, linear between knots."""
        lap = math.floor(s / self._length) if self._closed else 0
        sw = min(max(s - lap * self._length, 0.0), self._length)
        ks, ku = self._ks_l, self._ku_l
        k = min(max(bisect_right(ks, sw) - 1, 0), len(ks) - 2)
        w = (sw - ks[k]) / (ks[k + 1] - ks[k])
        return ku[k] + w * (ku[k + 1] - ku[k]) + lap * len(self._segments)

    def _local(self, u: float) -> tuple[tuple[float, ...], float]:
        n = len(self._segments)
        if self._closed:
            u %= n
        elif u < 0.0:
            u = 0.0
        i = min(int(u), n - 1)
        return self._pcoef[i], u - i

    def _dist_at(self, u: float, px: float, py: float) -> float:
        (ax0, ay0, ax1, ay1, ax2, ay2, ax3, ay3), t = self._local(u)
        return math.hypot(
            ax0 + t * (ax1 + t * (ax2 + t * ax3)) - px, ay0 + t * (ay1 + t * (ay2 + t * ay3)) - py
        )

    def _geom(self, u: float, px: float, py: float) -> tuple[float, float, float, float]:
        """(g, g', distance, |B'|) for g(u) = (B(u) - p)·B'(u), the half-derivative of d²."""
        (ax0, ay0, ax1, ay1, ax2, ay2, ax3, ay3), t = self._local(u)
        ex = ax0 + t * (ax1 + t * (ax2 + t * ax3)) - px
        ey = ay0 + t * (ay1 + t * (ay2 + t * ay3)) - py
        d1x = ax1 + t * (2.0 * ax2 + 3.0 * t * ax3)
        d1y = ay1 + t * (2.0 * ay2 + 3.0 * t * ay3)
        d2x = 2.0 * ax2 + 6.0 * t * ax3
        d2y = 2.0 * ay2 + 6.0 * t * ay3
        g = ex * d1x + ey * d1y
        dg = d1x * d1x + d1y * d1y + ex * d2x + ey * d2y
        return g, dg, math.hypot(ex, ey), math.hypot(d1x, d1y)

    def _refine(self, px: float, py: float, lo: float, u: float, hi: float) -> tuple[float, float]:
        """Local minimum of |B(u) - p| on [lo, hi] by Newton steps on g = 0 from u.

        The ends are looked at only when a step would leave the bracket: then a minimum
        at an end is returned, otherwise the step falls back to bisection.
        """
        ends_checked = False
        for _ in range(80):
            g, dg, _, speed = self._geom(u, px, py)
            if g < 0.0:
                lo = u
            else:
                hi = u
            if dg > 0.0:
                step = g / dg
                # Quadratic convergence: after a step of 1e-8 m the error is ~1e-16 m.
                if abs(step) * speed < 1e-8:
                    u -= step
                    break
                u_new = u - step
            else:
                u_new = math.inf
            if not lo < u_new < hi:
                if not ends_checked:
                    ends_checked = True
                    g_lo, _, d_lo, _ = self._geom(lo, px, py)
                    g_hi, _, d_hi, _ = self._geom(hi, px, py)
                    if g_lo >= 0.0 and g_hi <= 0.0:  # a maximum inside: nearer end wins
                        return (lo, d_lo) if d_lo <= d_hi else (hi, d_hi)
                    if g_lo >= 0.0:
                        return lo, d_lo
                    if g_hi <= 0.0:
                        return hi, d_hi
                u_new = 0.5 * (lo + hi)
                if hi - lo < 1e-14:
                    u = u_new
                    break
            u = u_new
        return u, self._dist_at(u, px, py)

    def _s_of_u(self, u: float) -> float:
        """Arc length at unwrapped u by cubic Hermite interpolation of s(u), ds/du = |B'|."""
        n = len(self._segments)
        lap = math.floor(u / n) if self._closed else 0
        uw = min(max(u - lap * n, 0.0), float(n))
        ku, ks = self._ku_l, self._ks_l
        k = min(max(bisect_right(ku, uw) - 1, 0), len(ku) - 2)
        h = ku[k + 1] - ku[k]
        tau = (uw - ku[k]) / h
        t2 = tau * tau
        t3 = t2 * tau
        s = (
            (2.0 * t3 - 3.0 * t2 + 1.0) * ks[k]
            + (t3 - 2.0 * t2 + tau) * self._kv0[k] * h
            + (3.0 * t2 - 2.0 * t3) * ks[k + 1]
            + (t3 - t2) * self._kv1[k] * h
        )
        return s + lap * self._length

    def __repr__(self) -> str:
        kind = "closed" if self._closed else "open"
        return f"BezierPath({self.n_segments} segments, {kind}, length={self._length:.6g} m)"


def figure_eight(
    length_x: float = 10.0,
    width_y: float = 5.0,
    n_segments: int = 64,
    *,
    samples_per_metre: float = 30.0,
) -> BezierPath:
    """A C2 closed figure eight near the lemniscate of Gerono (the paper's Fig. 3 path).

    x = (length_x/2) sin θ, y = (width_y/2) sin 2θ, sampled at n_segments evenly spaced θ
    and fitted with a periodic C2 cubic spline whose pieces become Bézier segments. s = 0
    at the crossing (0, 0), heading atan2(width_y, length_x/2) (+45° for 10 m × 5 m), the
    right lobe first, clockwise (c < 0 there). Length ≈ 30.5 m for the defaults.
    """
    from scipy.interpolate import CubicSpline

    for name, v in (("length_x", length_x), ("width_y", width_y)):
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise PathGeometryError(f"{name} must be a positive number, got {v!r}")
    if not (isinstance(n_segments, int) and n_segments >= 4):
        raise PathGeometryError(f"n_segments must be an integer >= 4, got {n_segments!r}")
    theta = np.linspace(0.0, 2.0 * np.pi, n_segments + 1)
    pts = np.column_stack([0.5 * length_x * np.sin(theta), 0.5 * width_y * np.sin(2 * theta)])
    pts[-1] = pts[0]
    spline = CubicSpline(theta, pts, bc_type="periodic")
    h = theta[1] - theta[0]
    # Piece k is p(τ) = Σ c[3-j] τ^j on [0, h]; with t = τ/h every piece shares the same
    # parameter scale, so C2 in θ stays C2 across the Bézier joints.
    c3, c2, c1, c0 = spline.c  # each (n_segments, 2)
    p0 = c0
    d0 = c1 * h
    p3 = c0 + h * (c1 + h * (c2 + h * c3))
    d1 = h * (c1 + h * (2.0 * c2 + 3.0 * h * c3))
    segs = np.stack([p0, p0 + d0 / 3.0, p3 - d1 / 3.0, p3], axis=1)
    # Close exactly: the spline's last end equals the first start only to rounding.
    segs[:-1, 3] = segs[1:, 0]
    segs[-1, 3] = segs[0, 0]
    return BezierPath(segs, True, samples_per_metre=samples_per_metre)
