"""A fixed-rate loop on absolute deadlines (monotonic clock) with timing statistics.

Deadlines are t0 + k * period, so errors do not accumulate. A tick that starts more than
`late_threshold` after its deadline counts as late; when the loop falls a whole period
behind it skips the missed deadlines (counted as overruns) rather than running a burst of
catch-up ticks, which on a robot would replay stale commands back to back.

Statistics: the percentiles and the mean cover the last `window` ticks; the maxima, the
late ticks and the overruns cover every tick since the start ("no tick later than 5 ms"
is a statement about the whole run).
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass
class TimingStats:
    ticks: int
    overruns: int
    late_ticks: int
    period_mean: float
    period_p50: float
    period_p99: float
    period_err_p50: float
    period_err_p99: float
    period_err_max: float
    compute_p50: float
    compute_p99: float
    compute_max: float

    def as_ms(self) -> dict:
        out = {}
        for k, v in self.__dict__.items():
            out[k if isinstance(v, int) else f"{k}_ms"] = v if isinstance(v, int) else v * 1e3
        return out


class RateLoop:
    def __init__(self, rate_hz: float, window: int = 3000, late_threshold: float | None = None,
                 clock=time.monotonic, sleep=time.sleep, spin: float = 0.0002):
        if rate_hz <= 0:
            raise ValueError(f"rate must be positive, got {rate_hz}")
        self.period = 1.0 / rate_hz
        self.clock, self._sleep, self.spin = clock, sleep, spin
        self.late_threshold = self.period * 0.5 if late_threshold is None else late_threshold
        self.ticks = self.overruns = self.late_ticks = 0
        self._deadline = None
        self._last_start = None
        self._tick_start = None
        self._periods = deque(maxlen=window)
        self._errors = deque(maxlen=window)
        self._compute = deque(maxlen=window)
        self._err_max = self._compute_max = 0.0
        np.percentile(np.zeros(2), 50)     # the first call costs 10 ms (lazy imports): not in a tick

    def next_start(self, now: float) -> float:
        """When the next tick starts (its deadline), seen from `now`; -inf before the first."""
        if self._deadline is None:
            return -math.inf
        return self._deadline if now < self._deadline else self._deadline + self.period

    def wait(self) -> float:
        """Block until the next deadline; returns the tick's start time (monotonic)."""
        now = self.clock()
        if self._tick_start is not None:
            self._compute.append(now - self._tick_start)
            self._compute_max = max(self._compute_max, now - self._tick_start)
        missed = 0
        if self._deadline is None:
            self._deadline = start = now          # the first start is the grid's origin
        else:
            self._deadline += self.period
            if now > self._deadline + self.period:
                missed = int((now - self._deadline) // self.period)
                self.overruns += missed
                self._deadline += missed * self.period
            remaining = self._deadline - now
            if remaining > self.spin:
                self._sleep(remaining - self.spin)
            while self.clock() < self._deadline:   # short spin: sleep alone wakes late
                pass
            start = self.clock()
        err = start - self._deadline
        self._errors.append(err)
        self._err_max = max(self._err_max, err)
        if err > self.late_threshold or missed:
            self.late_ticks += 1
        if self._last_start is not None:
            self._periods.append(start - self._last_start)
        self._last_start = start
        self._tick_start = start
        self.ticks += 1
        return start

    def stats(self) -> TimingStats:
        """The figures so far. About a millisecond for full windows: a process calls it off
        its loop (the executor: from its planning thread). Safe beside the loop's thread:
        the windows are copied first (one C call each, so no append lands half-way)."""
        periods, errors, compute = tuple(self._periods), tuple(self._errors), tuple(self._compute)

        def pct(d, q):
            return float(np.percentile(np.array(d, float), q)) if d else 0.0
        return TimingStats(
            self.ticks, self.overruns, self.late_ticks,
            float(np.mean(periods)) if periods else 0.0,
            pct(periods, 50), pct(periods, 99),
            pct(errors, 50), pct(errors, 99), self._err_max,
            pct(compute, 50), pct(compute, 99), self._compute_max,
        )


def add_rt_priority_option(ap, why: str) -> None:
    """The --rt-priority N option of a process shell (see set_realtime); `why` completes
    "so that other load cannot ..."."""
    ap.add_argument("--rt-priority", type=int, default=0, metavar="N",
                    help="run under SCHED_FIFO at priority N (1..99; needs root or CAP_SYS_NICE), as on a "
                         f"robot PC, so that other load cannot {why}; 0 (default): normal")


def set_realtime(priority: int, log: logging.Logger | None = None) -> bool:
    """Run this process under SCHED_FIFO at `priority` (1..99; root or CAP_SYS_NICE), as a
    robot PC runs its control processes, so that other load cannot delay a tick. Threads
    started afterwards inherit it. 0 leaves normal scheduling. Refused: a warning, and the
    process runs on with normal scheduling (a stack without the privilege still works)."""
    log = log or logging.getLogger("rate")
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(min(priority, 99)))
    except (OSError, AttributeError) as e:
        log.warning("cannot use SCHED_FIFO priority %d (%s): running with normal scheduling", priority, e)
        return False
    log.info("scheduling: SCHED_FIFO priority %d", min(priority, 99))
    return True
