"""Motion-capture sources: one tiny interface, one module per back end, chosen by name.

A source delivers the raw poses of the tracked rigid body in its own frame; the estimator
(`mocap_bridge.estimator`) does everything else. The shape follows python-can's
`BusABC` + `can/interfaces/`: `open_source("mavlink", cfg)` imports `sources/mavlink.py`
only when it is asked for, so a missing vendor library breaks only its own back end.

    source = open_source(kind, cfg)     # not connected yet
    source.open()                       # SourceError naming host and source if it cannot
    frames = source.read(timeout=0.05)  # list[SourceFrame], [] on time-out
    source.close()

Adding a back end: a new module with a `PoseSource` subclass, and one line in `REGISTRY`.
"""

from __future__ import annotations

import importlib
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from common.errors import ConfigError, TrajlibError


class SourceError(TrajlibError):
    """A motion-capture source cannot be opened or has failed (the bridge retries)."""


@dataclass
class SourceFrame:
    """One pose of one rigid body as the source reported it.

    stamp_us: the source's time stamp (wall clock or simulation time, see `wall_clock`).
    pos, quat: in the source frame; quat is (w, x, y, z), not necessarily normalised.
    frame: 'ned' (MAVLink) or 'zup' (motion-capture systems' usual z-up frame).
    recv_ns: time.monotonic_ns() when the bytes arrived, for the latency figures.
    error: set when a frame arrived without a usable pose (rigid body not tracked); pos and
        quat are then NaN.
    """

    stamp_us: int
    pos: np.ndarray
    quat: np.ndarray
    body_name: str = ""
    frame: str = "zup"
    recv_ns: int = 0
    wall_clock: bool | None = None      # None: unknown, decide from the stamp
    error: str | None = None


@dataclass
class SourceStats:
    """What a source counts on its own: bad input that never became a frame."""

    malformed: int = 0          # undecodable bytes, bad CRC, truncated packets
    ignored: int = 0            # other system ids, other message types or bodies
    errors: int = 0             # failed connects / reads
    last_error: str = ""        # the latest malformed input or failure
    last_reason: str = ""       # the latest bad input of any kind, ignored ones included
    reasons: Counter = field(default_factory=Counter)   # per fixed category, bounded
    examples: dict = field(default_factory=dict)         # category -> its first case, for the log

    def count(self, what: str, category: str, detail: str = "") -> None:
        """One bad input under counter `what`; `category` is a fixed name (the counters and
        the log stay bounded whatever arrives), `detail` the text of this case."""
        setattr(self, what, getattr(self, what) + 1)
        text = detail or category
        self.reasons[category] += 1
        if what != "errors":      # failures are logged where they are raised
            self.examples.setdefault(category, text)
        self.last_reason = text
        if what != "ignored":
            self.last_error = text


class PoseSource:
    """The interface. Subclasses set `kind` and implement open, read and close."""

    kind = "?"

    def __init__(self):
        self.stats = SourceStats()
        self.connected = False

    def describe(self) -> str:
        """One line naming the source and where it listens or connects, for messages."""
        return self.kind

    def open(self) -> None:
        raise NotImplementedError

    def read(self, timeout: float) -> list[SourceFrame]:
        """Frames that arrived within `timeout` seconds (possibly none). Never raises for
        bad input; raises SourceError when the source itself has failed."""
        raise NotImplementedError

    def close(self) -> None:
        self.connected = False

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc):
        self.close()


# name -> "module:Class"; the motioncapture back ends share one module.
REGISTRY = {
    "mavlink": "mocap_bridge.sources.mavlink:MavlinkSource",
    **{name: "mocap_bridge.sources.motioncapture_source:MotionCaptureSource"
       for name in ("vicon", "optitrack", "qualisys", "vrpn", "mock")},
}


def open_source(kind: str, cfg: dict | None = None) -> PoseSource:
    """Construct (not yet open) the source named `kind` with its configuration table."""
    if kind not in REGISTRY:
        raise ConfigError(f"unknown mocap source {kind!r}; known: {', '.join(sorted(REGISTRY))}")
    module, cls = REGISTRY[kind].split(":")
    return getattr(importlib.import_module(module), cls)(kind, dict(cfg or {}))
