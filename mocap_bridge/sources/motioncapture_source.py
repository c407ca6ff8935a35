"""Vicon, OptiTrack, Qualisys, VRPN and mock through IMRCLab's libmotioncapture.

The `motioncapture` package is used as it is: `motioncapture.connect(type, cfg)`, then
`waitForNextFrame()` and `rigidBodies[name]` (position, rotation w/x/y/z) in the system's
z-up frame. Its calls hold the GIL and some never return when no server answers (the Vicon
and OptiTrack back ends block in connect), so the package runs in a small worker process
that writes one JSON line per frame; the bridge can then time out, say which host did not
answer, kill the worker and retry, without freezing.

Configuration ([source] table): mocap_bridge.config.MotionCaptureSourceConfig (type,
hostname, body, connect_timeout, stall_timeout); any other key is passed to
motioncapture.connect as a string (port, rigid_bodies for mock, ...). The package exposes
no frame time stamp, so frames are stamped with the worker's wall clock when
waitForNextFrame returns.
"""

from __future__ import annotations

import json
import logging
import os
import select
import subprocess
import sys
import time

import numpy as np

from ..config import MotionCaptureSourceConfig
from . import PoseSource, SourceError, SourceFrame

log = logging.getLogger(__name__)


class MotionCaptureSource(PoseSource):
    def __init__(self, kind: str, cfg: dict | None = None):
        super().__init__()
        c = MotionCaptureSourceConfig.from_table(kind, dict(cfg or {}))
        self.kind = kind
        self.body_name = c.body
        self.connect_timeout = c.connect_timeout
        self.stall_timeout = c.stall_timeout
        self.hostname = c.hostname
        self.mc_cfg = {k: _as_str(v) for k, v in c.extra.items()}
        if self.hostname:
            self.mc_cfg["hostname"] = self.hostname
        self.proc: subprocess.Popen | None = None
        self._buf = b""
        self._last_frame = 0.0
        self._connect_deadline = 0.0
        self.tracked_names: list[str] = []

    def describe(self) -> str:
        where = f" at {self.hostname}" if self.hostname else ""
        return f"motioncapture {self.kind}{where} (rigid body {self.body_name or '<first>'!r})"

    def open(self) -> None:
        """Start the worker. It connects in the background: read() reports the outcome
        (SourceError after connect_timeout), so the bridge keeps publishing its status."""
        self.close()
        cmd = [sys.executable, "-m", "mocap_bridge.sources.motioncapture_source",
               self.kind, json.dumps(self.mc_cfg), self.body_name]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     stdin=subprocess.DEVNULL, env=dict(os.environ))
        self._connect_deadline = time.monotonic() + self.connect_timeout

    def wait_connected(self, timeout: float | None = None) -> None:
        """Block until connected (SourceError if it fails or time runs out)."""
        timeout = self.connect_timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        while not self.connected:
            self.read(min(0.05, max(0.0, deadline - time.monotonic())))
            if not self.connected and time.monotonic() > deadline:
                self._fail(f"cannot connect: no answer within {timeout:g} s")

    def read(self, timeout: float) -> list[SourceFrame]:
        if self.proc is None:
            raise SourceError(f"{self.describe()}: read before open")
        frames = []
        for msg in self._lines(timeout):
            if "error" in msg:
                self._fail(msg["error"] if self.connected else f"cannot connect: {msg['error']}")
            if msg.get("connected"):
                self.connected = True
                self._last_frame = time.monotonic()
                continue
            if "t" not in msg:
                continue
            self._last_frame = time.monotonic()
            recv_ns = time.monotonic_ns()
            pose = msg.get("pose")
            self.tracked_names = msg.get("names", self.tracked_names)
            if pose is None:
                frames.append(SourceFrame(int(msg["t"]), np.full(3, np.nan), np.full(4, np.nan),
                                          self.body_name, "zup", recv_ns, True,
                                          error=f"rigid body {self.body_name!r} not tracked "
                                                f"(tracked: {', '.join(self.tracked_names) or 'none'})"))
                continue
            try:
                frame = SourceFrame(int(msg["t"]), np.array(pose[:3], float), np.array(pose[3:], float),
                                    str(msg.get("name", self.body_name)), "zup", recv_ns, True)
            except (TypeError, ValueError):
                self.stats.count("malformed", "unreadable line from the motioncapture worker")
                continue
            frames.append(frame)
        if not self.connected:
            if time.monotonic() > self._connect_deadline:
                self._fail(f"cannot connect: no answer within {self.connect_timeout:g} s "
                           "(is the motion-capture server running and reachable?)")
        elif time.monotonic() - self._last_frame > self.stall_timeout:
            self._fail(f"no frame for {self.stall_timeout:g} s")
        return frames

    def close(self) -> None:
        if self.proc is not None:
            if self.proc.poll() is None:
                self.proc.kill()
            try:
                self.proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                pass
            for f in (self.proc.stdout, self.proc.stderr):
                f.close()
            self.proc = None
        self._buf = b""
        super().close()

    def _fail(self, what: str):
        stderr = ""
        if self.proc is not None and self.proc.poll() is not None:
            stderr = self.proc.stderr.read().decode(errors="replace").strip().splitlines()[-1:]
            stderr = f" [{stderr[0]}]" if stderr else ""
        self.close()
        text = f"{self.describe()}: {what}{stderr}"
        self.stats.count("errors", "source failed", text)
        raise SourceError(text)

    def _lines(self, timeout: float):
        """Decoded JSON lines from the worker that arrive within timeout."""
        out = []
        fd = self.proc.stdout.fileno()
        ready, _, _ = select.select([fd], [], [], max(0.0, timeout))
        while ready:
            chunk = os.read(fd, 65536)
            if not chunk:
                code = self.proc.wait()
                self._fail(f"motioncapture worker exited with code {code}")
            self._buf += chunk
            ready, _, _ = select.select([fd], [], [], 0)
        *lines, self._buf = self._buf.split(b"\n")
        for line in lines:
            try:
                out.append(json.loads(line))
            except ValueError:
                self.stats.count("malformed", "unreadable line from the motioncapture worker")
        return out


def _as_str(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def worker(kind: str, cfg: dict, body: str) -> int:
    """The worker process: connect, then one JSON line per frame on stdout."""
    import motioncapture

    def emit(obj):
        sys.stdout.write(json.dumps(obj) + "\n")
        sys.stdout.flush()

    try:
        mc = motioncapture.connect(kind, cfg)
    except Exception as e:
        emit({"error": str(e)})
        return 1
    emit({"connected": True})
    names_sent = 0.0
    last = 0.0
    while True:
        try:
            mc.waitForNextFrame()
            bodies = mc.rigidBodies
        except Exception as e:
            emit({"error": f"waitForNextFrame failed: {e}"})
            return 1
        t_us = time.time_ns() // 1000
        name = body or next(iter(sorted(bodies)), "")
        msg = {"t": t_us, "name": name, "pose": None}
        rb = bodies.get(name)
        if rb is not None:
            p, q = rb.position, rb.rotation
            msg["pose"] = [float(p[0]), float(p[1]), float(p[2]),
                           float(q.w), float(q.x), float(q.y), float(q.z)]
        now = time.monotonic()
        if rb is None:
            if now - last < 0.005:    # some back ends spin without a server: bound the output
                time.sleep(0.005)
                continue
            if now - names_sent > 1.0:
                msg["names"] = sorted(bodies)
                names_sent = now
        last = now
        emit(msg)


if __name__ == "__main__":
    try:
        raise SystemExit(worker(sys.argv[1], json.loads(sys.argv[2]), sys.argv[3]))
    except (BrokenPipeError, KeyboardInterrupt):
        raise SystemExit(0)
