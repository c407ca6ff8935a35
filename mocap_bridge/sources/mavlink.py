"""MAVLink source: ATT_POS_MOCAP and VISION_POSITION_ESTIMATE over UDP (pymavlink).

The simulator (sim_bridge) and mocap computers that forward poses send these messages to
a UDP port; the bridge listens there (common.config.DEFAULT_MAVLINK by default). Poses are NED in the
mocap system's frame, quaternion (w, x, y, z); VISION_POSITION_ESTIMATE carries roll, pitch,
yaw instead (converted here). Each datagram is parsed on its own, so a truncated packet
cannot swallow the start of the next one.

Configuration ([source] table): mocap_bridge.config.MavlinkSourceConfig (listen, system_id,
component_id, messages, body).
"""

from __future__ import annotations

import math
import os
import select
import socket
import time

os.environ.setdefault("MAVLINK20", "1")   # before pymavlink: DESIGN.md, Motion capture

import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from common.config import parse_hostport  # noqa: E402
from common.frames import quat_from_rpy  # noqa: E402

from ..config import MavlinkSourceConfig  # noqa: E402
from . import PoseSource, SourceError, SourceFrame  # noqa: E402


class MavlinkSource(PoseSource):
    kind = "mavlink"

    def __init__(self, kind: str = "mavlink", cfg: dict | None = None):
        super().__init__()
        c = MavlinkSourceConfig.from_table(dict(cfg or {}))
        self.host, self.port = parse_hostport(c.listen, "mavlink listen address", allow_zero_port=True)
        self.system_id = c.system_id
        self.component_id = c.component_id
        self.messages = c.messages
        self.body_name = c.body
        self.sock: socket.socket | None = None
        self.packets = 0

    def describe(self) -> str:
        sysid = "any system" if self.system_id == 0 else f"system {self.system_id}"
        return f"mavlink udp {self.host}:{self.port} ({sysid})"

    @property
    def address(self) -> tuple[str, int]:
        """Where the socket listens (the real port when configured as 0)."""
        return self.sock.getsockname() if self.sock else (self.host, self.port)

    def open(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            s.bind((self.host, self.port))
        except OSError as e:
            s.close()
            self.stats.count("errors", "cannot listen", f"cannot listen on udp {self.host}:{self.port}: {e}")
            raise SourceError(f"mavlink source: cannot listen on udp {self.host}:{self.port}: {e}") from e
        s.setblocking(False)
        self.sock = s
        self.connected = True

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None
        super().close()

    def read(self, timeout: float) -> list[SourceFrame]:
        if self.sock is None:
            raise SourceError("mavlink source: read before open")
        ready, _, _ = select.select([self.sock], [], [], max(0.0, timeout))
        frames: list[SourceFrame] = []
        if not ready:
            return frames
        for _ in range(512):               # drain what is waiting, bounded
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                break
            except OSError as e:
                raise SourceError(f"{self.describe()}: receive failed: {e}") from e
            recv_ns = time.monotonic_ns()
            self.packets += 1
            frames.extend(self.decode_datagram(data, recv_ns))
        return frames

    def decode_datagram(self, data: bytes, recv_ns: int = 0) -> list[SourceFrame]:
        """Frames in one datagram; bad bytes and foreign messages only counted."""
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception as e:            # pymavlink raises several types on bad input
            self.stats.count("malformed", "undecodable MAVLink datagram",
                             f"undecodable MAVLink datagram ({type(e).__name__}: {e})")
            return []
        out, bad = [], None
        for m in msgs:
            kind = m.get_type()
            if kind == "BAD_DATA":
                bad = bad or ("bad MAVLink data", f"bad MAVLink data ({m.reason})")
                continue
            if kind not in self.messages:
                self.stats.count("ignored", "MAVLink message of another type", f"MAVLink {kind} ignored")
                continue
            sysid, compid = m.get_srcSystem(), m.get_srcComponent()
            if (self.system_id and sysid != self.system_id) or (self.component_id and compid != self.component_id):
                self.stats.count("ignored", "MAVLink message from another system or component",
                                 f"{kind} from system {sysid} component {compid} ignored "
                                 f"(listening to system {self.system_id or 'any'}, "
                                 f"component {self.component_id or 'any'})")
                continue
            if kind == "ATT_POS_MOCAP":
                stamp, quat = int(m.time_usec), np.array(m.q, float)
            elif all(math.isfinite(v) for v in (m.roll, m.pitch, m.yaw)):
                stamp, quat = int(m.usec), quat_from_rpy(m.roll, m.pitch, m.yaw)
            else:             # the estimator rejects it as non-finite, and counts it
                stamp, quat = int(m.usec), np.full(4, np.nan)
            if stamp == 0:   # sender without a clock: stamp on arrival
                stamp = time.time_ns() // 1000
            out.append(SourceFrame(stamp, np.array([m.x, m.y, m.z], float), quat,
                                   self.body_name, "ned", recv_ns))
        left = parser.buf_len()
        if left > 0:
            bad = bad or ("truncated MAVLink packet", f"truncated MAVLink packet ({left} bytes left over)")
        if bad:   # one count per datagram, however many bytes were bad
            self.stats.count("malformed", *bad)
        return out
