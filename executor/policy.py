"""The nearest-step policy of the paper's section IV ("Action Selection").

When started, and after each step with all four feet on the ground, the robot takes its
four feet in terrain coordinates (FK of the measured joints through the measured body
pose) and picks the library step whose start feet have the smallest sum of Euclidean
distances to them. Steps already taken are not candidates again: a step ends where the
next one starts, so by distance alone the robot could pick the step it has just walked and
walk it in place.

One vectorised distance over the library's (nsteps, 4, 3) table: a 171-step library costs
a few tens of microseconds, well inside a 10 ms tick.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Choice:
    index: int               # the step chosen, -1 when no step is left
    distance: float          # its sum of the four feet's distances, m (inf when none is left)


class NearestStepPolicy:
    """Nearest step by the summed foot distance, each step taken at most once."""

    def __init__(self, start_feet):
        self.start_feet = np.asarray(start_feet, float).reshape(-1, 4, 3)
        self.done = np.zeros(len(self.start_feet), bool)

    def __len__(self) -> int:
        return len(self.start_feet)

    def distances(self, feet) -> np.ndarray:
        """(nsteps,) sum over the four feet of |start foot - foot|."""
        d = self.start_feet - np.asarray(feet, float).reshape(1, 4, 3)
        # Plain element-wise arithmetic: einsum's first call costs 20 ms, in the first tick.
        return np.sqrt((d * d).sum(axis=2)).sum(axis=1)

    def choose(self, feet) -> Choice:
        """The nearest step not taken yet."""
        d = self.distances(feet)
        d[self.done] = np.inf
        if not len(d) or not np.isfinite(d.min()):
            return Choice(-1, np.inf)
        k = int(np.argmin(d))
        return Choice(k, float(d[k]))

    def mark_done(self, index: int) -> None:
        self.done[index] = True

    @property
    def remaining(self) -> int:
        return int((~self.done).sum())
