"""The indicators of Section IV.A on series whose answers are known by construction."""

import numpy as np
import pytest

from sphere_track import metrics
from sphere_track.uncertainty import ArtificialUncertainty

T = np.arange(0.0, 20.0, 0.02)


def _run_with_distance(d):
    ref = np.stack([T * 0.5, np.zeros_like(T)], -1)
    pos = ref + np.stack([np.zeros_like(T), d], -1)
    return pos, ref


def test_rise_mean_and_first_peak():
    # distance rises to 0.8 m at t = 2 s, then decays exponentially, with a later smaller bump
    d = np.where(T < 2.0, 0.4 * T, 0.8 * np.exp(-(T - 2.0)))
    d = d + 0.1 * np.exp(-((T - 15.0) ** 2))
    pos, ref = _run_with_distance(d)
    ind = metrics.indicators(T, pos, ref)
    t_expected = T[np.flatnonzero((d < 0.2) & (T > 2.0))[0]]  # the fall, not the start at d = 0
    assert ind.t_r == pytest.approx(t_expected)
    assert ind.d_m == pytest.approx(np.mean(d))
    assert ind.d_mr == pytest.approx(np.mean(d[T >= t_expected]))
    assert ind.d_fp == pytest.approx(0.8, abs=1e-3)
    assert ind.e_rmsv is None and ind.t_re is None


def test_rise_time_is_zero_when_distance_never_reaches_threshold():
    pos, ref = _run_with_distance(0.05 + 0.0 * T)
    assert metrics.indicators(T, pos, ref).t_r == 0.0


def test_none_when_distance_never_falls_below_threshold():
    d = 0.5 + 0.0 * T
    pos, ref = _run_with_distance(d)
    ind = metrics.indicators(T, pos, ref)
    assert ind.t_r is None and ind.d_mr is None and ind.d_fp is None
    assert ind.d_m == pytest.approx(0.5)


def test_estimate_indicators():
    truth_v = 0.2 * 0.5 * np.ones_like(T)
    est_v = truth_v * (1.0 - np.exp(-T / 2.0) * np.cos(T))  # crosses the truth first at t = π/2
    du_hat = np.stack([est_v, np.zeros_like(T)], -1)
    du_true = np.stack([truth_v, np.zeros_like(T)], -1)
    pos, ref = _run_with_distance(0.1 * np.ones_like(T))
    ind = metrics.indicators(T, pos, ref, du_hat=du_hat, du_true=du_true)
    eps = (est_v - truth_v) / truth_v
    assert ind.t_re == pytest.approx(np.pi / 2, abs=0.021)
    assert ind.e_rmser == pytest.approx(np.sqrt(np.mean(eps**2)))
    assert ind.e_rmsv is not None and ind.e_rmsv > 0
    assert ind.e_rmsq == pytest.approx(0.0)


def test_fluctuation_of_a_constant_is_zero_and_of_noise_is_its_std():
    rng = np.random.default_rng(0)
    assert metrics.fluctuation(T, np.full_like(T, 3.0)) == pytest.approx(0.0)
    noise = rng.normal(0.0, 0.01, T.size)
    assert metrics.fluctuation(T, noise) == pytest.approx(0.01, rel=0.1)


def test_artificial_uncertainty_module():
    m = ArtificialUncertainty(xi_v=0.2, dq_r=0.05)
    np.testing.assert_allclose(m.true_du(np.array([0.5, 0.1])), [0.1, 0.05])
    np.testing.assert_allclose(m.apply(np.array([0.5, 0.1])), [0.4, 0.05])


def test_fluctuation_of_a_series_shorter_than_the_window():
    t = np.arange(0.0, 0.6, 0.02)  # 30 samples, a 1 s window would need 51
    est = np.where(t < 0.3, 0.0, 1.0)
    value = metrics.fluctuation(t, est, window_s=1.0)
    assert value is not None and 0.0 < value < 0.5


def _scipy_first_peak(d, prominence):
    from scipy.signal import find_peaks

    peaks, _ = find_peaks(d, prominence=prominence)
    return float(d[peaks[0]]) if peaks.size else None


def test_first_peak_is_scipy_find_peaks_first_peak():
    """d_fp's own peak search (no scipy.signal import in a run) finds what find_peaks finds: on
    noisy curves, quantised ones (flat tops, plateaus at the ends), curves with NaN, and short ones."""
    rng = np.random.default_rng(7)
    cases = [np.array([]), np.array([1.0]), np.array([0.0, 1.0]), np.array([0.0, 1.0, 0.0]),
             np.array([0.0, 1.0, 1.0, 1.0, 0.0]), np.array([0.0, 1.0, 1.0]), np.array([2.0, 1.0, 2.0]),
             np.array([0.0, 0.3, np.nan, 0.5, 0.1]), np.array([0.0, 0.5, 0.2, 0.5, 0.0])]
    for _ in range(400):
        n = int(rng.integers(3, 300))
        x = np.cumsum(rng.normal(size=n)) * rng.uniform(0.01, 0.5)
        if rng.random() < 0.5:
            x = np.round(x, int(rng.integers(0, 2)))  # plateaus and equal neighbours
        if rng.random() < 0.1:
            x[rng.integers(0, n)] = np.nan
        cases.append(np.abs(x))
    d = np.where(T < 2.0, 0.4 * T, 0.8 * np.exp(-(T - 2.0))) + 0.1 * np.exp(-((T - 15.0) ** 2))
    cases.append(d)
    found = 0
    for x in cases:
        for p in (0.0, 0.05, 0.2):
            ours, theirs = metrics.first_peak(x, p), _scipy_first_peak(x, p)
            assert ours == theirs or (ours is not None and theirs is not None and np.isclose(ours, theirs)), (x, p)
            found += ours is not None
    assert found > 500  # the cases do have peaks to find


def test_a_run_does_not_import_scipy_signal():
    """The indicators of a run need no scipy.signal (its import costs each run ~0.5 s)."""
    import subprocess
    import sys

    code = ("import sys, numpy as np; from sphere_track import metrics; t = np.linspace(0, 5, 251); "
            "pos = np.stack([t, np.sin(t)], -1); metrics.indicators(t, pos, pos * 0.9); "
            "print('scipy.signal' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_percentile_and_median_are_numpys_bit_for_bit():
    """metrics.percentile / median (metrics.json's planner_ms_p50/p95, the fluctuation's time
    step) against numpy's on samples of every parity and size, with ties, and at the edges."""
    from sphere_track.metrics import median, percentile

    rng = np.random.default_rng(7)
    samples = [rng.exponential(0.3, n) for n in (1, 2, 3, 4, 5, 10, 376, 377, 1000)]
    samples += [np.round(rng.normal(0.3, 0.1, 377), 2), np.full(9, 0.25), np.array([0.02] * 10 + [0.020000000000003])]
    for a in samples:
        assert median(a) == float(np.median(a))
        for q in (0, 1, 5, 25, 50, 75, 90, 95, 99, 99.5, 100):
            assert percentile(a, q) == float(np.percentile(a, q)), (a.size, q)
    assert np.isnan(percentile([1.0, np.nan], 50)) and np.isnan(median([np.nan, 2.0]))
