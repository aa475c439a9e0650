"""TorqueModel (eq. 33) against a brute-force motor with voltage and current limits."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from diffbot_hw.torque_model import TorqueModel

finite = st.floats(allow_nan=False, allow_infinity=False)


def brute_window(fs: float, vmax: float, v: float) -> tuple[float, float] | None:
    """Forces a DC motor can make at wheel speed v: F = (V - k_e w)/R * k_t scaled to the
    wheel, i.e. F = fs (u - v/vmax) for duty u in [-1, 1], intersected with the current limit
    |F| <= fs. Sampled densely over u; None if the intersection is empty."""
    u = np.linspace(-1.0, 1.0, 200001)
    f = fs * (u - v / vmax)
    ok = f[np.abs(f) <= fs]
    if ok.size == 0:
        return None
    return float(ok.min()), float(ok.max())


@pytest.mark.parametrize("fs,vmax", [(300.0, 5.0), (150.0, 5.0), (1.0, 0.3)])
@pytest.mark.parametrize("frac", [-2.5, -2.0, -1.5, -1.0, -0.4, 0.0, 0.2, 1.0, 1.7, 2.0, 3.0])
def test_window_matches_brute_force_motor(fs, vmax, frac):
    v = frac * vmax
    model = TorqueModel(fs, vmax)
    lo, hi = model.window(v)
    ref = brute_window(fs, vmax, v)
    step = fs * 2.0 / 200000  # sampling resolution of the reference
    if ref is None:
        # Over-speed: only the current-limited braking force is reachable.
        expected = -fs if v > 0 else fs
        assert lo == hi == expected
    else:
        assert lo == pytest.approx(ref[0], abs=2 * step)
        assert hi == pytest.approx(ref[1], abs=2 * step)


def test_setup_a_numbers():
    model = TorqueModel(300.0, 5.0)
    assert model.window(0.0) == (-300.0, 300.0)
    assert model.window(2.5) == pytest.approx((-300.0, 150.0))
    assert model.window(-2.5) == pytest.approx((-150.0, 300.0))


@given(
    fs=st.floats(0.01, 1e4),
    vmax=st.floats(0.01, 100.0),
    v=st.floats(-1e3, 1e3),
    force=finite,
)
def test_clamp_inside_window(fs, vmax, v, force):
    model = TorqueModel(fs, vmax)
    lo, hi = model.window(v)
    assert -fs <= lo <= hi <= fs
    out = model.clamp(force, v)
    assert math.isfinite(out)
    assert lo <= out <= hi
    if lo <= force <= hi:
        assert out == force
    assert model.clamp(out, v) == out


@given(fs=st.floats(0.01, 1e4), vmax=st.floats(0.01, 100.0), a=finite, b=finite)
def test_window_monotone_in_speed(fs, vmax, a, b):
    # A faster wheel never has more forward force or less braking force available.
    v1, v2 = sorted((max(-1e6, min(1e6, a)), max(-1e6, min(1e6, b))))
    model = TorqueModel(fs, vmax)
    lo1, hi1 = model.window(v1)
    lo2, hi2 = model.window(v2)
    assert hi2 <= hi1 + 1e-9 * fs
    assert lo2 <= lo1 + 1e-9 * fs


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_refused(bad):
    model = TorqueModel(300.0, 5.0)
    with pytest.raises(ValueError):
        model.clamp(bad, 0.0)
    with pytest.raises(ValueError):
        model.clamp(1.0, bad)
    with pytest.raises(ValueError):
        model.window(bad)


@pytest.mark.parametrize("fs,vmax", [(0.0, 5.0), (-1.0, 5.0), (300.0, 0.0), (math.nan, 5.0)])
def test_bad_parameters_refused(fs, vmax):
    with pytest.raises(ValueError):
        TorqueModel(fs, vmax)


def _window_with_min_max(fs: float, vmax: float, v: float) -> tuple[float, float]:
    """eq. 33 as printed, with min() and max(): the written-out comparisons of
    TorqueModel.window must give the same floats, bit for bit."""
    ratio = v / vmax
    hi = min(fs, fs * (1.0 - ratio))
    lo = max(-fs, -fs * (1.0 + ratio))
    if hi < lo:
        if v > 0.0:
            hi = lo
        else:
            lo = hi
    return lo, hi


@given(
    fs=st.floats(1e-3, 1e4),
    vmax=st.floats(1e-3, 1e2),
    v=st.one_of(finite, st.sampled_from([0.0, -0.0, 1.0, -1.0, 2.0, -2.0])),
)
def test_window_is_the_min_max_form_bit_for_bit(fs, vmax, v):
    model = TorqueModel(fs, vmax)
    # speeds at the breakpoints v = 0, ±vmax, ±2 vmax as well as anywhere
    for speed in (v, v * vmax) if math.isfinite(v * vmax) else (v,):
        got, ref = model.window(speed), _window_with_min_max(fs, vmax, speed)
        assert [math.copysign(1.0, x) for x in got] == [math.copysign(1.0, x) for x in ref]
        assert got == ref
