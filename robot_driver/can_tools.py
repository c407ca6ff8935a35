"""`trajlib can monitor` and `trajlib can decode FILE`: MIT-mode CAN frames made readable.

Each frame becomes one line: time stamp, id, length, the bytes, and what they mean under
the actuator table (config/actuators.toml): a command to a joint (p, v, kp, kd, t_ff), a
reply from a joint (p, v, torque), a special frame (enter, exit, zero), or "?" for a frame
that is none of these. Values are as on the wire (motor side); --joint-side applies each
actuator's direction and zero offset. Log files are read with python-can's LogReader:
candump -L (.log), Vector ASC (.asc), BLF (.blf), python-can CSV (.csv).
"""

from __future__ import annotations

import argparse
import sys
import time

import can

from common import mit_protocol as mp
from common.config import DEFAULT_ACTUATORS, load_actuators
from common.errors import TrajlibError


def _find(table, can_id: int, channel=None):
    """The actuator with this CAN id (on the bus whose channel matches, when ids repeat)."""
    hits = [a for a in table.actuators if a.can_id == can_id]
    if len(hits) > 1 and channel is not None:
        on = [a for a in hits if str(table.buses[a.bus].channel) == str(channel)]
        hits = on or hits
    return hits[0] if hits else None


def decode_frame(table, arbitration_id: int, data: bytes, *, channel=None, joint_side: bool = False,
                 is_error: bool = False, is_remote: bool = False, is_extended: bool = False) -> dict:
    """What a frame means: {'kind': 'command'|'reply'|'enter'|'exit'|'zero'|'error'|'unknown', ...}."""
    data = bytes(data)
    if is_error:
        return {"kind": "error"}
    if is_remote or is_extended:
        return {"kind": "unknown"}
    if arbitration_id == mp.HOST_ID and len(data) == mp.REPLY_LEN:
        a = _find(table, data[0], channel)
        if a is None:
            return {"kind": "unknown"}
        _, p, v, t = mp.unpack_reply(data, a.ranges)
        if joint_side:
            p, v, t = a.from_motor(p), a.direction * v, a.direction * t
        return {"kind": "reply", "joint": a.name, "can_id": a.can_id, "p": p, "v": v, "t": t}
    a = _find(table, arbitration_id, channel)
    if a is None or len(data) != mp.COMMAND_LEN:
        return {"kind": "unknown"}
    kind = mp.classify(data)
    if kind != "command":
        return {"kind": kind, "joint": a.name, "can_id": a.can_id}
    p, v, kp, kd, t = mp.unpack_command(data, a.ranges)
    if joint_side:
        p, v, t = a.from_motor(p), a.direction * v, a.direction * t
    return {"kind": "command", "joint": a.name, "can_id": a.can_id, "p": p, "v": v, "kp": kp, "kd": kd, "t": t}


def format_decoded(d: dict) -> str:
    k = d["kind"]
    if k == "command":
        return (f"cmd   {d['joint']:<22} p={d['p']:+8.4f} v={d['v']:+7.3f} kp={d['kp']:7.3f} "
                f"kd={d['kd']:6.3f} t_ff={d['t']:+7.4f}")
    if k == "reply":
        return f"reply {d['joint']:<22} p={d['p']:+8.4f} v={d['v']:+7.3f} torque={d['t']:+7.4f}"
    if k in ("enter", "exit", "zero"):
        return {"enter": "ENTER MOTOR MODE", "exit": "EXIT MOTOR MODE", "zero": "SET ZERO"}[k] + f"  {d['joint']}"
    if k == "error":
        return "ERROR FRAME"
    return "?"


def format_message(table, msg: can.Message, joint_side: bool = False) -> str:
    d = decode_frame(table, msg.arbitration_id, msg.data, channel=msg.channel, joint_side=joint_side,
                     is_error=msg.is_error_frame, is_remote=msg.is_remote_frame, is_extended=msg.is_extended_id)
    ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    raw = bytes(msg.data).hex(" ")
    return f"{msg.timestamp:17.6f}  {ident}  [{len(msg.data)}]  {raw:<23}  {format_decoded(d)}"


def _table(args):
    table = load_actuators(args.actuators)
    if getattr(args, "can_interface", None) or getattr(args, "can_channel", None) or getattr(args, "can_port", None):
        table = table.with_bus(args.can_interface, args.can_channel, args.can_port)
    return table


def cmd_decode(args, out) -> int:
    table = _table(args)
    try:
        reader = can.LogReader(args.file)
    except (OSError, ValueError) as e:
        raise TrajlibError(f"cannot read CAN log {args.file}: {e} "
                           "(formats: candump -L .log, .asc, .blf, .csv)") from None
    n = 0
    for msg in reader:
        print(format_message(table, msg, args.joint_side), file=out)
        n += 1
        if args.count and n >= args.count:
            break
    print(f"# {n} frames", file=out)
    return 0


def cmd_monitor(args, out) -> int:
    table = _table(args)
    buses = []
    seen = set()
    for b in table.buses.values():
        key = (b.interface, b.channel, b.port)
        if key not in seen:
            seen.add(key)
            buses.append(b.open())    # ConfigError naming interface and channel when it cannot open
    n = 0
    t_end = None if args.duration is None else time.monotonic() + args.duration
    try:
        while t_end is None or time.monotonic() < t_end:
            for bus in buses:
                try:
                    msg = bus.recv(0.02)
                except can.CanError as e:
                    print(f"# receive error: {e}", file=out)
                    continue
                if msg is None:
                    continue
                print(format_message(table, msg, args.joint_side), file=out, flush=True)
                n += 1
                if args.count and n >= args.count:
                    return 0
    except KeyboardInterrupt:
        pass
    finally:
        for bus in buses:
            bus.shutdown()
        print(f"# {n} frames", file=out, flush=True)
    return 0


def build_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--actuators", default=str(DEFAULT_ACTUATORS), metavar="PATH",
                        help="actuator table that names ids and gives value ranges (default config/actuators.toml)")
    common.add_argument("--joint-side", action="store_true",
                        help="apply direction and zero offset (joint angles instead of motor angles)")
    common.add_argument("--count", type=int, default=0, help="stop after this many frames")
    ap = argparse.ArgumentParser(prog="trajlib can", description=__doc__.split("\n\n")[0] + " Frame layout: "
                                 "docs/protocols.md.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser("monitor", parents=[common], help="decode the live bus (Ctrl-C to stop)")
    m.add_argument("--can-interface", help="override the interface of every bus")
    m.add_argument("--can-channel", help="override the channel of every bus")
    m.add_argument("--can-port", type=int, help="override the udp_multicast port")
    m.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    d = sub.add_parser("decode", parents=[common],
                       help="decode a python-can log file (candump .log, .asc, .blf, .csv)")
    d.add_argument("file")
    return ap


def main(argv=None, out=None) -> int:
    out = sys.stdout if out is None else out
    args = build_parser().parse_args(argv)
    try:
        return cmd_monitor(args, out) if args.cmd == "monitor" else cmd_decode(args, out)
    except TrajlibError as e:
        print(f"trajlib can: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
