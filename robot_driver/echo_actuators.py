"""Echo actuators: a minimal stand-in for the 12 MIT-mode actuators on a python-can bus.

Not a simulator (that is sim_bridge): each actuator answers every frame sent to its id with
a reply, as the firmware does, and its position jumps to the commanded p_des when kp > 0.
It records what it received (with the bus time stamps) and can be told to fall silent,
which is what the driver's process tests and `trajlib bench driver --echo` need.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import can

from common import mit_protocol as mp


@dataclass
class Received:
    timestamp: float      # bus time stamp (wall clock, s)
    can_id: int
    kind: str             # "command", "enter", "exit", "zero"
    values: tuple         # (p, v, kp, kd, t) for commands, () otherwise


class EchoActuators:
    def __init__(self, table, bus: can.BusABC):
        self.table = table
        self.bus = bus
        self.by_id = {a.can_id: a for a in table.actuators}
        self.p = {a.can_id: 0.0 for a in table.actuators}
        self.enabled = {a.can_id: False for a in table.actuators}
        self.silent = set()           # CAN ids that do not reply
        self.log: list[Received] = []
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="echo-actuators", daemon=True)

    def start(self) -> "EchoActuators":
        self._thread.start()
        return self

    def close(self):
        """Stop answering and shut the bus down (the bus is the echo's from here on)."""
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.bus.shutdown()

    def _run(self):
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(0.05)
            except can.CanError:
                continue
            if msg is None or msg.arbitration_id not in self.by_id or len(msg.data) != 8:
                continue
            a = self.by_id[msg.arbitration_id]
            data = bytes(msg.data)
            kind = mp.classify(data)
            values = ()
            if kind == "command":
                values = mp.unpack_command(data, a.ranges)
                if self.enabled[a.can_id] and values[2] > 0:
                    self.p[a.can_id] = values[0]
            elif kind == "enter":
                self.enabled[a.can_id] = True
            elif kind == "exit":
                self.enabled[a.can_id] = False
            elif kind == "zero":
                self.p[a.can_id] = 0.0
            with self.lock:
                self.log.append(Received(msg.timestamp, a.can_id, kind, values))
            if a.can_id in self.silent:
                continue
            reply = mp.pack_reply(a.can_id, self.p[a.can_id], 0.0, 0.0, a.ranges)
            try:
                self.bus.send(can.Message(arbitration_id=mp.HOST_ID, data=reply, is_extended_id=False))
            except can.CanError:
                pass

    def received(self) -> list:
        with self.lock:
            return list(self.log)
