"""A fixed-rate loop that keeps its deadlines: sleep to just before each tick, then spin.

Ticks are scheduled on absolute deadlines (start + k * dt), so one late tick does not
shift the rest; a tick that overruns a whole period is counted, and the loop skips ahead
rather than bunching.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

SPIN_S = 0.0015  #: yield-wait this long before a deadline; OS sleep wake-ups overshoot by ~0.1-1 ms


@dataclass
class LoopTiming:
    rate_hz: float
    starts: list[float] = field(default_factory=list)  #: perf_counter at each tick start
    compute: list[float] = field(default_factory=list)  #: seconds spent in each tick
    overruns: int = 0

    def periods_ms(self) -> np.ndarray:
        return np.diff(np.asarray(self.starts)) * 1000.0

    def summary(self) -> dict[str, float]:
        p = self.periods_ms()
        c = np.asarray(self.compute) * 1000.0
        if len(p) == 0:
            return {}
        nominal = 1000.0 / self.rate_hz
        return {
            "nominal_ms": nominal, "period_p50_ms": float(np.percentile(p, 50)), "period_p99_ms": float(np.percentile(p, 99)),
            "period_max_ms": float(p.max()), "jitter_std_ms": float(p.std()), "abs_dev_p99_ms": float(np.percentile(np.abs(p - nominal), 99)),
            "compute_p50_ms": float(np.percentile(c, 50)), "compute_p99_ms": float(np.percentile(c, 99)), "overruns": self.overruns, "ticks": len(self.starts),
        }


def run_loop(tick: Callable[[float], bool | None], rate_hz: float, duration_s: float | None, stop: threading.Event | None = None) -> LoopTiming:
    """Call ``tick(now_monotonic)`` at ``rate_hz`` until ``duration_s`` passes, ``stop`` is set or tick returns False."""
    dt = 1.0 / rate_hz
    timing = LoopTiming(rate_hz)
    t0 = time.perf_counter()
    k = 0
    while True:
        deadline = t0 + k * dt
        while True:
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                break
            # Sleep most of the way, then yield (sleep(0) releases the GIL, so the predictor
            # thread keeps running while this one waits out the last fraction of a millisecond).
            time.sleep(remaining - SPIN_S if remaining > SPIN_S else 0)
        start = time.perf_counter()
        timing.starts.append(start)
        keep_going = tick(time.monotonic())
        timing.compute.append(time.perf_counter() - start)
        k += 1
        late = time.perf_counter() - (t0 + k * dt)
        if late > dt:  # overran a whole period: skip the missed deadlines
            skipped = int(late // dt)
            timing.overruns += skipped
            k += skipped
        if keep_going is False or (stop is not None and stop.is_set()) or (duration_s is not None and start - t0 >= duration_s):
            return timing
