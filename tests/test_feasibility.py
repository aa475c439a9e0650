"""III.G: shifted window and line-rectangle fitting, both rules."""

import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from controller.feasibility import (
    FeasibilityCase,
    Window,
    fit_forces,
    saturate,
    shifted_window,
)

f = st.floats(-500.0, 500.0)


@st.composite
def windows(draw):
    lo1, hi1 = sorted((draw(f), draw(f)))
    lo2, hi2 = sorted((draw(f), draw(f)))
    return Window(lo1, hi1, lo2, hi2)


def on_line(r, p1, p2):
    """Cross product of the result with p, relative to their sizes."""
    return abs(r.f1 * p2 - r.f2 * p1) <= 1e-9 * (1.0 + math.hypot(p1, p2)) * (
        1.0 + math.hypot(r.f1, r.f2)
    )


def scan_hits(w, p1, p2, k_lo, k_hi, n=4001):
    """Dense scan of k in [k_lo, k_hi]: the k whose k p lies in the window by a margin
    (so that windows thinner than the margin never count as hit)."""
    k = np.linspace(k_lo, k_hi, n)
    x, y = k * p1, k * p2
    m = 1e-9
    ok = (x >= w.lo1 + m) & (x <= w.hi1 - m) & (y >= w.lo2 + m) & (y <= w.hi2 - m)
    return k[ok]


@pytest.mark.parametrize("rule", ["robust", "paper"])
@given(w=windows(), p1=f, p2=f)
def test_result_always_in_window(rule, w, p1, p2):
    r = fit_forces(p1, p2, w, rule)
    assert w.contains(r.f1, r.f2)


@pytest.mark.parametrize("rule", ["robust", "paper"])
@given(w=windows(), p1=f, p2=f)
def test_inside_point_unchanged(rule, w, p1, p2):
    assume(w.contains(p1, p2))
    r = fit_forces(p1, p2, w, rule)
    assert (r.f1, r.f2, r.case, r.scale) == (p1, p2, FeasibilityCase.INSIDE, 1.0)


@given(w=windows(), p1=f, p2=f)
def test_robust_keeps_ratio_whenever_segment_meets_window(w, p1, p2):
    assume(math.hypot(p1, p2) > 1e-3)
    r = fit_forces(p1, p2, w, "robust")
    if scan_hits(w, p1, p2, 0.0, 1.0).size:
        assert r.case in (FeasibilityCase.INSIDE, FeasibilityCase.SCALED)
        assert on_line(r, p1, p2)
        assert 0.0 <= r.scale <= 1.0
        # The largest feasible scale: a slightly larger one leaves the window.
        if r.scale < 1.0 - 1e-6:
            k = r.scale + 1e-6 * (1.0 + 1.0 / math.hypot(p1, p2))
            assert not w.contains(k * p1, k * p2)
    if r.case is FeasibilityCase.NO_INTERSECTION:
        # Nearest window point to the ideal point is the per-axis clamp.
        assert (r.f1, r.f2) == saturate(p1, p2, w.lo1, w.hi1, w.lo2, w.hi2)


@given(w=windows(), p1=f, p2=f)
def test_paper_keeps_ratio_whenever_line_meets_window(w, p1, p2):
    assume(math.hypot(p1, p2) > 1e-3)
    r = fit_forces(p1, p2, w, "paper")
    # Any k: scan the line over the span that can reach the window.
    reach = 2.0 * 500.0 / max(abs(p1), abs(p2))
    hits = scan_hits(w, p1, p2, -reach, reach)
    if hits.size:
        assert r.case in (FeasibilityCase.INSIDE, FeasibilityCase.SCALED)
        assert on_line(r, p1, p2)
        # Nearest to the ideal point (k = 1) among the scanned hits, to scan resolution.
        best = np.abs(hits - 1.0).min()
        assert abs(r.scale - 1.0) <= best + 2 * reach / 4000 + 1e-9
    if r.case is FeasibilityCase.NO_INTERSECTION:
        corners = [(a, b) for a in (w.lo1, w.hi1) for b in (w.lo2, w.hi2)]
        assert (r.f1, r.f2) in corners


def distance_to_line(c, p1, p2):
    return abs(c[0] * p2 - c[1] * p1) / math.hypot(p1, p2)


def test_paper_corner_is_nearest_to_line():
    w = Window(10.0, 20.0, 10.0, 30.0)
    r = fit_forces(-50.0, 40.0, w, "paper")
    corners = [(a, b) for a in (10.0, 20.0) for b in (10.0, 30.0)]
    best = min(corners, key=lambda c: distance_to_line(c, -50.0, 40.0))
    assert r.case is FeasibilityCase.NO_INTERSECTION
    assert (r.f1, r.f2) == best


def test_robust_rule_keeps_rotation_where_paper_rule_drops_it():
    """Forces are short and the low-priority part is a pure turn (f1 = -f2).

    The paper's nearest corner to the line is (10, 10): equal wheel forces, no rotation.
    The robust rule clamps the ideal point and keeps the turn's sign and as much of it as
    the window allows.
    """
    w = Window(10.0, 20.0, 10.0, 20.0)
    paper = fit_forces(-50.0, 50.0, w, "paper")
    robust = fit_forces(-50.0, 50.0, w, "robust")
    assert paper.case is robust.case is FeasibilityCase.NO_INTERSECTION
    assert paper.f2 - paper.f1 == 0.0
    assert robust.f2 - robust.f1 == pytest.approx(10.0)


def test_paper_rule_may_reverse_the_low_priority_acceleration():
    """Only a negative k reaches the window: the paper brakes where acceleration was
    asked; the robust rule never takes k < 0."""
    w = Window(-30.0, -10.0, -30.0, -5.0)
    paper = fit_forces(20.0, 20.0, w, "paper")
    robust = fit_forces(20.0, 20.0, w, "robust")
    assert paper.case is FeasibilityCase.SCALED and paper.scale == pytest.approx(-0.5)
    assert robust.case is FeasibilityCase.NO_INTERSECTION
    assert (robust.f1, robust.f2) == (-10.0, -5.0)


def test_scaled_case_saturates_one_wheel():
    w = Window(-100.0, 100.0, -100.0, 50.0)
    r = fit_forces(80.0, 100.0, w, "robust")
    assert r.case is FeasibilityCase.SCALED
    assert r.scale == pytest.approx(0.5)
    assert (r.f1, r.f2) == pytest.approx((40.0, 50.0))


def test_shifted_window():
    w = shifted_window(-300.0, 200.0, -250.0, 300.0, 50.0, -20.0)
    assert w == Window(-350.0, 150.0, -230.0, 320.0)


def test_unknown_rule():
    with pytest.raises(ValueError, match="rule"):
        fit_forces(1.0, 1.0, Window(0, 1, 0, 1), "corner")


def test_window_and_result_are_immutable_records():
    w = Window(-1.0, 2.0, -3.0, 4.0)
    r = fit_forces(10.0, 1.0, w)
    with pytest.raises(AttributeError):
        w.lo1 = 0.0  # type: ignore[misc]
    with pytest.raises(AttributeError):
        r.f1 = 0.0  # type: ignore[misc]
    assert (w.lo1, w.hi1, w.lo2, w.hi2) == (-1.0, 2.0, -3.0, 4.0)
    f1, f2, scale, case = r  # the fields in the order the follower unpacks them
    assert (f1, f2, scale, case) == (r.f1, r.f2, r.scale, r.case)
    assert case is FeasibilityCase.SCALED and scale == pytest.approx(0.2)
