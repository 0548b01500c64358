"""Statistics over seeds (pure): mean ± 95 % t-interval per condition × planner and indicator, and
the paired comparison of VAN-MPC with every other planner on d_m.

A seed fixes the terrain's stochastic disturbance sequence, so two planners run at the same seed
in the same condition face the same disturbances; their difference in d_m at that seed is a
paired observation, and the spread of those differences — not of the raw d_m values — is what
says whether one planner beats the other.  Only complete runs enter (an incomplete run's d_m
covers a shorter trajectory and is not comparable).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from sphere_track.metrics import INDICATORS

Condition = tuple[str, str, str]   # terrain, trajectory, uncertainty
LEVEL = 0.95
REFERENCE = "vanmpc"               # the paper's proposal, compared with each other planner
PAIRED_ON = "d_m"


@dataclass(frozen=True)
class Interval:
    """Mean with the half-width of its t-interval; n < 2 has no interval (half None)."""

    n: int
    mean: float | None
    half: float | None

    @property
    def low(self) -> float | None:
        return None if self.mean is None or self.half is None else self.mean - self.half

    @property
    def high(self) -> float | None:
        return None if self.mean is None or self.half is None else self.mean + self.half


def t_interval(values: Sequence[float], level: float = LEVEL) -> Interval:
    """Mean and half-width t_{(1+level)/2, n-1} · s/√n of the values (Student's t: few seeds)."""
    xs = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    n = len(xs)
    if n == 0:
        return Interval(0, None, None)
    mean = sum(xs) / n
    if n < 2:
        return Interval(1, mean, None)
    if max(xs) == min(xs):  # identical seeds (no stochastic element): exactly 0, not rounding noise
        return Interval(n, xs[0], 0.0)
    sd = math.sqrt(sum((x - mean) ** 2 for x in xs) / (n - 1))
    return Interval(n, mean, t_quantile(0.5 + level / 2, n - 1) * sd / math.sqrt(n))


def t_quantile(p: float, df: int) -> float:
    """Student's t quantile t_{p, df}: ``scipy.special.stdtrit(df, p)``, the very function
    ``scipy.stats.t.ppf(p, df)`` evaluates (its ``_ppf``; with loc 0 and scale 1 the value comes
    back unchanged), so the same float, bit for bit (tests/test_sweeps.py checks it against
    scipy.stats).  Imported here, when an interval is first computed: scipy.special costs ~0.3 s
    of CPU to import where scipy.stats costs ~1.1 s, which was most of a report's tables."""
    from scipy.special import stdtrit

    return float(stdtrit(df, p))


@dataclass(frozen=True)
class Sample:
    """One complete run reduced to what the statistics need."""

    condition: Condition
    planner: str
    seed: int
    indicators: dict[str, float | None]


@dataclass(frozen=True)
class GroupStats:
    condition: Condition
    planner: str
    n_seeds: int
    t_r_exists: int                   # seeds in which the distance fell below the threshold
    values: dict[str, Interval]       # per indicator, over the seeds in which it exists


@dataclass(frozen=True)
class Paired:
    condition: Condition
    other: str
    n_pairs: int
    diff: Interval                    # d_m(VAN-MPC) − d_m(other), paired by seed; < 0: VAN-MPC better
    wins: int                         # seeds in which VAN-MPC's d_m is the smaller

    @property
    def win_share(self) -> float | None:
        return self.wins / self.n_pairs if self.n_pairs else None


def _groups(samples: Iterable[Sample]) -> dict[tuple[Condition, str], list[Sample]]:
    out: dict[tuple[Condition, str], list[Sample]] = {}
    for s in samples:
        out.setdefault((s.condition, s.planner), []).append(s)
    return out


def group_stats(samples: Iterable[Sample], level: float = LEVEL) -> list[GroupStats]:
    """Condition × planner, in first-seen order; a seed run twice counts once (the later wins)."""
    out = []
    for (cond, planner), group in _groups(samples).items():
        by_seed = {s.seed: s for s in group}
        runs = list(by_seed.values())
        out.append(GroupStats(
            condition=cond, planner=planner, n_seeds=len(runs),
            t_r_exists=sum(r.indicators.get("t_r") is not None for r in runs),
            values={k: t_interval([r.indicators.get(k) for r in runs], level) for k in INDICATORS},
        ))
    return out


def paired(samples: Iterable[Sample], reference: str = REFERENCE, key: str = PAIRED_ON,
           level: float = LEVEL) -> list[Paired]:
    """VAN-MPC vs each other planner of each condition, over the seeds both ran (and both have
    the indicator).  A tie does not count as a win."""
    groups = _groups(samples)
    out = []
    for cond in dict.fromkeys(c for c, _ in groups):
        ref = {s.seed: s.indicators.get(key) for s in groups.get((cond, reference), [])}
        if not ref:
            continue
        for (c, other), group in groups.items():
            if c != cond or other == reference:
                continue
            diffs = []
            for s in {s.seed: s for s in group}.values():
                a, b = ref.get(s.seed), s.indicators.get(key)
                if a is not None and b is not None:
                    diffs.append(a - b)
            out.append(Paired(cond, other, len(diffs), t_interval(diffs, level), sum(d < 0 for d in diffs)))
    return out
