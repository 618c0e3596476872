"""Unit tests of the One Euro filter (mocap_nodes.core.filters)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mocap_nodes.core.errors import InputShapeError, ParameterError, StampError
from mocap_nodes.core.filters import OneEuroFilter, smoothing_factor


def _scalar_reference(xs, ts, min_cutoff, beta, d_cutoff):
    """Straight transcription of Casiez et al. 2012 (Algorithm 1) for one scalar signal."""
    def alpha(fc, dt):
        tau = 1.0 / (2 * math.pi * fc)
        return 1.0 / (1.0 + tau / dt)

    out, xh, dxh, tp = [], None, 0.0, None
    for x, t in zip(xs, ts):
        if xh is None:
            xh = x
        else:
            dt = t - tp
            dx = (x - xh) / dt
            ad = alpha(d_cutoff, dt)
            dxh = ad * dx + (1 - ad) * dxh
            a = alpha(min_cutoff + beta * abs(dxh), dt)
            xh = a * x + (1 - a) * xh
        tp = t
        out.append(xh)
    return np.array(out)


def test_matches_scalar_reference_with_variable_dt():
    rng = np.random.default_rng(7)
    ts = np.cumsum(rng.uniform(0.01, 0.05, size=120))
    sig = np.sin(2 * np.pi * 0.7 * ts)[:, None] * np.array([1.0, 3.0, -2.0]) \
        + rng.normal(scale=0.05, size=(120, 3))
    f = OneEuroFilter(min_cutoff=1.2, beta=0.4, d_cutoff=2.0)
    got = np.array([f(x, t) for x, t in zip(sig, ts)])
    for k in range(3):
        ref = _scalar_reference(sig[:, k], ts, 1.2, 0.4, 2.0)
        np.testing.assert_allclose(got[:, k], ref, rtol=1e-12, atol=1e-12)


def test_constant_input_stays_constant_any_shape():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(33, 3))
    f = OneEuroFilter(min_cutoff=0.5, beta=2.0, d_cutoff=1.0)
    t = 0.0
    for _ in range(50):
        t += rng.uniform(0.005, 0.1)
        y = f(x, t)
        np.testing.assert_allclose(y, x, atol=1e-12)
    assert y.shape == (33, 3)


def test_step_converges_without_overshoot():
    f = OneEuroFilter(min_cutoff=1.0, beta=0.0)
    f(np.zeros(2), 0.0)
    ys = np.array([f(np.ones(2), 0.01 * k) for k in range(1, 301)])
    assert np.all(np.diff(ys[:, 0]) > 0) and np.all(ys < 1.0)
    assert ys[-1, 0] == pytest.approx(1.0, abs=1e-3)
    assert ys[0, 0] == pytest.approx(smoothing_factor(1.0, 0.01))


def test_higher_beta_less_lag_on_ramp():
    ts = 0.01 * np.arange(300)
    ramp = 0.5 * ts  # 0.5 units/s
    lags = []
    for beta in (0.0, 0.5, 5.0):
        f = OneEuroFilter(min_cutoff=1.0, beta=beta, d_cutoff=1.0)
        ys = np.array([f(np.array([x]), t)[0] for x, t in zip(ramp, ts)])
        lags.append(float(np.mean(ramp[150:] - ys[150:])))
    assert lags[0] > lags[1] > lags[2] > 0.0
    # beta = 0 is a first-order low-pass: ramp lag -> v * tau_eff = v (1 - a) dt / a
    a = smoothing_factor(1.0, 0.01)
    assert lags[0] == pytest.approx(0.5 * (1 - a) * 0.01 / a, rel=1e-3)


def test_jitter_variance_reduced_by_known_factor():
    # beta = 0, fixed dt: y = a x + (1-a) y  ->  var(y) = a / (2 - a) var(x) for white noise
    rng = np.random.default_rng(42)
    n_entries, n_steps, dt = 4000, 300, 0.01
    f = OneEuroFilter(min_cutoff=1.0, beta=0.0)
    out = np.empty((n_steps, n_entries))
    for k in range(n_steps):
        out[k] = f(2.0 + rng.normal(scale=0.1, size=n_entries), k * dt)
    a = smoothing_factor(1.0, dt)
    expected = a / (2 - a) * 0.1 ** 2
    measured = float(np.mean(np.var(out[200:], axis=1)))
    assert measured == pytest.approx(expected, rel=0.1)
    assert measured < 0.05 * 0.1 ** 2  # i.e. > 20x less variance
    assert np.mean(out[200:]) == pytest.approx(2.0, abs=0.01)


def test_nan_entries_hold_previous_value():
    f = OneEuroFilter(min_cutoff=1.0, beta=0.0)
    y0 = f(np.array([1.0, np.nan]), 0.0)
    assert y0[0] == 1.0 and math.isnan(y0[1])  # never seen -> NaN
    y1 = f(np.array([np.nan, 5.0]), 0.1)
    assert y1[0] == 1.0                          # held
    assert y1[1] == 5.0                          # first finite sample initialises
    y2 = f(np.array([3.0, 5.0]), 0.2)
    # entry 0 resumes with dt = 0.2 s since its last finite sample
    a = smoothing_factor(1.0, 0.2)
    assert y2[0] == pytest.approx(a * 3.0 + (1 - a) * 1.0)
    assert y2[1] == pytest.approx(5.0)


def test_bad_stamps_shapes_parameters():
    f = OneEuroFilter()
    f(np.zeros(3), 1.0)
    with pytest.raises(StampError):
        f(np.ones(3), 1.0)
    with pytest.raises(StampError):
        f(np.ones(3), 0.5)
    with pytest.raises(StampError):
        f(np.ones(3), float("nan"))
    with pytest.raises(InputShapeError, match="expected"):
        f(np.zeros(4), 2.0)
    with pytest.raises(InputShapeError):
        OneEuroFilter(shape=(33, 3))(np.zeros((33, 2)), 0.0)
    for kw in ({"min_cutoff": 0.0}, {"beta": -1.0}, {"d_cutoff": float("nan")},
               {"max_gap_s": -1.0}):
        with pytest.raises(ParameterError):
            OneEuroFilter(**kw)


def test_reset_and_reset_on_bad_stamp_and_gap():
    f = OneEuroFilter(reset_on_bad_stamp=True, max_gap_s=0.5)
    f(np.zeros(2), 1.0)
    f(np.zeros(2), 1.1)
    np.testing.assert_array_equal(f(np.ones(2), 0.2), 1.0)   # stamp went back: restart
    np.testing.assert_array_equal(f(np.full(2, 7.0), 5.0), 7.0)  # 4.8 s gap: restart
    assert f(np.full(2, 8.0), 5.01)[0] < 8.0                   # smoothing again
    f.reset()
    assert not f.initialized and f.value is None
    np.testing.assert_array_equal(f(np.full(2, -3.0), 0.0), -3.0)
    # reset also frees the shape when it was not fixed at construction
    f.reset()
    assert f(np.zeros(5), 0.0).shape == (5,)


def test_cascade_lowpass_update_step_response():
    """Two first-order stages in place: after k steps of a unit step from 0 the output is
    1 - (1 - a)^k - k a (1 - a)^k (two identical exponential smoothers in cascade), the
    first stage 1 - (1 - a)^k, and the returned value is the state's second row."""
    import math

    from mocap_nodes.core.filters import cascade_lowpass_update, smoothing_factor
    fc, dt = 2.0, 0.04
    a = float(smoothing_factor(fc, dt))
    st = np.zeros((2, 3))
    for k in range(1, 30):
        y = cascade_lowpass_update(st, np.ones(3), fc, dt)
        # second stage of two identical smoothers from 0: 1 - (1-a)^k - k a (1-a)^k
        expect = 1.0 - (1.0 - a) ** k - k * a * (1.0 - a) ** k
        np.testing.assert_allclose(y, expect, rtol=1e-12)
        assert y is not None and np.shares_memory(y, st)
    assert math.isclose(st[0, 0], 1.0 - (1.0 - a) ** 29, rel_tol=1e-12)
