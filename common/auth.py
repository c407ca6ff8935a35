"""Shared-key authentication of commands: HMAC-SHA256 over the encoded LCM message.

LCM has no authentication: anything on the network can publish JOINT_COMMAND or release
an ESTOP. With a key file given to the executor, the driver and the teleop tool, senders
sign and the driver accepts only signed, fresh commands (docs/protocols.md, "Authenticated
commands", has the threat model). Without a key nothing changes: loopback by default.

A signed message carries `auth_seq` (strictly rising per sender, started from the wall
clock in microseconds so that a restarted sender continues above its last number) and
`mac` = HMAC-SHA256(key, channel name + the message encoded with mac_len 0 and mac empty).
The channel is inside the MAC so that a signed ESTOP cannot be replayed on another channel,
and the time stamp (`utime`) is inside it so that the receiver's age bound is authenticated.
"""

from __future__ import annotations

import copy
import hashlib
import hmac
import os
import stat
from pathlib import Path

from .bus import now_utime
from .errors import ConfigError

MAC_LEN = 32                 # bytes of HMAC-SHA256
MIN_KEY_BYTES = 16           # 128 bits: shorter keys are refused as typing errors


def parse_key(text: str, source: str = "key") -> bytes:
    """The key from its file's text: hexadecimal, at least MIN_KEY_BYTES bytes."""
    s = "".join(text.split())
    try:
        key = bytes.fromhex(s)
    except ValueError:
        raise ConfigError(f"{source}: not a hexadecimal key (make one with "
                          f"`python -c 'import secrets; print(secrets.token_hex(32))' > FILE`)") from None
    if len(key) < MIN_KEY_BYTES:
        raise ConfigError(f"{source}: key of {len(key)} bytes, at least {MIN_KEY_BYTES} needed")
    return key


def load_key(path) -> bytes:
    """Read a key file; refuse one that others than its owner may read (as ssh does)."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: key file not found") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the key file: {e}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(f"{path}: key file readable by others (mode {stat.S_IMODE(mode):o}); "
                          f"chmod 600 {path}")
    return parse_key(text, str(path))


def write_key(path, key: bytes | None = None) -> bytes:
    """A new random key (or `key`) written as hex to `path`, mode 600; returns the key."""
    key = os.urandom(32) if key is None else key
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(key.hex() + "\n")
    os.chmod(path, 0o600)
    return key


def mac_of(key: bytes, channel: str, msg) -> bytes:
    """HMAC-SHA256 of `msg` as sent on `channel`, computed with its MAC fields emptied."""
    bare = copy.copy(msg)
    bare.mac_len, bare.mac = 0, b""
    return hmac.new(key, channel.encode() + b"\0" + bare.encode(), hashlib.sha256).digest()


class Signer:
    """Signs the messages one sender publishes: a rising auth_seq and the MAC."""

    def __init__(self, key: bytes, clock_utime=now_utime):
        self.key = key
        self._clock = clock_utime
        self.seq = 0

    def sign(self, channel: str, msg):
        """Set msg.auth_seq, mac_len and mac in place; returns msg."""
        self.seq = max(self.seq + 1, self._clock())
        msg.auth_seq = self.seq
        msg.mac = mac_of(self.key, channel, msg)
        msg.mac_len = MAC_LEN
        return msg


class Verifier:
    """Checks signed messages of one channel: the MAC, then a sequence above the last
    accepted one. Freshness of the time stamp is the receiver's own check (it has the
    clock); `accept` records a message once the receiver has acted on it."""

    def __init__(self, key: bytes, channel: str):
        self.key = key
        self.channel = channel
        self.last_seq = 0

    def check(self, msg) -> str | None:
        """None for an authentic message not seen before, else "unauthenticated: ..." or
        "replayed: ..." (the part before the colon is what the receiver counts by)."""
        if msg.mac_len != MAC_LEN or len(msg.mac) != MAC_LEN:
            return f"unauthenticated: no MAC ({msg.mac_len} bytes, expected {MAC_LEN})"
        if not hmac.compare_digest(mac_of(self.key, self.channel, msg), bytes(msg.mac)):
            return "unauthenticated: wrong MAC (another key, or the message was altered)"
        if msg.auth_seq <= self.last_seq:
            return f"replayed: auth_seq {msg.auth_seq} not above the last accepted {self.last_seq}"
        return None

    def accept(self, msg) -> None:
        self.last_seq = max(self.last_seq, msg.auth_seq)


def signer_from_file(path) -> Signer | None:
    """A Signer for the key in `path`, or None when no path (or "", as a launch file's
    empty variable gives) is given: no authentication."""
    return Signer(load_key(path)) if path else None
