"""Cubic and minimum-jerk interpolation used for transitions (the paper's cubic splines)."""

from __future__ import annotations

import numpy as np


def cubic(s):
    """Cubic ease 0 -> 1 with zero slope at both ends: 3 s^2 - 2 s^3, s clipped to [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def min_jerk(s):
    """Quintic 0 -> 1 with zero velocity and acceleration at both ends."""
    s = np.clip(s, 0.0, 1.0)
    return s ** 3 * (10.0 + s * (-15.0 + 6.0 * s))


class CubicSpline:
    """Joint-space cubic from q0 to q1 over `duration`, zero velocity at both ends."""

    def __init__(self, q0, q1, duration: float):
        self.q0 = np.asarray(q0, float).copy()
        self.q1 = np.asarray(q1, float).copy()
        self.duration = max(float(duration), 1e-6)

    @staticmethod
    def with_speed(q0, q1, max_speed: float, min_duration: float = 0.5) -> "CubicSpline":
        """Duration chosen so the peak joint speed (1.5 x mean for a cubic) stays under max_speed."""
        dist = float(np.max(np.abs(np.asarray(q1) - np.asarray(q0)))) if len(q0) else 0.0
        return CubicSpline(q0, q1, max(min_duration, 1.5 * dist / max_speed))

    def __call__(self, t: float):
        """(q, qd) at time t since the start."""
        s = np.clip(t / self.duration, 0.0, 1.0)
        h = s * s * (3.0 - 2.0 * s)
        dh = 6.0 * s * (1.0 - s) / self.duration if 0.0 < s < 1.0 else 0.0
        dq = self.q1 - self.q0
        return self.q0 + h * dq, dh * dq

    def done(self, t: float) -> bool:
        return t >= self.duration
