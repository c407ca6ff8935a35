"""Simulator bridge real-time factor: in-process core unpaced, the process unpaced and paced.

    trajlib bench sim [--seconds S] [--quick]

Rows: the in-process SimCore (standing PD set-points fed as CAN bytes at 100 Hz, mocap and
SIM_STATE produced and dropped) on the four-board course and, when the real boards are
present, on real:B,C,D,W, at the configured physics step and at 1 ms; then the real
`python -m sim_bridge` process (sockets, LCM, MAVLink) with --speed 0 and --speed 1.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import subprocess
import sys
import time

from common import mit_protocol as mit
from common.terrain import find_shared_terrain

COURSE = "flat,rocks1,logs1,steps1"
REAL_COURSE = "real:B,real:C,real:D,real:W"


def core_rtf(terrain, seconds, timestep=None, terrain_dir=None):
    from sim_bridge.config import load_sim_config
    from sim_bridge.core import SimCore
    cfg = load_sim_config()
    if timestep is not None:
        cfg = dataclasses.replace(cfg, physics=dataclasses.replace(cfg.physics, timestep=timestep))
    core = SimCore.build(terrain, config=cfg, terrain_dir=terrain_dir)
    st = core.start_pose
    cmds = [(a.can_id, mit.pack_command(a.to_motor(st.q[a.joint]), 0, 7.5, 0.32, 0, a.ranges))
            for a in core.actuators.table.actuators]
    for can_id, _ in cmds:
        core.handle_can(can_id, mit.ENTER_MOTOR_MODE)
    every = max(1, int(round(0.01 / core.dt)))
    n = int(round(seconds / core.dt))
    t0 = time.perf_counter()
    for k in range(n):
        if k % every == 0:
            for can_id, data in cmds:
                core.handle_can(can_id, data)
        core.step()
        core.pop_mocap()
        core.pop_states()
    wall = time.perf_counter() - t0
    return n * core.dt / wall, core.dt, abs(core.state().pos[2] - st.body.pos[2])


def process_rtf(terrain, seconds, speed, terrain_dir=None):
    from tests.conftest import free_udp_port
    env = dict(os.environ, LCM_DEFAULT_URL=f"udpm://239.255.76.67:{free_udp_port()}?ttl=0")
    cmd = [sys.executable, "-m", "sim_bridge", "--terrain", terrain, "--speed", str(speed),
           "--duration", str(seconds), "--can-port", str(free_udp_port()),
           "--mavlink-out", f"127.0.0.1:{free_udp_port()}", "--no-hold"]
    if terrain_dir:
        cmd += ["--terrain-dir", str(terrain_dir)]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    m = re.search(r"after ([\d.]+) s wall: real-time factor ([\d.]+)", out.stdout + out.stderr)
    if not m:
        return float("nan"), (out.stdout + out.stderr)[-500:]
    return float(m.group(2)), ""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="trajlib bench sim", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=5.0, help="sim seconds per row (default 5)")
    ap.add_argument("--quick", action="store_true", help="1 s per row, course only")
    args = ap.parse_args(argv)
    secs = 1.0 if args.quick else args.seconds
    shared = find_shared_terrain()
    courses = [(COURSE, None)] + ([(REAL_COURSE, shared)] if shared and not args.quick else [])
    rows = []
    for terrain, tdir in courses:
        for dt in (None, 0.001):
            rtf, step, dz = core_rtf(terrain, secs, dt, tdir)
            rows.append(("core (in-process)", terrain, f"{step * 1e3:.0f} ms", "max", f"{rtf:.1f}"))
            print(f"  {rows[-1]}", flush=True)
    for speed in (0, 1.0):
        rtf, err = process_rtf(COURSE, secs, speed)
        rows.append(("python -m sim_bridge", COURSE, "config", "max" if speed == 0 else "1.0",
                     f"{rtf:.2f}" + (f" ({err})" if err else "")))
        print(f"  {rows[-1]}", flush=True)
    head = ("what", "terrain", "physics dt", "speed", "real-time factor")
    widths = [max(len(str(r[i])) for r in rows + [head]) for i in range(len(head))]
    print()
    print("  ".join(h.ljust(w) for h, w in zip(head, widths)))
    print("  ".join("-" * w for w in widths))
    for r in rows:
        print("  ".join(str(c).ljust(w) for c, w in zip(r, widths)))
    print(f"\n{secs:g} s of sim time per row; standing PD set-points at 100 Hz as CAN bytes; "
          f"goal: 20 or more unpaced, 1.0 paced. Machine load now: {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
