"""A python-can bus for the simulator's side of a udp_multicast CAN network, read in batches.

`BatchUdpMulticastBus` is a `can.BusABC` (send, recv, fileno, shutdown) that speaks the wire
format of python-can's own `udp_multicast` interface (one msgpack datagram per frame, made
and read by `can.interfaces.udp_multicast.utils.pack_message` / `unpack_message`), so the
driver's and the tools' python-can buses hear it and it hears them. On top of the
interface it offers what the simulator's loop needs between two physics steps, without a
receive thread or a `can.Message` per frame:

- `read_frames(out, limit)`: the datagrams that have arrived, read dry without blocking, as
  (bus name, arbitration id, data, extended, remote, error) tuples;
- `send_reply(data)`: a standard-id data frame to the host id 0.

At 1200 frames a second of sim time, and with every reply heard back on the multicast
loopback, the per-frame machinery of python-can's recv (select, recvmsg, time stamp, a
Message) costs more than the physics; replies are therefore packed once by
`pack_message` around a marker and then built by concatenation, and replies heard back
are recognised by the same prefix and suffix without decoding.
"""

from __future__ import annotations

import ipaddress
import select
import socket
import struct

import can
from can.interfaces.udp_multicast.utils import pack_message, unpack_message

from common.errors import ConfigError
from common.mit_protocol import HOST_ID, REPLY_LEN

MAX_DATAGRAM = 4096
INTERFACE = "trajlib_udp_multicast"     # the name pyproject.toml registers for can.Bus


class BatchUdpMulticastBus(can.BusABC):
    """IPv4 udp_multicast bus (python-can's wire format), CAN 2.0 frames only."""

    def __init__(self, channel: str, port: int, hop_limit: int = 0, name: str = "main", **kwargs):
        self.name = name
        self._dest = (channel, int(port))
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, struct.pack("@I", hop_limit))
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if hasattr(socket, "SO_REUSEPORT"):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            sock.bind(("", int(port)))
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                            socket.inet_aton(channel) + struct.pack("@I", socket.INADDR_ANY))
            sock.setblocking(False)
        except OSError as e:
            sock.close()
            raise can.CanInitializationError(
                f"udp_multicast {channel}:{port}: cannot open the socket: {e}") from e
        self._sock = sock
        self.channel_info = f"udp_multicast {channel}:{port} (batch reads)"
        marker = bytes([0xA5, 0x5A, 0xC3, 0x3C, 0x96, 0x69])
        packed = pack_message(can.Message(arbitration_id=HOST_ID, data=marker, is_extended_id=False,
                                          timestamp=0.0))
        i = packed.find(marker)
        if i > 0 and packed.count(marker) == 1:
            self._reply = (packed[:i], packed[i + len(marker):], len(packed))
        else:            # a wire format where data is not one contiguous field: pack each reply
            self._reply = None
        self._host_frame = (name, HOST_ID, b"", False, False, False)
        super().__init__(channel=channel, **kwargs)

    # -- can.BusABC ------------------------------------------------------------------

    def _recv_internal(self, timeout):
        if timeout is None or timeout > 0:
            ready, _, _ = select.select([self._sock], [], [], timeout)
            if not ready:
                return None, False
        try:
            raw = self._sock.recv(MAX_DATAGRAM)
        except (BlockingIOError, InterruptedError):
            return None, False
        try:
            msg = unpack_message(raw, check=True)
        except Exception as e:
            raise can.CanOperationError(f"could not unpack a received datagram: {e}") from e
        return (None if msg.is_fd else msg), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.is_fd:
            raise can.CanOperationError("CAN FD frames are not supported on this bus")
        self._sendto(pack_message(msg))

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        self._sock.close()

    # -- the simulator's batch path ------------------------------------------------------

    def read_frames(self, out: list, limit: int) -> int:
        """Append up to `limit` frames that have arrived, as (bus, id, data, ext, rtr, err);
        the number of datagrams read. A datagram that is not a python-can frame is appended
        as an error frame (id -1), so the caller counts it as malformed."""
        recv, name, n = self._sock.recv, self.name, 0
        reply, host = self._reply, self._host_frame
        while n < limit:
            try:
                raw = recv(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            n += 1
            if reply is not None and len(raw) == reply[2] and raw.startswith(reply[0]) \
                    and raw.endswith(reply[1]):
                out.append(host)          # a reply to the host: counted and ignored by the core
                continue
            try:
                m = unpack_message(raw)
            except Exception:
                out.append((name, -1, b"", False, False, True))
                continue
            if not m.is_fd:               # what python-can's udp_multicast does with fd=False
                out.append((name, m.arbitration_id, bytes(m.data), m.is_extended_id,
                            m.is_remote_frame, m.is_error_frame))
        return n

    def send_reply(self, data: bytes) -> None:
        """A reply (standard id 0) with these data bytes."""
        if self._reply is not None and len(data) == REPLY_LEN:
            self._sendto(self._reply[0] + data + self._reply[1])
        else:
            self.send(can.Message(arbitration_id=HOST_ID, data=data, is_extended_id=False))

    def _sendto(self, datagram: bytes) -> None:
        try:
            self._sock.sendto(datagram, self._dest)
        except BlockingIOError as e:
            raise can.CanOperationError("send buffer full: frame not sent") from e
        except OSError as e:
            raise can.CanOperationError(f"send failed: {e}") from e


def open_batch_bus(name: str, bus_config):
    """The simulator's bus for one bus of the actuator table: BatchUdpMulticastBus for a
    udp_multicast bus, None for any other interface (the shell then reads python-can's bus)."""
    if bus_config.interface != "udp_multicast":
        return None
    try:
        if ipaddress.ip_address(bus_config.channel).version != 4:
            return None
    except ValueError:
        return None
    try:
        return can.Bus(interface=INTERFACE, channel=bus_config.channel, port=bus_config.port,
                       hop_limit=0, name=name)
    except can.CanError as e:
        raise ConfigError(f"cannot open CAN bus '{name}' (udp_multicast {bus_config.channel}:"
                          f"{bus_config.port}): {e}") from e
