"""`trajlib bench driver`: latency from JOINT_COMMAND publish to the matching JOINT_STATE.

The driver runs as a process (`python -m robot_driver`) against the simulator bridge
(`python -m sim_bridge`, when present) and against EchoActuators (a python-can peer in this
process that answers at once with the commanded position, no physics), on private LCM and
CAN ports. Commands go out at 100 Hz. Echo rows are exact: each command carries its own
position offset and its JOINT_STATE is the first in which all 12 joints show it (every
reply of its round is in). Sim rows (physical positions cannot be tagged): the first
JOINT_STATE after the publish, which may be a round that the command cut short, so they
read low. Side by side: keep-alive rate 50 Hz (while commands flow at 100 Hz every round is
a command's) and 200 Hz (the default); the bare LCM loop and the driver core alone.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from common import mit_protocol as mp
from common.bus import Bus, now_utime
from common.config import load_actuators
from common.model import standing_pose
from lcmtypes import joint_command_t, joint_state_t
from robot_driver.driver import Driver
from robot_driver.echo_actuators import EchoActuators
from tools.processes import LcmRecorder, free_udp_port, sim_available, start_driver, start_sim, stop


def pct(x, q):
    return float(np.percentile(x, q)) if len(x) else float("nan")


def match_latencies(publish_times, arrivals):
    """Per publish, the first JOINT_STATE to arrive after it (s); a publish with none is a miss."""
    arrivals = np.sort(np.asarray(arrivals))
    out, missed = [], 0
    for tp in publish_times:
        j = int(np.searchsorted(arrivals, tp, side="right"))
        if j < len(arrivals):
            out.append(arrivals[j] - tp)
        else:
            missed += 1
    return np.array(out), missed


def match_tagged(publish_times, targets, states, tol):
    """Per publish, the first JOINT_STATE whose 12 positions all carry that command's mark."""
    out, missed = [], 0
    times = np.array([t for t, _ in states])
    qs = np.array([q for _, q in states])
    for tp, target in zip(publish_times, targets):
        j = int(np.searchsorted(times, tp, side="right"))
        hit = np.nonzero(np.all(np.abs(qs[j:j + 200] - target) < tol, axis=1))[0]
        if len(hit):
            out.append(times[j + hit[0]] - tp)
        else:
            missed += 1
    return np.array(out), missed


def run_driver_case(backend, driver_rate, seconds, rate_hz=100.0, rt_priority=20):
    url = f"udpm://239.255.76.67:{free_udp_port()}?ttl=0"
    port = free_udp_port()
    os.environ["LCM_DEFAULT_URL"] = url
    procs, echo = [], None
    rec = LcmRecorder(url)
    states = []
    rec.listeners.append(lambda ch, t, m: states.append((t, m.q)) if ch == "JOINT_STATE" else None)
    try:
        if backend == "sim":
            procs.append(start_sim(url, port))
            if not rec.wait_for(lambda: rec.last("SIM_STATE") is not None, 60):
                raise RuntimeError("sim_bridge did not publish SIM_STATE")
        else:
            table = load_actuators().with_bus(port=port)
            echo = EchoActuators(table, table.buses["main"].open()).start()
        procs.append(start_driver(url, port, "--rate", driver_rate, rt_priority=rt_priority))
        if not rec.wait_for(lambda: (s := rec.last("DRIVER_STATUS")) is not None and all(s.enabled), 30):
            raise RuntimeError("driver did not enable all actuators")
        stand = standing_pose()
        for k in range(100):                   # settle
            rec.publish_command(k, q=stand)
            time.sleep(0.01)
        pubs, targets = [], []
        t0 = time.monotonic()
        n = int(seconds * rate_hz)
        for k in range(n):
            # The echo answers with the commanded position: a per-command offset tags its round.
            q = stand + 0.005 * (k % 20) if backend == "echo" else stand
            targets.append(q)
            pubs.append(time.monotonic())
            rec.publish_command(1000 + k, q=q)
            time.sleep(max(0.0, t0 + (k + 1) / rate_hz - time.monotonic()))
        time.sleep(0.1)
        after = [(t, q) for t, q in states if t >= pubs[0]]
        if backend == "echo":
            lat, missed = match_tagged(pubs, targets, after, tol=1.5e-3)   # 2 quanta off at most
        else:
            lat, missed = match_latencies(pubs, [t for t, _ in after])
        state_rate = sum(1 for t, _ in after if t <= pubs[-1]) / (pubs[-1] - pubs[0])
        return lat, missed, n, state_rate
    finally:
        for p in reversed(procs):
            stop(p)
        if echo is not None:
            echo.close()
        rec.close()


def watchdog_times(repeats=3, rt_priority=20):
    """The watchdog as the bus sees it (kernel receive stamps): from the first frame of the
    last command to the first damping frame and to the first limp frame, against the echo
    peer; [(damping s, limp s)] per repeat. The figures the process tests bound only loosely."""
    from tools.processes import CanRecorder, commands_on_bus
    url = f"udpm://239.255.76.67:{free_udp_port()}?ttl=0"
    port = free_udp_port()
    table = load_actuators().with_bus(port=port)
    echo = EchoActuators(table, table.buses["main"].open()).start()
    canrec = CanRecorder(port)
    rec = LcmRecorder(url)
    proc = start_driver(url, port, rt_priority=rt_priority)
    out = []
    try:
        if not rec.wait_for(lambda: (s := rec.last("DRIVER_STATUS")) is not None and all(s.enabled), 30):
            raise RuntimeError("driver did not enable all actuators")
        stand = standing_pose()
        seq = 0
        for _ in range(repeats):
            for _ in range(30):
                rec.publish_command(seq, q=stand)
                seq += 1
                time.sleep(0.01)
            since = time.time()
            rec.publish_command(seq, q=stand, kp=6.0)     # kp 6: its first frame marks the start
            seq += 1
            time.sleep(1.3)
            cmds = [(t, v) for t, _, v in commands_on_bus(canrec.get()) if t >= since]
            t_last = min(t for t, v in cmds if abs(v[2] - 6.0) < 0.02)
            after = [(t, v) for t, v in cmds if t > t_last]
            t_damp = min(t for t, v in after if v[2] == 0 and v[3] > 0.2)
            t_limp = min(t for t, v in after if v[2] == 0 and v[3] == 0)
            out.append((t_damp - t_last, t_limp - t_last))
    finally:
        stop(proc)
        rec.close()
        canrec.close()
        echo.close()
    return out


def lcm_loop(seconds, rate_hz=100.0):
    """Bare LCM: publish JOINT_COMMAND, an echo thread republishes a JOINT_STATE."""
    url = f"udpm://239.255.76.67:{free_udp_port()}?ttl=0"
    a, b = Bus(url), Bus(url)
    arrivals = []
    st = joint_state_t()
    b.subscribe("JOINT_COMMAND", joint_command_t, lambda m, c: b.publish("JOINT_STATE", st))
    a.subscribe("JOINT_STATE", joint_state_t, lambda m, c: arrivals.append(time.monotonic()))
    a.start(), b.start()
    pubs = []
    c = joint_command_t()
    try:
        for _ in range(int(seconds * rate_hz)):
            pubs.append(time.monotonic())
            c.utime = now_utime()
            a.publish("JOINT_COMMAND", c)
            time.sleep(1.0 / rate_hz)
        time.sleep(0.05)
    finally:
        a.close(), b.close()
    return match_latencies(pubs, arrivals)


def core_only(n=2000):
    """The driver core alone: on_command + 12 replies + take_state, in this process."""
    table = load_actuators()
    d = Driver(table)
    d.enter_frames(0.0)
    replies = [(a.bus, mp.pack_reply(a.can_id, 0.1, 0, 0, a.ranges)) for a in table.actuators]
    for bus, r in replies:
        d.on_frame(bus, 0, r, 0.0)
    d.started = True
    c = joint_command_t()
    c.mode, c.q_des, c.kp, c.kd = 1, list(standing_pose()), [7.5] * 12, [0.3] * 12
    out = []
    for k in range(n):
        now = 1.0 + k * 0.01
        c.utime = 1_700_000_000_000_000 + int(now * 1e6)
        t = time.perf_counter()
        d.on_command(c, now, c.utime)
        for bus, r in replies:
            d.on_frame(bus, 0, r, now)
        d.take_state(now, c.utime)
        out.append(time.perf_counter() - t)
    return np.array(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="trajlib bench driver", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="commands at 100 Hz for this long per row")
    ap.add_argument("--backend", choices=["auto", "sim", "echo"], default="auto",
                    help="auto: echo rows, plus sim rows when sim_bridge exists")
    ap.add_argument("--rt-priority", type=int, default=20,
                    help="the driver's SCHED_FIFO priority in the main rows (default 20, as on a robot PC)")
    args = ap.parse_args(argv)
    backends = ["echo"] if args.backend == "echo" else ["sim"] if args.backend == "sim" else \
        (["echo", "sim"] if sim_available() else ["echo"])
    rows = []
    old_url = os.environ.get("LCM_DEFAULT_URL")
    try:
        lat, missed = lcm_loop(args.seconds)
        rows.append(("LCM only (command -> echoed state)", "-", lat, missed, len(lat) + missed, float("nan")))
        cases = [(b, rate, args.rt_priority) for b in backends for rate in (50, 200)]
        cases.append((backends[-1], 200, 0))    # the default rate without SCHED_FIFO, for comparison
        for backend, rate, prio in cases:
            lat, missed, n, srate = run_driver_case(backend, rate, args.seconds, rt_priority=prio)
            rows.append((f"driver + {backend}" + (f", FIFO {prio}" if prio else ", normal sched"), rate, lat,
                         missed, n, srate))
    finally:
        if old_url is None:
            os.environ.pop("LCM_DEFAULT_URL", None)
        else:
            os.environ["LCM_DEFAULT_URL"] = old_url
    core = core_only()
    watchdog = watchdog_times(rt_priority=args.rt_priority)
    print(f"JOINT_COMMAND publish -> matching JOINT_STATE, commands at 100 Hz for {args.seconds:g} s per row")
    print(f"machine load average (1 min) {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"{'case':<36} {'--rate':>6} {'n':>5} {'miss':>5} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'state Hz':>9}")
    for name, rate, lat, missed, n, srate in rows:
        print(f"{name:<36} {rate!s:>6} {n:>5} {missed:>5} {pct(lat, 50) * 1e3:8.3f} {pct(lat, 99) * 1e3:8.3f} "
              f"{(lat.max() if len(lat) else float('nan')) * 1e3:8.3f} {srate:9.1f}")
    print(f"{'driver core alone (no transport)':<36} {'-':>6} {len(core):>5} {0:>5} {pct(core, 50) * 1e3:8.3f} "
          f"{pct(core, 99) * 1e3:8.3f} {core.max() * 1e3:8.3f} {'-':>9}")
    if "sim" not in backends:
        print("(sim_bridge not present: no sim rows)")
    damp, limp = np.array(watchdog).T * 1e3
    print(f"watchdog (echo peer, bus time stamps, {len(damp)} runs): damping after "
          f"{damp.min():.1f}-{damp.max():.1f} ms (setting 50), limp after {limp.min():.0f}-{limp.max():.0f} ms "
          f"(setting 1000)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
