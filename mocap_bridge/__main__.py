"""`trajlib mocap` / `python -m mocap_bridge`: motion capture -> LCM BODY_POSE.

The process shell around `mocap_bridge.estimator`: it owns the source (UDP socket or the
motioncapture worker), the clocks and LCM. Per source frame it publishes BODY_POSE; while
no frame arrives it publishes the held pose once per frame period (age_frames growing,
valid false after max_missed); MOCAP_STATUS at 10 Hz. Bad input (rejected frames, malformed
or ignored packets) is counted in MOCAP_STATUS, logged once per kind when it first appears,
then summarised at most every WARN_PERIOD_S seconds while more arrives. A source that
cannot be opened or fails is retried every retry_s seconds, with the error (naming source
and host) in the log and in MOCAP_STATUS.last_error.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
import time
from collections import deque

import numpy as np

from common.bus import Bus, now_utime
from common.errors import TrajlibError
from common.logs import setup_logging
from common.rate import add_rt_priority_option, set_realtime
from lcmtypes import mocap_status_t

from .config import DEFAULT_CONFIG, MavlinkSourceConfig, MocapConfig, load_config
from .estimator import Estimator, EstimatorConfig
from .sources import REGISTRY, PoseSource, SourceError, open_source

log = logging.getLogger("mocap_bridge")

WARN_PERIOD_S = 5.0       # at most one summary of bad input per this many seconds

DESCRIPTION = """\
Motion-capture bridge. Reads the robot body's pose from a motion-capture source, turns it
into the world (terrain) frame with the calibrated transform and marker offset of the
configuration file, estimates velocity and angular velocity, flags drop-outs and rejects
outliers.

Sources: mavlink (ATT_POS_MOCAP / VISION_POSITION_ESTIMATE over UDP, NED; the simulator's),
vicon, optitrack, qualisys, vrpn, mock (through the motioncapture package).

Publishes on LCM (LCM_DEFAULT_URL): BODY_POSE (lcmtypes.body_pose_t) every frame,
MOCAP_STATUS (lcmtypes.mocap_status_t) at 10 Hz.

Subcommand: `calibrate` fits the calibration from measured terrain markers
(`trajlib mocap calibrate --help`)."""


class Bridge:
    """Source -> estimator -> LCM. `run()` until `stop` is set (or `duration` passes)."""

    def __init__(self, source: PoseSource, cfg: MocapConfig, bus: Bus):
        self.source = source
        self.cfg = cfg
        self.bus = bus
        self.est = Estimator(cfg.calibration, cfg.body_offset, cfg.estimator)
        self.stop = threading.Event()
        self.last_error = ""
        self.published = 0
        self.held = 0
        self.wall_clock: bool | None = {"wall": True, "source": False}.get(cfg.bridge.stamps)
        # receive (monotonic) -> publish, ns; for benchmarks and the log
        self.recv_to_publish_ns: deque = deque(maxlen=100_000)
        self._src_latency: list = []          # source stamp -> publish, ms, this status period
        self._frames_window: deque = deque()  # monotonic times of frames, last second
        self._last_frame_mono = None
        self._next_hold = 0.0
        self._last_warn = 0.0
        self._warned_totals = (0, 0, 0)
        self._logged: set = set()             # (counter set, category) already logged once
        self._n_examples = (0, 0)
        self._source_bad = 0
        self.last_rejected = ""               # the latest rejected, malformed or ignored input
        self.opened = False

    # -- messages ----------------------------------------------------------------------

    def _publish_pose(self, e) -> None:
        self.bus.publish(self.cfg.bridge.channel, e.to_lcm(now_utime()))
        self.published += 1

    def publish_status(self) -> None:
        c, s = self.est.counters, self.source.stats
        now = time.monotonic()
        while self._frames_window and now - self._frames_window[0] > 1.0:
            self._frames_window.popleft()
        m = mocap_status_t()
        m.utime = now_utime()
        m.source = self.source.describe()
        m.connected = bool(self.source.connected)
        m.valid = bool(self.est.last is not None and not self.est.lost and
                       self._age_now() <= self.cfg.estimator.max_missed)
        m.rate_hz = float(len(self._frames_window))
        m.frames, m.dropouts = c.frames, c.dropouts
        m.malformed = s.malformed
        m.rejected = c.rejected + s.malformed
        m.ignored = s.ignored
        m.last_error = self.last_error or s.last_error
        m.last_rejected = self.last_rejected
        m.wall_clock = bool(self.wall_clock)
        lat = self._src_latency
        m.latency_ms = float(np.median(lat)) if lat and self.wall_clock else math.nan
        m.latency_max_ms = float(max(lat)) if lat and self.wall_clock else math.nan
        self._src_latency = []
        self.bus.publish(self.cfg.bridge.status_channel, m)

    def _age_now(self) -> int:
        if self._last_frame_mono is None:
            return self.est.age
        return self.est.age + int((time.monotonic() - self._last_frame_mono) / self.est.period)

    # -- the loop ----------------------------------------------------------------------

    def handle_frames(self, frames) -> None:
        """Every frame goes through the estimator; the newest estimate of the batch is
        published. More than one frame in a batch is a backlog (the bridge or the machine
        stalled): published now, its older poses would reach the executor as fresh ones."""
        self._note_source_input()
        newest = None
        for f in frames:
            rejected = self.est.counters.rejected
            e = self.est.update(f)
            if self.est.counters.rejected != rejected:
                self.last_rejected = e.reason
            mono = time.monotonic()
            self._frames_window.append(mono)
            self._last_frame_mono = mono
            self._next_hold = mono + 1.5 * self.est.period
            if not e.accepted:
                self.last_error = e.reason
            if e.frame_utime:                 # nothing to publish before a first good pose
                newest = (e, f)
            if self.wall_clock is None or self.cfg.bridge.stamps == "auto":
                self.wall_clock = abs(now_utime() - int(f.stamp_us)) < 60_000_000
            if e.accepted and self.wall_clock:
                self._src_latency.append((now_utime() - int(f.stamp_us)) * 1e-3)
        if newest is not None:
            e, f = newest
            self._publish_pose(e)
            if f.recv_ns:
                self.recv_to_publish_ns.append(time.monotonic_ns() - f.recv_ns)

    def maybe_hold(self) -> None:
        now = time.monotonic()
        if self._last_frame_mono is None or now < self._next_hold or self.est.last is None:
            return
        e = self.est.hold(now - self._last_frame_mono)
        self._publish_pose(e)
        self.held += 1
        self._next_hold = now + self.est.period

    def connect(self) -> bool:
        try:
            self.source.open()
        except SourceError as e:
            self.last_error = str(e)
            log.error("%s; retrying in %g s", e, self.cfg.bridge.retry_s)
            return False
        self.opened = True
        log.info("source %s opened; publishing %s and %s", self.source.describe(),
                 self.cfg.bridge.channel, self.cfg.bridge.status_channel)
        self.last_error = ""
        return True

    def run(self, duration: float | None = None) -> None:
        t_end = None if duration is None else time.monotonic() + duration
        status_period = 1.0 / self.cfg.bridge.status_hz
        next_status = time.monotonic()
        next_connect = time.monotonic()
        while not self.stop.is_set():
            now = time.monotonic()
            if t_end is not None and now >= t_end:
                break
            if now >= next_status:
                self.publish_status()
                next_status += status_period
                if next_status < now:
                    next_status = now + status_period
            if not self.opened:
                if now >= next_connect:
                    if not self.connect():
                        next_connect = time.monotonic() + self.cfg.bridge.retry_s
                    continue
                self.stop.wait(min(0.05, max(0.0, next_status - now)))
                continue
            timeout = max(0.0, min(next_status, self._next_hold if self._last_frame_mono else next_status,
                                   now + 0.05) - now)
            try:
                frames = self.source.read(timeout)
            except SourceError as e:
                self.last_error = str(e)
                log.error("%s; reconnecting in %g s", e, self.cfg.bridge.retry_s)
                self.source.close()
                self.opened = False
                next_connect = time.monotonic() + self.cfg.bridge.retry_s
                continue
            self.handle_frames(frames)
            self.maybe_hold()
            self.log_bad_input()
        self.publish_status()

    def _note_source_input(self) -> None:
        s = self.source.stats
        if s.malformed + s.ignored != self._source_bad:
            self._source_bad = s.malformed + s.ignored
            self.last_rejected = s.last_reason

    def log_bad_input(self, now: float | None = None) -> None:
        """Each kind of bad input once when it first appears; then a summary at most every
        WARN_PERIOD_S while more arrives (a flood of garbage must not flood the log)."""
        c, s = self.est.counters, self.source.stats
        if (len(c.examples), len(s.examples)) != self._n_examples:
            self._n_examples = (len(c.examples), len(s.examples))
            for name, counts in (("estimator", c), ("source", s)):
                for category, example in counts.examples.items():
                    if (name, category) not in self._logged:
                        self._logged.add((name, category))
                        log.warning("%s: %s (counted in MOCAP_STATUS; further ones summarised every %g s)",
                                    category, example, WARN_PERIOD_S)
        now = time.monotonic() if now is None else now
        if now - self._last_warn < WARN_PERIOD_S:
            return
        totals = (c.rejected, s.malformed, s.ignored)
        if totals == self._warned_totals:
            return
        self._last_warn = now
        new = [b - a for a, b in zip(self._warned_totals, totals)]
        self._warned_totals = totals
        log.warning("bad input since the last summary: %d rejected, %d malformed, %d ignored "
                    "(in all: %d frames, %d dropped); last: %s", *new, c.frames, c.dropouts,
                    self.last_rejected or "-")


# -- command line -------------------------------------------------------------------------

def build_config(args) -> MocapConfig:
    cfg = load_config(args.config)
    src = dict(cfg.source)
    if args.source and args.source != src.get("type"):
        src = {"type": args.source}
    for key, value in (("listen", args.listen), ("system_id", args.system_id),
                       ("hostname", args.hostname), ("body", args.body)):
        if value is not None:
            src[key] = value
    cfg.source = src
    if args.rate is not None or args.max_missed is not None:
        kw = {}
        if args.rate is not None:
            kw["rate_hz"] = args.rate
        if args.max_missed is not None:
            kw["max_missed"] = args.max_missed
        # Through the same checks as the configuration file's [estimator] table.
        from dataclasses import asdict
        cfg.estimator = EstimatorConfig.from_dict({**asdict(cfg.estimator), **kw}, "command line")
    return cfg


def run_main(argv) -> int:
    ap = argparse.ArgumentParser(prog="trajlib mocap", description=DESCRIPTION,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=str(DEFAULT_CONFIG),
                    help="mocap configuration (source, calibration, offsets; default %(default)s)")
    ap.add_argument("--source", choices=sorted(REGISTRY), help="override the configured source type")
    ap.add_argument("--listen", help="mavlink: UDP HOST:PORT to listen on (default: the configuration's, "
                                     f"else {MavlinkSourceConfig.listen})")
    ap.add_argument("--system-id", type=int, help="mavlink: accept only this system id (0: any; default: "
                                                  f"the configuration's, else {MavlinkSourceConfig.system_id})")
    ap.add_argument("--hostname", help="motioncapture back ends: the mocap server")
    ap.add_argument("--body", help="rigid-body name to track")
    ap.add_argument("--rate", type=float, help="nominal source rate, Hz (0: measure; default: the "
                                               f"configuration's, else {EstimatorConfig.rate_hz:g})")
    ap.add_argument("--max-missed", type=int,
                    help="valid turns false after this many missed frames "
                         f"(default: the configuration's, else {EstimatorConfig.max_missed})")
    add_rt_priority_option(ap, "hold a pose back")
    ap.add_argument("--duration", type=float, help="stop after this many seconds (tests, benchmarks)")
    args = ap.parse_args(argv)
    set_realtime(args.rt_priority, log)
    cfg = build_config(args)
    src_cfg = dict(cfg.source)
    source = open_source(src_cfg.pop("type"), src_cfg)
    bus = Bus()
    bridge = Bridge(source, cfg, bus)

    def _stop(*_):
        bridge.stop.set()
    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    log.info("config %s, LCM %s", cfg.path, bus.url)
    try:
        bridge.run(args.duration)
    finally:
        source.close()
        c = bridge.est.counters
        log.info("stopped: %d frames, %d published (%d held), %d dropped, %d rejected, %d malformed, "
                 "%d ignored", c.frames, bridge.published, bridge.held, c.dropouts, c.rejected,
                 source.stats.malformed, source.stats.ignored)
    return 0


def calibrate_main(argv) -> int:
    from .calibrate import fit_rigid, load_points, report, write_calibration
    ap = argparse.ArgumentParser(
        prog="trajlib mocap calibrate",
        description="Fit the transform from the mocap frame to the world (terrain) frame from three "
                    "or more markers measured by the mocap system whose terrain positions are known; "
                    "print the residual per point and the RMS; write the [calibration] table of "
                    "--out (the rest of the file is kept). Points file format: docs/mocap.md.")
    ap.add_argument("--points", required=True, help="points file, .toml or .csv")
    ap.add_argument("--out", help="mocap configuration file to write the calibration into")
    ap.add_argument("--yaw-only", action="store_true",
                    help="fit yaw and translation only (the mocap z axis is taken as vertical)")
    args = ap.parse_args(argv)
    M, T, names = load_points(args.points)
    fit = fit_rigid(M, T, yaw_only=args.yaw_only, names=names)
    print(report(fit))
    if args.out:
        write_calibration(args.out, fit, args.yaw_only, source=str(args.points))
        print(f"wrote [calibration] to {args.out}")
    return 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    setup_logging()
    try:
        if argv and argv[0] == "calibrate":
            return calibrate_main(argv[1:])
        if argv and argv[0] == "run":
            argv = argv[1:]
        return run_main(argv)
    except TrajlibError as e:
        print(f"trajlib mocap: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
