"""The mocap bridge against the real simulator: BODY_POSE agrees with SIM_STATE within the
configured noise (stamps matched: the sim stamps time_usec with the wall-clock microseconds
of the sim instant, as SIM_STATE.utime, docs/sim.md), and its latency shows in MOCAP_STATUS."""

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from lcmtypes import sim_state_t
from tests.conftest import free_udp_port
from tests.test_mocap_process import Collector, quat_dist, start_bridge, stop

REPO = Path(__file__).resolve().parents[1]
NOISE_POS, NOISE_ROT, LATENCY = 0.001, 0.002, 0.02


@pytest.mark.slow
def test_body_pose_agrees_with_sim_state(lcm_url, can_port):
    if not (REPO / "sim_bridge" / "__main__.py").exists():
        pytest.skip("sim_bridge not there yet")
    port = free_udp_port()
    sim = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge", "--terrain", "flat", "--mavlink-out", f"127.0.0.1:{port}",
         "--mocap-rate", "100", "--mocap-noise-pos", str(NOISE_POS), "--mocap-noise-rot", str(NOISE_ROT),
         "--mocap-latency", str(LATENCY), "--mocap-dropout", "0.02", "--speed", "1",
         "--can-port", str(can_port), "--seed", "3"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONPATH=str(REPO)))
    bridge = start_bridge("--listen", f"127.0.0.1:{port}")
    col = Collector(lcm_url)
    truth = {}
    col.bus.subscribe("SIM_STATE", sim_state_t, lambda m, _: truth.__setitem__(m.utime, m))
    try:
        ok = col.wait(lambda c: len([p for p in c.poses if p.valid]) >= 150, 40)
        assert ok, "no valid BODY_POSE from the simulator:\n" + stop(sim)[-3000:] + stop(bridge)[-3000:]
        time.sleep(0.3)
        with col.lock:
            poses = [p for p in col.poses if p.valid and p.age_frames == 0]
            status = list(col.status)
        stamps = np.array(sorted(truth))
        errs_p, errs_r, gaps = [], [], []
        for p in poses:
            i = int(np.clip(np.searchsorted(stamps, p.frame_utime), 1, len(stamps) - 1))
            j = i if abs(stamps[i] - p.frame_utime) < abs(stamps[i - 1] - p.frame_utime) else i - 1
            s = truth[int(stamps[j])]
            dt = abs(int(stamps[j]) - p.frame_utime) * 1e-6
            gaps.append(dt)
            slack = np.linalg.norm(s.vel) * dt           # stamps not identical: motion in between
            errs_p.append(np.linalg.norm(np.array(p.pos) - s.pos) - slack)
            errs_r.append(quat_dist(p.quat, s.quat) - np.linalg.norm(s.omega) * dt)
        print(f"\nsim: {len(poses)} poses, stamp gap median {np.median(gaps) * 1e3:.3f} ms, pos err "
              f"median {np.median(errs_p) * 1e3:.3f} / max {max(errs_p) * 1e3:.3f} mm, rot err max "
              f"{max(errs_r) * 1e3:.3f} mrad, status latency {[round(s.latency_ms, 1) for s in status[-3:]]} ms, "
              f"dropouts {status[-1].dropouts} of {status[-1].frames}")
        assert len(poses) >= 100
        assert np.median(gaps) < 0.003, "BODY_POSE stamps do not line up with SIM_STATE stamps"
        # 3-D noise of sigma per axis: |e| ~ chi(3) sigma; 6 sigma bounds every sample
        assert max(errs_p) < 6 * NOISE_POS and max(errs_r) < 6 * NOISE_ROT * 2
        assert np.median(errs_p) < 2.5 * NOISE_POS
        wall = [s for s in status if s.wall_clock and not math.isnan(s.latency_ms)]
        # The configured latency must show; above it, only a gross failure (a shared machine;
        # the figures: benchmarks/bench_mocap.py).
        assert wall and LATENCY * 1e3 * 0.8 < np.median([s.latency_ms for s in wall]) < LATENCY * 1e3 + 1000
        assert status[-1].dropouts > 0 or status[-1].frames < 300   # 2 % drop-outs are counted
        assert bridge.poll() is None and sim.poll() is None
    finally:
        col.close()
        out_b, out_s = stop(bridge), stop(sim)
    assert "Traceback" not in out_b, out_b
