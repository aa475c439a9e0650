"""Tests of controller.path (paper III.A) against independent references.

References never reuse the module's formulas: Bernstein-form evaluation written here,
scipy.integrate.quad for arc length, brentq for the inverse s -> u, and central finite
differences of the arc-length-parametrised exact curve for heading, curvature and its
derivative.

Interpolation tolerances. at() interpolates linearly between table rows at most h apart
(h <= 1/30 m). For a function f of s the error of linear interpolation is at most
h²/8 · max|f''| (also for vectors). For the position |p''| = |c|, so the error is at
most c_max h²/8 (the chord's sagitta). For α, c and c' the maxima of |f''| are estimated
from a dense Bernstein evaluation written here (4000 points per segment) and given a
25 % margin because the maxima are sampled and α, c' come from interpolated B' and
dc/du rather than being interpolated themselves. Measured on the default figure eight
(h = 0.0332 m): position 1.26e-4 m (bound 1.33e-4), α 3.6e-5 rad (bound 1.0e-4),
c 2.8e-4 1/m (bound 3.0e-4), c' 4.3e-4 1/m² (bound 8.4e-4).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, example, given
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.optimize import brentq

from controller.path import (
    TABLE_COLUMNS,
    BezierPath,
    PathGeometryError,
    PathPoint,
    figure_eight,
)


# ---------------------------------------------------------------- independent reference
def bern(p: np.ndarray, t: float | np.ndarray) -> np.ndarray:
    """B(t) in Bernstein form."""
    t = np.asarray(t, float)[..., None]
    return (
        (1 - t) ** 3 * p[0] + 3 * (1 - t) ** 2 * t * p[1] + 3 * (1 - t) * t**2 * p[2] + t**3 * p[3]
    )


def bern_d1(p: np.ndarray, t: float | np.ndarray) -> np.ndarray:
    t = np.asarray(t, float)[..., None]
    return 3 * (
        (1 - t) ** 2 * (p[1] - p[0]) + 2 * (1 - t) * t * (p[2] - p[1]) + t**2 * (p[3] - p[2])
    )


def bern_d2(p: np.ndarray, t: float | np.ndarray) -> np.ndarray:
    t = np.asarray(t, float)[..., None]
    return 6 * ((1 - t) * (p[2] - 2 * p[1] + p[0]) + t * (p[3] - 2 * p[2] + p[1]))


def speed(p: np.ndarray, t: float) -> float:
    """|B'(t)| as scalar arithmetic (quad calls it thousands of times)."""
    (x0, y0), (x1, y1), (x2, y2), (x3, y3) = p.tolist() if hasattr(p, "tolist") else p
    a, b, c = (1 - t) * (1 - t), 2 * (1 - t) * t, t * t
    dx = a * (x1 - x0) + b * (x2 - x1) + c * (x3 - x2)
    dy = a * (y1 - y0) + b * (y2 - y1) + c * (y3 - y2)
    return 3.0 * math.hypot(dx, dy)


class Reference:
    """The exact spline re-parametrised by arc length with quad + brentq."""

    def __init__(self, segments: np.ndarray, closed: bool) -> None:
        self.segs = np.asarray(segments, float)
        self.closed = closed
        self.seg_len = np.array([self.arc(p, 1.0) for p in self.segs])
        self.cum = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.length = float(self.cum[-1])

    @staticmethod
    def arc(p: np.ndarray, t: float) -> float:
        pts = np.asarray(p, float).tolist()
        return quad(lambda v: speed(pts, v), 0.0, t, epsabs=1e-14, epsrel=1e-13, limit=200)[0]

    def locate(self, s: float) -> tuple[int, float]:
        if self.closed:
            s %= self.length
        s = min(max(s, 0.0), self.length)
        i = min(int(np.searchsorted(self.cum, s, "right")) - 1, len(self.segs) - 1)
        p, r = self.segs[i], s - self.cum[i]
        if r >= self.seg_len[i]:
            return i, 1.0
        if r <= 0.0:
            return i, 0.0
        return i, brentq(lambda t: self.arc(p, t) - r, 0.0, 1.0, xtol=1e-15, rtol=1e-15)

    def pos(self, s: float) -> np.ndarray:
        i, t = self.locate(s)
        return bern(self.segs[i], t)

    def derivs(self, s: float, d: float = 0.01) -> tuple[np.ndarray, float, float, float]:
        """Position, α, c and c' by 7-point central differences in s (error O(d⁴))."""
        q = np.array([self.pos(s + k * d) for k in range(-3, 4)])
        f1 = (-q[0] + 9 * q[1] - 45 * q[2] + 45 * q[4] - 9 * q[5] + q[6]) / (60 * d)
        f2 = (
            2 * q[0] - 27 * q[1] + 270 * q[2] - 490 * q[3] + 270 * q[4] - 27 * q[5] + 2 * q[6]
        ) / (180 * d * d)
        f3 = (q[0] - 8 * q[1] + 13 * q[2] - 13 * q[4] + 8 * q[5] - q[6]) / (8 * d**3)
        # Unit speed: c = x'y'' - y'x'', c' = x'y''' - y'x'''.
        return (
            q[3],
            math.atan2(f1[1], f1[0]),
            f1[0] * f2[1] - f1[1] * f2[0],
            f1[0] * f3[1] - f1[1] * f3[0],
        )


def second_derivative_maxima(segments: np.ndarray, m: int = 4000) -> dict[str, float]:
    """max |c|, and max |f''(s)| for f = α, c, c' from a dense Bernstein evaluation."""
    out = {"cmax": 0.0, "alpha": 0.0, "c": 0.0, "dc": 0.0}
    t = np.linspace(0.0, 1.0, m)
    for p in np.asarray(segments, float):
        d1, d2 = bern_d1(p, t), bern_d2(p, t)
        sp = np.hypot(d1[:, 0], d1[:, 1])
        s = np.concatenate([[0.0], np.cumsum(0.5 * (sp[1:] + sp[:-1]) * np.diff(t))])
        c = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / sp**3
        alpha = np.unwrap(np.arctan2(d1[:, 1], d1[:, 0]))
        out["cmax"] = max(out["cmax"], float(np.abs(c).max()))
        for name, f in (("alpha", alpha), ("c", c), ("dc", np.gradient(c, s))):
            fss = np.gradient(np.gradient(f, s), s)[5:-5]
            out[name] = max(out[name], float(np.abs(fss).max()))
    return out


def angle_diff(a: float, b: float) -> float:
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


def s_curve() -> BezierPath:
    """Open, three segments, G1 joints with curvature steps, non-uniform speed."""
    pts = [
        [0, 0],
        [1, 0.2],
        [2, 1.5],
        [3, 1.5],
        [4, 1.5],
        [5, -1],
        [6.5, -1],
        [7, -1],
        [8, 0],
        [9, 0],
    ]
    return BezierPath([pts[i : i + 4] for i in range(0, len(pts) - 1, 3)], closed=False)


def max_row_spacing(path: BezierPath) -> float:
    ds = np.diff(path.table[:, 0])
    return float(ds.max())


@pytest.fixture(scope="module")
def eight() -> BezierPath:
    return figure_eight()


# ---------------------------------------------------------------- arc length and table
@pytest.mark.parametrize("make", [figure_eight, s_curve], ids=["eight", "s_curve"])
def test_arc_length_matches_quad(make):
    path = make()
    ref = Reference(path.segments, path.closed)
    assert path.length == pytest.approx(ref.length, rel=1e-9)
    # Every 37th row: its s against quad of |B'| up to its u.
    tab = path.table
    for row in tab[::37]:
        s, u = row[0], row[1]
        i = min(int(u), path.n_segments - 1)
        assert s == pytest.approx(ref.cum[i] + Reference.arc(ref.segs[i], u - i), abs=1e-9)


def test_arc_length_matches_trapezoid_of_exact_bezier(eight):
    t = np.linspace(0.0, 1.0, 100_001)
    total = 0.0
    for p in eight.segments:
        sp = np.linalg.norm(bern_d1(p, t), axis=1)
        total += float(np.sum(0.5 * (sp[1:] + sp[:-1]) * np.diff(t)))
    assert eight.length == pytest.approx(total, rel=1e-6)


def test_table_layout(eight):
    tab = eight.table
    assert tab.shape[1] == len(TABLE_COLUMNS) == 10
    assert not tab.flags.writeable
    # 30 rows per metre: h <= 1/30 m and at least 30 * length intervals.
    assert max_row_spacing(eight) <= 1 / 30 + 1e-12
    n_intervals = int(np.sum(np.diff(tab[:, 0]) > 0))
    assert n_intervals >= 30 * eight.length
    # Rows are exact points of the curve: x, y, dx/du ... at their u.
    for row in tab[::23]:
        i = min(int(row[1]), eight.n_segments - 1)
        p, t = eight.segments[i], row[1] - i
        np.testing.assert_allclose(row[2:4], bern(p, t), atol=1e-12)
        np.testing.assert_allclose(row[4:6], bern_d1(p, t), atol=1e-12)
        np.testing.assert_allclose(row[6:8], bern_d2(p, t), atol=1e-12)


def test_rows_evenly_spaced_within_segments(eight):
    s = eight.table[:, 0]
    joints = np.flatnonzero(np.diff(s) == 0.0) + 1  # a joint's s appears twice
    pieces = np.split(s, joints)
    assert len(pieces) == eight.n_segments
    for piece in pieces:
        ds = np.diff(piece)
        assert len(ds) >= 4
        np.testing.assert_allclose(ds, ds.mean(), rtol=1e-9)


def test_sagitta_shrinks_with_h_squared():
    """Distance of interval midpoints of at() from the exact curve: c h²/8, so 4x smaller
    at twice the sampling density."""

    def worst(path: BezierPath) -> float:
        s = path.table[:, 0]
        mids = 0.5 * (s[1:] + s[:-1])[np.diff(s) > 0]
        return max(
            path.nearest(pt.x, pt.y, s_hint=m, window=0.2)[1]
            for m in mids[::3]
            for pt in (path.at(m),)
        )

    coarse, fine = worst(figure_eight()), worst(figure_eight(samples_per_metre=60.0))
    h = 1 / 30
    c_max = second_derivative_maxima(figure_eight().segments)["cmax"]
    assert coarse <= c_max * h * h / 8 * (1 + 1e-6)
    assert coarse > 0.5 * c_max * h * h / 8  # and it is really there, near the maximum
    assert 3.5 < coarse / fine < 4.5


def test_short_segment_gets_min_samples():
    path = BezierPath([[[0, 0], [0.01, 0], [0.02, 0], [0.03, 0]]], False, min_samples_per_segment=4)
    assert len(path.table) == 5
    np.testing.assert_allclose(np.diff(path.table[:, 0]), 0.0075, rtol=1e-9)


# ---------------------------------------------------------------- at() vs reference
@pytest.mark.parametrize(
    ("make", "n"), [(figure_eight, 150), (s_curve, 120)], ids=["eight", "s_curve"]
)
def test_at_matches_arc_length_reparametrisation(make, n):
    path = make()
    ref = Reference(path.segments, path.closed)
    h = max_row_spacing(path)
    m = second_derivative_maxima(path.segments)
    tol_pos = m["cmax"] * h * h / 8 * (1 + 1e-6) + 1e-10
    tol = {k: 1.25 * h * h / 8 * m[k] + 1e-6 for k in ("alpha", "c", "dc")}
    rng = np.random.default_rng(7)
    d_fd = 0.01
    worst = dict.fromkeys(("pos", "alpha", "c", "dc", "ddxy"), 0.0)
    checked = 0
    for s in rng.uniform(3 * d_fd, path.length - 3 * d_fd, 3 * n):
        # Finite differences need a smooth curve: stay clear of the joints (C2 at most).
        if np.min(np.abs(ref.cum - s)) < 3.5 * d_fd:
            continue
        pt = path.at(s)
        xy, alpha, c, dc = ref.derivs(s, d_fd)
        assert pt.s == s
        worst["pos"] = max(worst["pos"], math.hypot(pt.x - xy[0], pt.y - xy[1]))
        worst["alpha"] = max(worst["alpha"], angle_diff(pt.alpha, alpha))
        worst["c"] = max(worst["c"], abs(pt.c - c))
        worst["dc"] = max(worst["dc"], abs(pt.dc - dc))
        # x'' = -c sin α, y'' = c cos α for unit speed, from the reference c and α.
        worst["ddxy"] = max(
            worst["ddxy"],
            math.hypot(pt.ddx + c * math.sin(alpha), pt.ddy - c * math.cos(alpha)),
        )
        checked += 1
        if checked == n:
            break
    assert checked == n
    assert worst["pos"] <= tol_pos, (worst, tol_pos)
    assert worst["alpha"] <= tol["alpha"], (worst, tol)
    assert worst["c"] <= tol["c"], (worst, tol)
    assert worst["dc"] <= tol["dc"], (worst, tol)
    # |x''| = |c|: its error is at most the curvature error plus c·(heading error).
    assert worst["ddxy"] <= tol["c"] + m["cmax"] * tol["alpha"], worst


def test_at_is_exact_at_knots(eight):
    """At table rows w = 0: the reference values, to finite-difference accuracy."""
    ref = Reference(eight.segments, True)
    rows = eight.table[5::97]
    for row in rows:
        s = row[0]
        if np.min(np.abs(ref.cum - s)) < 0.035:
            continue
        pt = eight.at(s)
        xy, alpha, c, dc = ref.derivs(s, 0.01)
        assert math.hypot(pt.x - xy[0], pt.y - xy[1]) < 1e-9
        assert angle_diff(pt.alpha, alpha) < 1e-8
        assert pt.c == pytest.approx(c, abs=1e-7)
        assert pt.dc == pytest.approx(dc, abs=1e-4)  # third differences: d² truncation


def test_point_fields_and_types(eight):
    pt = eight.at(3.0)
    assert isinstance(pt, PathPoint)
    assert list(PathPoint._fields) == [
        "s", "x", "y", "alpha", "c", "dc", "dx", "dy", "ddx", "ddy",
    ]  # fmt: skip
    with pytest.raises(AttributeError):
        pt.x = 1.0  # type: ignore[misc]
    assert all(isinstance(getattr(pt, f), float) for f in PathPoint._fields)
    assert math.hypot(pt.dx, pt.dy) == pytest.approx(1.0, abs=1e-12)
    # The tangent is perpendicular to x'' (unit speed), within the interpolation bound.
    assert abs(pt.dx * pt.ddx + pt.dy * pt.ddy) < 1e-3
    assert eight.at(np.float64(3.0)) == pt


def test_circle_curvature():
    """16 Bézier quarter-arcs of a circle of radius R (k = 4/3 tan(θ/4) handles)."""
    radius, n = 2.5, 16
    theta = 2 * math.pi / n
    k = 4 / 3 * math.tan(theta / 4) * radius
    segs = []
    for i in range(n):
        a0, a1 = i * theta, (i + 1) * theta
        p0 = np.array([math.cos(a0), math.sin(a0)]) * radius
        p3 = np.array([math.cos(a1), math.sin(a1)]) * radius
        t0 = np.array([-math.sin(a0), math.cos(a0)])
        t1 = np.array([-math.sin(a1), math.cos(a1)])
        segs.append([p0, p0 + k * t0, p3 - k * t1, p3])
    segs[-1][3] = segs[0][0]
    path = BezierPath(np.array(segs), True)
    assert path.length == pytest.approx(2 * math.pi * radius, rel=1e-5)
    for s in np.linspace(0, path.length, 97):
        pt = path.at(s)
        assert pt.c == pytest.approx(1 / radius, rel=2e-3)  # counter-clockwise: c > 0
        assert abs(pt.dc) < 0.01 / radius**2
        # Heading is perpendicular to the radius vector.
        assert angle_diff(pt.alpha, math.atan2(pt.y, pt.x) + math.pi / 2) < 1e-4
        assert math.hypot(pt.x, pt.y) == pytest.approx(radius, rel=1e-4)


def test_straight_segment_has_zero_curvature():
    # Handles not at the thirds: |B'| varies, so d²u/ds² != 0 and must cancel x_uu.
    path = BezierPath([[[1, 1], [1.2, 1.4], [3.5, 6], [4, 7]]], False)
    assert path.length == pytest.approx(math.hypot(3, 6), rel=1e-12)
    for s in np.linspace(0, path.length, 41):
        pt = path.at(s)
        assert abs(pt.c) < 1e-12 and abs(pt.dc) < 1e-12
        assert abs(pt.ddx) < 1e-12 and abs(pt.ddy) < 1e-12
        assert pt.alpha == pytest.approx(math.atan2(6, 3), abs=1e-12)
        assert pt.x == pytest.approx(1 + s * 3 / path.length, abs=1e-12)
        assert pt.y == pytest.approx(1 + s * 6 / path.length, abs=1e-12)


def test_alpha_wraps_to_half_open_interval():
    path = BezierPath([[[0, 0], [-1, 0], [-2, 0], [-3, 0]]], False)
    assert path.at(1.0).alpha == math.pi
    path = BezierPath([[[0, 0], [0, -1], [0, -2], [0, -3]]], False)
    assert path.at(1.0).alpha == pytest.approx(-math.pi / 2, abs=1e-15)


# ---------------------------------------------------------------- wrap and clamp
def test_closed_path_wraps(eight):
    big = eight.length
    for s in (0.3, 7.7, 15.0, 29.9):
        a = eight.at(s)
        for lap in (-2, -1, 1, 3):
            b = eight.at(s + lap * big)
            assert b.s == pytest.approx(s, abs=1e-12)
            assert b.x == pytest.approx(a.x, abs=1e-12) and b.y == pytest.approx(a.y, abs=1e-12)
            assert b.c == pytest.approx(a.c, abs=1e-12)
    assert eight.at(big).s == 0.0
    assert eight.at(-1e-17).s == 0.0
    assert eight.at(-0.5).s == pytest.approx(big - 0.5)
    assert eight.wrap(-0.5) == pytest.approx(big - 0.5)
    assert eight.closed and not s_curve().closed


def test_open_path_clamps():
    path = s_curve()
    for s, expect in ((-3.0, 0.0), (-1e-300, 0.0), (path.length + 5.0, path.length)):
        pt = path.at(s)
        assert pt.s == expect
        assert pt == path.at(expect)
    assert path.at(0.0).x == 0.0 and path.at(path.length).x == pytest.approx(9.0, abs=1e-12)
    assert path.wrap(-1.0) == 0.0 and path.wrap(1e9) == path.length


def test_non_finite_s_raises(eight):
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError):
            eight.at(bad)


# ---------------------------------------------------------------- figure eight
def test_figure_eight_shape(eight):
    assert 29.0 < eight.length < 31.0
    gerono = quad(
        lambda t: math.hypot(5 * math.cos(t), 5 * math.cos(2 * t)), 0, 2 * math.pi, limit=200
    )[0]
    assert gerono == pytest.approx(30.486, abs=1e-3)
    assert eight.length == pytest.approx(gerono, rel=1e-5)
    start = eight.at(0.0)
    assert (start.x, start.y) == (0.0, 0.0)
    assert start.alpha == pytest.approx(math.pi / 4, abs=1e-4)
    # Second pass through the crossing at half the length, heading +135 deg (mirror image).
    half = eight.at(eight.length / 2)
    assert math.hypot(half.x, half.y) < 1e-6
    assert half.alpha == pytest.approx(3 * math.pi / 4, abs=1e-4)
    # Extents 10 m x 5 m.
    xy = eight.table[:, 2:4]
    assert xy[:, 0].max() == pytest.approx(5.0, abs=1e-3)
    assert xy[:, 0].min() == pytest.approx(-5.0, abs=1e-3)
    assert xy[:, 1].max() == pytest.approx(2.5, abs=1e-3)
    # Every sample within 1 mm of the lemniscate (nearest point on the exact curve).
    theta = np.linspace(0, 2 * np.pi, 200_001)
    exact = np.column_stack([5 * np.sin(theta), 2.5 * np.sin(2 * theta)])
    for x, y in xy[::11]:
        assert np.min(np.hypot(exact[:, 0] - x, exact[:, 1] - y)) < 1e-3


def test_figure_eight_is_c2(eight):
    segs = eight.segments
    n = len(segs)
    for i in range(n):
        a, b = segs[i], segs[(i + 1) % n]
        np.testing.assert_allclose(bern(a, 1.0), bern(b, 0.0), atol=1e-12)
        np.testing.assert_allclose(bern_d1(a, 1.0), bern_d1(b, 0.0), atol=1e-9)
        np.testing.assert_allclose(bern_d2(a, 1.0), bern_d2(b, 0.0), atol=1e-8)
    # Curvature is continuous across joints in the table (duplicate joint rows agree).
    tab = eight.table
    joint = np.flatnonzero(np.diff(tab[:, 0]) == 0)
    assert len(joint) == n - 1
    np.testing.assert_allclose(tab[joint, 8], tab[joint + 1, 8], atol=1e-9)


def test_figure_eight_scales_and_rejects_bad_sizes():
    p = figure_eight(length_x=20.0, width_y=10.0, n_segments=32)
    assert p.length == pytest.approx(2 * 30.486, rel=1e-4)
    assert p.n_segments == 32
    for kw in ({"length_x": 0.0}, {"width_y": -1.0}, {"length_x": math.nan}, {"n_segments": 2}):
        with pytest.raises(PathGeometryError):
            figure_eight(**kw)


# ---------------------------------------------------------------- nearest()
def dense_samples(path: BezierPath, per_segment: int = 20_000) -> tuple[np.ndarray, np.ndarray]:
    """Exact curve points and their arc length by trapezoid of |B'|."""
    t = np.linspace(0.0, 1.0, per_segment + 1)
    xs, ss, s0 = [], [], 0.0
    for p in path.segments:
        sp = np.linalg.norm(bern_d1(p, t), axis=1)
        s = s0 + np.concatenate([[0.0], np.cumsum(0.5 * (sp[1:] + sp[:-1]) * np.diff(t))])
        xs.append(bern(p, t))
        ss.append(s)
        s0 = s[-1]
    return np.concatenate(xs), np.concatenate(ss)


@pytest.mark.parametrize("make", [figure_eight, s_curve], ids=["eight", "s_curve"])
def test_nearest_matches_brute_force(make):
    path = make()
    pts, ss = dense_samples(path)
    spacing = float(np.max(np.hypot(*np.diff(pts, axis=0).T)))
    rng = np.random.default_rng(3)
    lo, hi = pts.min(0) - 1.0, pts.max(0) + 1.0
    queries = np.vstack(
        [
            rng.uniform(lo, hi, (40, 2)),
            # Close to the curve, where cross-track errors live.
            pts[rng.integers(0, len(pts), 40)] + rng.normal(0, 0.05, (40, 2)),
        ]
    )
    for x, y in queries:
        d = np.hypot(pts[:, 0] - x, pts[:, 1] - y)
        k = int(np.argmin(d))
        s, dist = path.nearest(x, y)
        # Ours is the exact minimum: never worse, and at most half a sample spacing better.
        assert dist <= d[k] + 1e-9
        assert d[k] - dist <= spacing / 2 + 1e-9
        gap = abs(s - ss[k])
        if path.closed:
            gap = min(gap, path.length - gap)
        ties = d <= d[k] + 1e-4
        if np.ptp(ss[ties]) < 0.1:  # a single nearest branch
            assert gap < 1e-3, (x, y, s, ss[k])
        assert 0.0 <= s <= path.length


def test_nearest_on_the_path_returns_its_s(eight):
    for s in np.linspace(0.05, eight.length - 0.05, 23):
        ref = Reference(eight.segments, True)
        x, y = ref.pos(s)
        s_hat, dist = eight.nearest(x, y, s_hint=s, window=1.0)
        assert dist < 1e-9
        assert s_hat == pytest.approx(s, abs=1e-6)
        break  # one quad-inverse is enough; the loop below uses the table rows
    for row in eight.table[3::41]:
        s_hat, dist = eight.nearest(row[2], row[3], s_hint=row[0], window=0.5)
        assert dist < 1e-9 and s_hat == pytest.approx(row[0], abs=1e-7)


def test_nearest_window_picks_the_branch_at_the_crossing(eight):
    half = eight.length / 2
    x, y = 0.02, 0.0  # right of the crossing, equidistant-ish to both branches
    s_a, d_a = eight.nearest(x, y, s_hint=0.0, window=1.0)
    s_b, d_b = eight.nearest(x, y, s_hint=half, window=1.0)
    assert min(s_a, eight.length - s_a) < 0.05
    assert abs(s_b - half) < 0.05
    assert d_a == pytest.approx(0.02 / math.sqrt(2), rel=1e-2)
    assert d_b == pytest.approx(0.02 / math.sqrt(2), rel=1e-2)
    # A window wrapping past s = 0 on the closed path.
    s_c, _ = eight.nearest(-0.01, -0.01, s_hint=eight.length - 0.2, window=0.5)
    assert eight.length - 0.1 < s_c < eight.length
    # Without a window the exact tie at the origin goes to the hint.
    assert abs(eight.nearest(0.0, 0.0, s_hint=half - 0.3)[0] - half) < 1e-6
    s_0 = eight.nearest(0.0, 0.0, s_hint=0.3)[0]
    assert min(s_0, eight.length - s_0) < 1e-6


def test_nearest_window_restricts_the_search(eight):
    # A point on the far lobe, searched near s = 1: the result stays inside the window.
    far = eight.at(eight.length * 0.75)
    s, dist = eight.nearest(far.x, far.y, s_hint=1.0, window=0.5)
    assert 0.5 - 1e-9 <= s <= 1.5 + 1e-9
    assert dist > 3.0
    s_all, d_all = eight.nearest(far.x, far.y)
    assert d_all < 1e-4 and s_all == pytest.approx(eight.length * 0.75, abs=1e-3)


def test_nearest_open_path_ends_and_errors():
    path = s_curve()
    assert path.nearest(-2.0, 0.0) == (0.0, 2.0)
    s, d = path.nearest(11.0, 0.0)
    assert s == path.length and d == pytest.approx(2.0)
    with pytest.raises(ValueError):
        path.nearest(0.0, 0.0, window=1.0)
    with pytest.raises(ValueError):
        path.nearest(math.nan, 0.0)
    with pytest.raises(ValueError):
        path.nearest(0.0, 0.0, s_hint=1.0, window=-1.0)


@example(k=3, offset=0.4, hint_error=0.0)  # at the crossing
@example(k=508, offset=-0.4, hint_error=0.2)  # half-way row: the second crossing
@given(st.integers(0, 10_000), st.floats(-0.4, 0.4), st.floats(-0.2, 0.2))
def test_nearest_finds_the_foot_of_a_normal(eight, k, offset, hint_error):
    """A point moved off an exact curve point along the normal has that point as its
    foot while |offset| is below the radius of curvature (> 1 m here)."""
    row = eight.table[k % len(eight.table)]
    i = min(int(row[1]), eight.n_segments - 1)
    p, t = eight.segments[i], row[1] - i
    tangent = bern_d1(p, t)
    normal = np.array([-tangent[1], tangent[0]]) / np.linalg.norm(tangent)
    x, y = bern(p, t) + offset * normal
    s_ref = row[0] % eight.length
    results = [eight.nearest(x, y, s_hint=s_ref + hint_error, window=1.0)]
    if math.hypot(x, y) > 1.0:  # near the crossing the other branch may be nearer
        results.append(eight.nearest(x, y, s_hint=s_ref + hint_error))
    for s, dist in results:
        gap = abs(s - s_ref)
        assert min(gap, eight.length - gap) < 1e-6
        assert dist == pytest.approx(abs(offset), abs=1e-9)


# ---------------------------------------------------------------- bad input
GOOD = [
    [[0, 0], [1, 0], [2, 0], [3, 0]],
    [[3, 0], [4, 0], [5, 1], [6, 1]],
    [[6, 1], [7, 1], [8, 1], [9, 1]],
]


def replaced(i: int, seg: list) -> list:
    segs = [list(map(list, s)) for s in GOOD]
    segs[i] = seg
    return segs


@pytest.mark.parametrize(
    ("segments", "closed", "index", "words"),
    [
        (replaced(2, [[6, 1], [7, math.nan], [8, 1], [9, 1]]), False, 2, "non-finite"),
        (replaced(1, [[3, 0], [4, 0], [math.inf, 1], [6, 1]]), False, 1, "non-finite"),
        (replaced(1, [[3, 0]] * 4), False, 1, "zero length"),
        # B'(1/2) = 0 when P2 + P3 = P0 + P1.
        (replaced(1, [[3, 0], [5, 1], [2, 1], [6, 0]]), False, 1, "vanishes"),
        (replaced(0, [[0, 0], [0, 0], [2, 0], [3, 0]]), False, 0, "control point 1 equals"),
        (replaced(2, [[6, 1], [7, 1], [9, 1], [9, 1]]), False, 2, "control point 2 equals"),
        (replaced(2, [[6, 1.001], [7, 1], [8, 1], [9, 1]]), False, 2, "gap"),
        (GOOD, True, 0, "closing"),
        (replaced(1, [[3, 0], [2, 0], [2, -1], [3, -1]]), False, 1, "reversal"),
        (replaced(1, [[3, 0], [4, 1], [5, 1], [6, 1]]), False, 1, "corner"),
    ],
)
def test_bad_segments_name_the_segment(segments, closed, index, words):
    with pytest.raises(PathGeometryError, match=words) as err:
        BezierPath(segments, closed)
    assert err.value.segment == index
    assert f"segment {index}" in str(err.value)


def test_closed_single_segment_with_cusps():
    # B' stays parallel to (2, 1) and vanishes twice: the "loop" is a doubled-back line.
    with pytest.raises(PathGeometryError, match="vanishes") as err:
        BezierPath([[[0, 0], [2, 1], [-2, -1], [0, 0]]], True)
    assert err.value.segment == 0
    # A single closed cubic cannot be G1 at its start without degenerating like that;
    # with a 60 deg corner there it is a valid loop once max_kink allows the corner.
    tear = [[0, 0], [2, 0], [-1, -math.sqrt(3)], [0, 0]]
    with pytest.raises(PathGeometryError, match="corner"):
        BezierPath([tear], True)
    loop = BezierPath([tear], True, max_kink=math.radians(61))
    assert loop.closed and loop.n_segments == 1 and loop.length > 2.0


def test_other_bad_input():
    with pytest.raises(PathGeometryError, match="at least one"):
        BezierPath([], False)
    with pytest.raises(PathGeometryError, match="shape"):
        BezierPath(np.zeros((2, 3, 2)), False)
    with pytest.raises(PathGeometryError):
        BezierPath("not a path", False)
    with pytest.raises(PathGeometryError, match="closed"):
        BezierPath(GOOD, "yes")  # type: ignore[arg-type]
    with pytest.raises(PathGeometryError, match="non-finite"):
        BezierPath([[[0, 0], [1, 0], [2, 0], [3, "nan"]]], False)
    with pytest.raises(PathGeometryError, match="numbers"):
        BezierPath([[[0, 0], [1, 0], [2, 0], [3, "a"]]], False)
    assert issubclass(PathGeometryError, ValueError)


def test_corner_accepted_when_allowed_but_reversal_never():
    corner = replaced(1, [[3, 0], [4, 1], [5, 1], [6, 1]])
    path = BezierPath(corner, False, max_kink=math.radians(60))
    assert path.at(3.0 + 1e-9).alpha == pytest.approx(math.pi / 4, abs=1e-6)
    reversal = replaced(1, [[3, 0], [2, 0], [2, -1], [3, -1]])
    with pytest.raises(PathGeometryError, match="reversal"):
        BezierPath(reversal, False, max_kink=math.pi)


def test_tiny_gap_within_tolerance_is_accepted():
    segs = replaced(2, [[6, 1 + 1e-8], [7, 1], [8, 1], [9, 1]])
    assert BezierPath(segs, False).n_segments == 3
    with pytest.raises(PathGeometryError, match="gap"):
        BezierPath(segs, False, joint_tol=1e-9)


# ---------------------------------------------------------------- properties
coord = st.floats(-5.0, 5.0, allow_nan=False, width=64)
point = st.tuples(coord, coord)


@st.composite
def random_paths(draw):
    """1-3 open segments with G1 joints (the next handle continues the tangent)."""
    n = draw(st.integers(1, 3))
    first = [draw(point) for _ in range(4)]
    segs = [first]
    for _ in range(n - 1):
        p2, p3 = np.array(segs[-1][2]), np.array(segs[-1][3])
        scale = draw(st.floats(0.2, 3.0))
        p1 = tuple(p3 + scale * (p3 - p2))
        segs.append([tuple(p3), p1, draw(point), draw(point)])
    return segs


@given(random_paths(), st.lists(st.floats(0.0, 1.0), min_size=5, max_size=5))
def test_random_paths_are_monotone_and_unit_tangent(segs, fractions):
    try:
        path = BezierPath(segs, False)
    except PathGeometryError:
        assume(False)
        return
    tab = path.table
    ds = np.diff(tab[:, 0])
    assert np.all(ds >= 0.0)
    # Strictly increasing inside each segment; equal only at the n - 1 joints.
    assert int(np.sum(ds == 0.0)) == path.n_segments - 1
    assert np.all(np.diff(tab[:, 1]) >= 0.0)
    assert tab[-1, 0] == pytest.approx(path.length)
    ref_len = sum(Reference.arc(np.asarray(p, float), 1.0) for p in segs)
    assert path.length == pytest.approx(ref_len, rel=1e-6)
    prev = None
    for f in sorted(fractions):
        pt = path.at(f * path.length)
        assert abs(math.hypot(pt.dx, pt.dy) - 1.0) < 1e-12
        assert -math.pi < pt.alpha <= math.pi
        assert angle_diff(pt.alpha, math.atan2(pt.dy, pt.dx)) < 1e-12
        if prev is not None:
            # Chords are never longer than the arc: interpolated positions are 1-Lipschitz.
            assert math.hypot(pt.x - prev.x, pt.y - prev.y) <= (pt.s - prev.s) * (1 + 1e-9) + 1e-12
        prev = pt
