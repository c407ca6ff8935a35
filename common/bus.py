"""LCM helper: typed publish and subscribe, decode failures counted, never fatal.

The URL comes from LCM_DEFAULT_URL, or DESIGN.md's default (multicast with ttl 0, so that
nothing leaves this machine). Tests give each process its own port through that variable.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import Counter
from dataclasses import dataclass

import lcm

DEFAULT_URL = "udpm://239.255.76.67:7667?ttl=0"

log = logging.getLogger(__name__)


# A PLAN is hundreds of kilobytes of UDP fragments: with the kernel's default socket buffer
# (about 200 kB) a reader that is a few milliseconds late loses one, and with it the message.
RECV_BUF_SIZE = 4 * 1024 * 1024


def lcm_url(url: str | None = None) -> str:
    """The LCM URL to open: the one given, else LCM_DEFAULT_URL, else DESIGN.md's default;
    a udpm URL without recv_buf_size gets RECV_BUF_SIZE (the kernel caps it at
    net.core.rmem_max)."""
    url = url or os.environ.get("LCM_DEFAULT_URL") or DEFAULT_URL
    if url.startswith("udpm://") and "recv_buf_size=" not in url:
        url += ("&" if "?" in url else "?") + f"recv_buf_size={RECV_BUF_SIZE}"
    return url


def free_udp_port() -> int:
    """A UDP port nobody uses now on loopback: private LCM, CAN and MAVLink ports for a run."""
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def now_utime() -> int:
    """Wall-clock microseconds, the time stamp on the wire."""
    return time.time_ns() // 1000


class Bus:
    """One LCM instance with typed subscriptions.

    A subscription decodes with the type's `decode`; a message that fails to decode is
    counted in `decode_errors[channel]` and logged (once per channel per 5 s), and the
    handler is not called.
    """

    def __init__(self, url: str | None = None):
        self.url = lcm_url(url)
        try:
            self.lc = lcm.LCM(self.url)
        except Exception as e:  # lcm raises RuntimeError / IOError with a terse message
            raise OSError(f"cannot open LCM at {self.url}: {e} "
                          "(as root, run scripts/route-multicast.sh to route multicast via loopback)") from e
        self.decode_errors: Counter = Counter()
        self.received: Counter = Counter()
        self._last_warn: dict = {}
        self._thread = None
        self._stop = threading.Event()

    def publish(self, channel: str, msg) -> None:
        self.lc.publish(channel, msg.encode())

    def subscribe(self, channel: str, msg_type, handler):
        """Call handler(msg, channel) for each message of msg_type on channel."""
        def _raw(ch, data):
            try:
                msg = msg_type.decode(data)
            except Exception as e:
                self.decode_errors[ch] += 1
                t = time.monotonic()
                if t - self._last_warn.get(ch, -1e9) > 5.0:
                    self._last_warn[ch] = t
                    log.warning("%s: message failed to decode as %s (%s); %d so far",
                                ch, msg_type.__name__, e, self.decode_errors[ch])
                return
            self.received[ch] += 1
            handler(msg, ch)
        return self.lc.subscribe(channel, _raw)

    def unsubscribe(self, subscription) -> None:
        self.lc.unsubscribe(subscription)

    def handle(self, timeout_s: float = 0.0) -> bool:
        """Dispatch at most one message; True if one was handled."""
        return self.lc.handle_timeout(max(0, int(timeout_s * 1000))) > 0

    def drain(self, max_messages: int = 1000) -> int:
        """Dispatch whatever is waiting, without blocking."""
        n = 0
        while n < max_messages and self.lc.handle_timeout(0) > 0:
            n += 1
        return n

    def fileno(self) -> int:
        return self.lc.fileno()

    def start(self) -> "Bus":
        """Dispatch messages in a background thread (handlers run in that thread)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"lcm:{self.url}", daemon=True)
            self._thread.start()
        return self

    def _run(self):
        while not self._stop.is_set():
            try:
                self.lc.handle_timeout(50)
            except Exception:
                log.exception("LCM handler raised")

    def close(self):
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None


@dataclass
class Stamped:
    msg: object
    recv_monotonic: float
    count: int


class Latest:
    """Keeps the latest message of a channel and when it arrived (monotonic clock).

    Staleness checks in the process shells use `age()`; the functional cores get the
    message and its age as plain values.
    """

    def __init__(self, bus: Bus, channel: str, msg_type, clock=time.monotonic):
        self._lock = threading.Lock()
        self._value: Stamped | None = None
        self._clock = clock
        self.count = 0
        bus.subscribe(channel, msg_type, self._on)

    def _on(self, msg, _channel):
        with self._lock:
            self.count += 1
            self._value = Stamped(msg, self._clock(), self.count)

    def get(self) -> Stamped | None:
        with self._lock:
            return self._value

    def age(self) -> float:
        v = self.get()
        return float("inf") if v is None else self._clock() - v.recv_monotonic

    def wait_for(self, predicate, timeout: float, period: float = 0.05) -> Stamped | None:
        """The latest message once `predicate(msg)` holds for it, looked at every `period`
        seconds; None when `timeout` passes first."""
        end = self._clock() + timeout
        while True:
            v = self.get()
            if v is not None and predicate(v.msg):
                return v
            if self._clock() >= end:
                return None
            time.sleep(period)
