"""The paper's indicators (Section IV.A), as pure functions over time series.

Every function returns ``None`` where the quantity does not exist for the run (the paper's
"None"): e.g. no rise time when the distance never falls below the threshold, no estimate-based
indicator for a planner without an estimate.

Precise definitions (the paper names the indicators; where it leaves the definition open, ours is
stated here and its parameters live in ``conf/metrics/paper.yaml``):

- distance d(t) = ‖(X, Y)(t) − (X_ref, Y_ref)(t)‖, sampled at the bottom-controller rate (50 Hz);
- t_r: the first time the distance *falls* below 0.2 m: the first sample with d < 0.2 m that
  follows a sample with d ≥ 0.2 m (the robot starts on the reference's start, so d(0) = 0 and the
  curve first rises; a run whose distance never reaches 0.2 m has t_r = 0);
- d_m: the mean of d over the whole run;
- d_mr: the mean of d over t ≥ t_r;
- d_fp: the value of the first local maximum of d whose topographic prominence is at least
  ``peak_prominence_m`` (scipy.signal.find_peaks); a curve that only falls or only rises has none;
- e_rmsv, e_rmsq: fluctuation of the estimates Δv̂, Δq̂_r (the paper's text uses them that way):
  the RMS deviation of the estimate from its centred moving mean over ``fluctuation_window_s``;
- relative error of the estimate: ε(t) = (Δv̂ − Δv)/|Δv| for the velocity channel wherever the true
  |Δv| exceeds ``relative_error_min_truth`` (the channel with a non-zero truth; velocity first);
- t_re: the first time ε reaches zero — the first sample where ε changes sign or is exactly 0;
- e_rmser: the RMS of ε over all samples where it is defined.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

INDICATORS = ("t_r", "d_m", "d_mr", "d_fp", "e_rmsv", "e_rmsq", "t_re", "e_rmser")


@dataclass(frozen=True)
class MetricParams:
    rise_threshold_m: float = 0.2
    peak_prominence_m: float = 0.05
    fluctuation_window_s: float = 1.0
    relative_error_min_truth: float = 1e-3

    @classmethod
    def from_config(cls, cfg) -> "MetricParams":
        """From the metrics group (checked by sphere_track.schema.metrics): its parameters, not its name."""
        return cls(**{k: float(cfg[k]) for k in cls.__dataclass_fields__ if k in cfg})


def distance(pos: np.ndarray, ref_pos: np.ndarray) -> np.ndarray:
    """d(t): Euclidean distance between the robot's and the reference's (X, Y)."""
    return np.hypot(pos[:, 0] - ref_pos[:, 0], pos[:, 1] - ref_pos[:, 1])


def rise_time(t: np.ndarray, d: np.ndarray, threshold: float = 0.2) -> float | None:
    """t_r: first time d falls below ``threshold`` (a downward crossing); t[0] if d never reaches
    it, None if d never falls back below it."""
    above = d >= threshold
    if not np.any(above):
        return float(t[0]) if t.size else None
    first_above = int(np.argmax(above))
    below_after = np.flatnonzero(~above[first_above:])
    return float(t[first_above + below_after[0]]) if below_after.size else None


def mean_distance(d: np.ndarray) -> float | None:
    """d_m: mean distance over the run."""
    return float(np.mean(d)) if d.size else None


def mean_distance_after_rise(t: np.ndarray, d: np.ndarray, t_r: float | None) -> float | None:
    """d_mr: mean distance over t ≥ t_r (None without t_r)."""
    if t_r is None:
        return None
    return float(np.mean(d[t >= t_r]))


def local_maxima(x: np.ndarray) -> list[int]:
    """Indices of the local maxima of ``x``: samples above their left neighbour and above the
    first different sample to their right; a flat top counts once, at its middle (rounded down).
    The end samples never count. The same maxima as ``scipy.signal.find_peaks`` finds."""
    out: list[int] = []
    i, last = 1, x.size - 1
    while i < last:
        if x[i - 1] < x[i]:
            ahead = i + 1
            while ahead < last and x[ahead] == x[i]:
                ahead += 1
            if x[ahead] < x[i]:
                out.append((i + ahead - 1) // 2)
                i = ahead
        i += 1
    return out


def peak_prominence(x: np.ndarray, peak: int) -> float:
    """Topographic prominence of ``x[peak]``: its height above the higher of the two lowest points
    reached on each side before the signal rises above the peak (or ends); scipy.signal's
    definition (``peak_prominences`` with no window)."""
    top = x[peak]
    left = np.flatnonzero(~(x[:peak] <= top))  # a NaN stops the search as a higher sample does
    right = np.flatnonzero(~(x[peak + 1:] <= top))
    lo = left[-1] + 1 if left.size else 0
    hi = peak + 1 + right[0] if right.size else x.size
    return float(top - max(np.min(x[lo:peak + 1]), np.min(x[peak:hi])))


def first_peak(d: np.ndarray, prominence: float = 0.05) -> float | None:
    """d_fp: value of the first local maximum of d with a prominence of at least
    ``prominence`` (what ``scipy.signal.find_peaks(d, prominence=...)`` finds first; written
    out here because importing scipy.signal costs a run ~0.5 s, and a test holds the two equal)."""
    d = np.asarray(d, dtype=float)
    for peak in local_maxima(d):
        if peak_prominence(d, peak) >= prominence:
            return float(d[peak])
    return None


def fluctuation(t: np.ndarray, est: np.ndarray | None, window_s: float = 1.0) -> float | None:
    """e_rms of an estimate: RMS deviation from its centred moving mean over ``window_s``.

    The estimate is piecewise constant between planner steps; the moving mean is taken over
    the samples given (any uniform rate). None when there is no estimate.
    """
    if est is None or est.size < 2 or not np.all(np.isfinite(est)):
        return None
    dt = median(np.diff(t))
    # The window never exceeds the series (np.convolve's "same" is as long as the longer input).
    half = max(1, min(int(round(window_s / dt / 2)), (est.size - 1) // 2))
    kernel = np.ones(2 * half + 1)
    # Centred mean with the window shrunk at the ends (divide by the count actually covered).
    sums = np.convolve(est, kernel, mode="same")
    counts = np.convolve(np.ones_like(est), kernel, mode="same")
    return float(np.sqrt(np.mean((est - sums / counts) ** 2)))


def relative_error(est: np.ndarray, truth: np.ndarray, min_truth: float = 1e-3):
    """ε = (est − truth)/|truth| where |truth| > min_truth; returns (mask, ε[mask])."""
    mask = np.abs(truth) > min_truth
    return mask, (est[mask] - truth[mask]) / np.abs(truth[mask])


def relative_error_rise_time(t: np.ndarray, eps: np.ndarray) -> float | None:
    """t_re: first time ε reaches zero (sign change or exact zero)."""
    if eps.size == 0:
        return None
    zero = np.flatnonzero(eps == 0.0)
    flips = np.flatnonzero(np.sign(eps[1:]) * np.sign(eps[:-1]) < 0) + 1
    hits = np.concatenate([zero, flips])
    return float(t[hits.min()]) if hits.size else None


def rms(x: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(x**2))) if x.size else None


@dataclass(frozen=True)
class Indicators:
    t_r: float | None
    d_m: float | None
    d_mr: float | None
    d_fp: float | None
    e_rmsv: float | None
    e_rmsq: float | None
    t_re: float | None
    e_rmser: float | None

    def as_dict(self) -> dict:
        return asdict(self)


def indicators(
    t: np.ndarray,
    pos: np.ndarray,
    ref_pos: np.ndarray,
    du_hat: np.ndarray | None = None,
    du_true: np.ndarray | None = None,
    params: MetricParams = MetricParams(),
) -> Indicators:
    """All eight indicators of Section IV.A from one run's series.

    t (n,), pos and ref_pos (n, 2); du_hat (n, 2) the planner's estimate held between planner
    steps (None for planners without one); du_true (n, 2) the artificial module's Δu (None or zeros
    when the truth is unknown, e.g. on real terrains).
    """
    d = distance(pos, ref_pos)
    t_r = rise_time(t, d, params.rise_threshold_m)
    e_v = e_q = t_re = e_rmser = None
    if du_hat is not None:
        e_v = fluctuation(t, du_hat[:, 0], params.fluctuation_window_s)
        e_q = fluctuation(t, du_hat[:, 1], params.fluctuation_window_s)
        if du_true is not None:
            for ch in (0, 1):
                mask, eps = relative_error(du_hat[:, ch], du_true[:, ch], params.relative_error_min_truth)
                if eps.size:
                    t_re = relative_error_rise_time(t[mask], eps)
                    e_rmser = rms(eps)
                    break
    return Indicators(
        t_r=t_r,
        d_m=mean_distance(d),
        d_mr=mean_distance_after_rise(t, d, t_r),
        d_fp=first_peak(d, params.peak_prominence_m),
        e_rmsv=e_v,
        e_rmsq=e_q,
        t_re=t_re,
        e_rmser=e_rmser,
    )


def has_estimate(Gamma: np.ndarray) -> bool:
    """A planner has an estimate to score only if it adapts (its step size Γ is non-zero somewhere)."""
    return bool(np.size(Gamma) and np.any(np.asarray(Gamma) != 0.0))


def has_truth(du_true: np.ndarray) -> bool:
    """A true Δu exists only where the artificial module injects one (Fig. 12), never on terrains."""
    return bool(np.size(du_true) and np.any(np.asarray(du_true) != 0.0))


def run_indicators(
    t: np.ndarray,
    pos: np.ndarray,
    ref_pos: np.ndarray,
    du_hat: np.ndarray,
    du_true: np.ndarray,
    Gamma: np.ndarray,
    params: MetricParams = MetricParams(),
) -> Indicators:
    """The eight indicators of one run from its recorded 50 Hz series (Δû, Δu and Γ held between
    planner steps): the one function both the loop's metrics.json and ``report`` call, so the two
    cannot drift apart."""
    return indicators(
        t, pos, ref_pos,
        du_hat=du_hat if has_estimate(Gamma) else None,
        du_true=du_true if has_truth(du_true) else None,
        params=params,
    )


# -- order statistics -------------------------------------------------------------------------
# numpy's np.median / np.percentile of a 1-D sample, written out: the same bits (tests/test_metrics.py),
# without numpy's quantile machinery, whose first use in a process imports numpy.ma (~15 ms of a
# run's start, for two numbers in metrics.json and one time step).


def percentile(values, q: float) -> float:
    """``np.percentile(values, q)`` (its default, linear interpolation) of a non-empty 1-D sample."""
    a = np.sort(np.asarray(values, dtype=float).ravel())
    n = a.size
    if n == 0:
        raise ValueError("percentile of an empty sample")
    if np.isnan(a[-1]):  # sorting puts NaN last; numpy's answer is NaN
        return float("nan")
    v = (n - 1) * (q / 100)  # numpy's virtual index for the linear method, (n - 1)·q
    if v >= n - 1:
        i = j = n - 1
        g = v + 1.0  # numpy's previous index is -1 there; lo == hi, so only the branch below matters
    elif v < 0:
        i = j = 0
        g = v
    else:
        i = int(np.floor(v))
        j, g = i + 1, v - i
    lo, hi = a[i], a[j]
    d = hi - lo
    return float(hi - d * (1 - g)) if g >= 0.5 else float(lo + d * g)  # numpy's _lerp


def median(values) -> float:
    """``np.median(values)`` of a non-empty 1-D sample: the middle value, or the mean of the two."""
    a = np.sort(np.asarray(values, dtype=float).ravel())
    n = a.size
    if n == 0:
        raise ValueError("median of an empty sample")
    if np.isnan(a[-1]):
        return float("nan")
    k = n // 2
    return float(a[k]) if n % 2 else float((a[k - 1] + a[k]) / 2.0)
