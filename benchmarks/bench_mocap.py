"""Mocap bridge latency: UDP receive -> LCM publish, and sender -> LCM subscriber.

`trajlib bench mocap [--frames N] [--rate HZ]`. A pymavlink sender sends ATT_POS_MOCAP
frames at the given rate over real UDP on loopback, stamped with its wall clock.

- in-process: the bridge (`mocap_bridge.__main__.Bridge`, the same loop the process runs)
  in a thread; latency from the socket read (monotonic clock right after recv) to the
  return of lcm.publish, per frame.
- process: `python -m mocap_bridge` as a subprocess; latency from the sender's
  sendto to the BODY_POSE arriving at a subscriber in this process (two loopback hops and
  the subscriber's own wake-up included: an upper bound on what a consumer sees).
- core: `Estimator.update` alone (NED -> world through common.frames, checks, velocity
  fit) per frame, and the simulator's side, `MocapFrame.world_to_ned`, per sample.

Each run uses its own LCM port and UDP port, so it never hears a running stack.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from common.bus import Bus  # noqa: E402
from common.frames import MocapFrame, Pose, quat_from_rpy  # noqa: E402
from lcmtypes import body_pose_t  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _send(port: int, n: int, rate: float, sent: dict | None = None, until=None):
    frame = MocapFrame(Pose.from_xyz_yaw(2.0, 1.0, 0.0, np.pi / 2))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    period = 1.0 / rate
    t0 = time.monotonic()
    t0_us = time.time_ns() // 1000
    for k in range(n):
        if until is not None and until():
            break
        w = Pose(np.array([1.0 + 0.001 * k, 2.0, 0.15]), quat_from_rpy(0.0, 0.0, 0.001 * k))
        ned = frame.world_to_ned(w)
        stamp = t0_us + int(k * period * 1e6)   # the exposure schedule, as a mocap system stamps
        data = mav.att_pos_mocap_encode(stamp, [float(v) for v in ned.quat], *map(float, ned.pos)).pack(mav)
        if sent is not None:
            sent[stamp] = time.monotonic_ns()
        sock.sendto(data, ("127.0.0.1", port))
        delay = t0 + (k + 1) * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    sock.close()


def run_in_process(n: int, rate: float) -> np.ndarray:
    from mocap_bridge.__main__ import Bridge
    from mocap_bridge.config import load_config
    from mocap_bridge.sources import open_source

    port = _free_port()
    cfg = load_config(REPO / "config" / "mocap_sim.toml")
    bus = Bus(f"udpm://239.255.76.67:{_free_port()}?ttl=0")
    src = open_source("mavlink", {"listen": f"127.0.0.1:{port}"})
    bridge = Bridge(src, cfg, bus)
    th = threading.Thread(target=bridge.run, daemon=True)
    th.start()
    time.sleep(0.2)
    # the sender in its own process, so that it does not share the bridge's GIL
    subprocess.run([sys.executable, "-m", "benchmarks.bench_mocap", "--send", str(port),
                    "--frames", str(n), "--rate", str(rate)], cwd=REPO, check=True,
                   env=dict(os.environ, PYTHONPATH=str(REPO)))
    time.sleep(0.2)
    bridge.stop.set()
    th.join(timeout=2)
    src.close()
    return np.array(bridge.recv_to_publish_ns, float) * 1e-6


def run_process(n: int, rate: float) -> np.ndarray:
    port = _free_port()
    url = f"udpm://239.255.76.67:{_free_port()}?ttl=0"
    env = dict(os.environ, LCM_DEFAULT_URL=url, PYTHONPATH=str(REPO), TRAJLIB_LOG="WARNING")
    proc = subprocess.Popen([sys.executable, "-m", "mocap_bridge", "--listen", f"127.0.0.1:{port}"],
                            cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    sent: dict = {}
    lat: list = []
    bus = Bus(url)

    def on_pose(m, _):
        t = time.monotonic_ns()
        s = sent.get(m.frame_utime)
        if s is not None and m.age_frames == 0:
            lat.append((t - s) * 1e-6)
    bus.subscribe("BODY_POSE", body_pose_t, on_pose)
    bus.start()
    try:
        # warm up until the bridge answers, then measure
        t_end = time.monotonic() + 10
        while not lat and time.monotonic() < t_end:
            _send(port, 5, rate, sent)
        lat.clear()
        _send(port, n, rate, sent)
        time.sleep(0.3)
    finally:
        bus.close()
        proc.terminate()
        proc.wait(timeout=5)
    return np.array(lat, float)


def run_core(n: int) -> tuple[np.ndarray, np.ndarray]:
    from mocap_bridge.estimator import Estimator
    from mocap_bridge.sources import SourceFrame

    cal = Pose.from_xyz_yaw(2.0, 1.0, 0.0, np.pi / 2)
    frame, est = MocapFrame(cal), Estimator(cal)
    update, to_ned = [], []
    for k in range(n):
        w = Pose(np.array([1.0 + 0.001 * k, 2.0, 0.15]), quat_from_rpy(0.0, 0.0, 0.001 * k))
        t0 = time.perf_counter_ns()
        ned = frame.world_to_ned(w)
        t1 = time.perf_counter_ns()
        est.update(SourceFrame(10_000 * (k + 1), ned.pos, ned.quat, frame="ned"))
        t2 = time.perf_counter_ns()
        to_ned.append(t1 - t0)
        update.append(t2 - t1)
    return np.array(update, float) * 1e-6, np.array(to_ned, float) * 1e-6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="trajlib bench mocap", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1000, help="frames per run (default %(default)s)")
    ap.add_argument("--rate", type=float, default=100.0, help="sender rate, Hz (default %(default)s)")
    ap.add_argument("--send", type=int, metavar="PORT", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.send:
        _send(args.send, args.frames, args.rate)
        return 0
    update, to_ned = run_core(args.frames)
    rows = [("in-process: UDP receive -> LCM publish", run_in_process(args.frames, args.rate)),
            ("process: UDP send -> LCM subscriber", run_process(args.frames, args.rate)),
            ("core: Estimator.update per frame", update),
            ("core: MocapFrame.world_to_ned per sample", to_ned)]
    print(f"mocap bridge latency, {args.frames} ATT_POS_MOCAP frames at {args.rate:g} Hz over loopback")
    print(f"{'path':<42} {'frames':>7} {'p50_ms':>8} {'p99_ms':>8} {'max_ms':>8}")
    status = 0
    for name, lat in rows:
        if len(lat) == 0:
            print(f"{name:<42} {0:>7} {'-':>8} {'-':>8} {'-':>8}")
            status = 1
            continue
        print(f"{name:<42} {len(lat):>7} {np.percentile(lat, 50):8.3f} {np.percentile(lat, 99):8.3f} "
              f"{lat.max():8.3f}")
    return status


if __name__ == "__main__":
    raise SystemExit(main())
