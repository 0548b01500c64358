"""Wall-clock bookkeeping for the bench: percentiles of step times, and proxies that add up
where a closed loop spends its time without touching the loop itself."""

from __future__ import annotations

import time
from typing import Any, Iterable

import numpy as np


def percentiles_ms(samples_ms: Iterable[float], keys: tuple[str, ...] = ("p50", "p95", "p99", "max")) -> dict[str, float]:
    """{p50, p95, p99, max} (any subset) of step times in ms."""
    a = np.asarray(list(samples_ms), dtype=float)
    if a.size == 0:
        return {k: float("nan") for k in keys}
    out = {}
    for k in keys:
        out[k] = float(np.max(a)) if k == "max" else float(np.percentile(a, float(k[1:])))
    return out


class Stopwatch:
    """Accumulated seconds and call count of one component."""

    def __init__(self) -> None:
        self.total_s = 0.0
        self.calls = 0


class TimedProxy:
    """Stands in for ``target`` and charges the wall time of every call of the named methods
    (or of every method, ``methods=None``) to ``watch``; everything else passes through."""

    def __init__(self, target: Any, watch: Stopwatch, methods: tuple[str, ...] | None = None) -> None:
        object.__setattr__(self, "_target", target)
        object.__setattr__(self, "_watch", watch)
        object.__setattr__(self, "_methods", methods)

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._target, name)
        if not callable(attr) or (self._methods is not None and name not in self._methods):
            return attr
        watch = self._watch
        clock = time.perf_counter

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = clock()
            try:
                return attr(*args, **kwargs)
            finally:
                watch.total_s += clock() - t0
                watch.calls += 1

        # Kept on the proxy: the next lookup finds it without __getattr__ and a new closure, so
        # the proxy adds less of its own time to what it measures (a call, two clock reads).
        object.__setattr__(self, name, timed)
        return timed


class CpuSampled:
    """Stands in for a planner and records each ``step``'s thread CPU time (ms): on a machine
    shared with other jobs the wall time includes waiting for a core, the CPU time does not."""

    def __init__(self, planner: Any) -> None:
        self._planner = planner
        self.dt_s = planner.dt_s
        self.cpu_ms: list[float] = []

    def reset(self, obs: Any) -> None:
        self._planner.reset(obs)

    def step(self, obs: Any, k: int) -> Any:
        t0 = time.thread_time()
        out = self._planner.step(obs, k)
        self.cpu_ms.append(1e3 * (time.thread_time() - t0))
        return out
