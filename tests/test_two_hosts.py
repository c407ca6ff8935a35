"""The stack split across two hosts, as on a robot and its PC: two Linux network namespaces
joined by a veth pair, made and deleted here (root and `ip netns` needed; skipped otherwise).

The robot's namespace runs config/robot_host.toml (simulator and driver; CAN only on its own
loopback), the PC's config/pc_host.toml (mocap bridge, executor, planner, recorder). LCM is
udpm with ttl 1 and a multicast route on the veth; MAVLink goes to the PC's veth address.
Neither namespace has any other interface or route: traffic stays on this machine. The
robot must stand and walk; the recording in the PC's namespace must hold the robot's
messages (SIM_STATE, JOINT_STATE, DRIVER_STATUS), so they crossed the link.
"""

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from common.bus import free_udp_port
from tools.runlog import read_log

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
ROBOT_ADDR, PC_ADDR = "169.254.176.1", "169.254.176.2"    # a /30 of the link-local block: the veth only

# Runs inside the PC's namespace: waits until the executor stands, walks forward, prints
# how far the simulator says the body went.
DRIVE = r"""
import sys, time
from common.bus import Bus, Latest
from lcmtypes import executor_status_t, sim_state_t
from tools.teleop import publish
bus = Bus(); status = Latest(bus, "EXECUTOR_STATUS", executor_status_t)
sim = Latest(bus, "SIM_STATE", sim_state_t); bus.start()
end = time.monotonic() + 60
while (s := status.get()) is None or s.msg.reason != "standing":
    if time.monotonic() > end:
        print("never stood", s.msg.reason if s else "no EXECUTOR_STATUS"); sys.exit(1)
    time.sleep(0.05)
x0 = sim.get().msg.pos[0]
t0 = time.monotonic()
while time.monotonic() - t0 < float(sys.argv[1]):
    publish(bus, 0.06, 0.0, 0.0); time.sleep(0.05)
publish(bus, 0.0, 0.0, 0.0)
print("walked", sim.get().msg.pos[0] - x0, status.get().msg.mode_name)
"""


def ip(*args, ns=None, check=True):
    cmd = ["ip", *(["netns", "exec", ns, "ip"] if ns else []), *args]
    return subprocess.run(cmd, check=check, capture_output=True, text=True)


@pytest.fixture
def two_hosts():
    if os.geteuid() != 0:
        pytest.skip("two hosts need root (network namespaces and a veth pair)")
    if shutil.which("ip") is None:
        pytest.skip("`ip` (iproute2) is not installed: no network namespaces")
    tag = f"{os.getpid() % 100000}"
    robot, pc = f"tlrobot{tag}", f"tlpc{tag}"
    r = subprocess.run(["ip", "netns", "add", robot], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"`ip netns add` refused here: {r.stderr.strip()}")
    try:
        ip("netns", "add", pc)
        ip("link", "add", f"tlr{tag}", "type", "veth", "peer", "name", f"tlp{tag}")
        ip("link", "set", f"tlr{tag}", "netns", robot)
        ip("link", "set", f"tlp{tag}", "netns", pc)
        for ns, dev, addr in ((robot, f"tlr{tag}", ROBOT_ADDR), (pc, f"tlp{tag}", PC_ADDR)):
            ip("link", "set", "lo", "up", ns=ns)
            ip("link", "set", "lo", "multicast", "on", ns=ns)
            ip("addr", "add", f"{addr}/30", "dev", dev, ns=ns)
            ip("link", "set", dev, "up", "multicast", "on", ns=ns)
            ip("route", "add", "239.255.76.0/24", "dev", dev, ns=ns)      # LCM: across the link
        ip("route", "add", "239.74.163.0/24", "dev", "lo", ns=robot)      # CAN: the robot's own loopback
        yield robot, pc
    finally:
        for ns in (robot, pc):
            pids = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True).stdout.split()
            for pid in pids:          # left over from this test's own launchers only
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except (ProcessLookupError, ValueError):
                    pass
            subprocess.run(["ip", "netns", "delete", ns], capture_output=True)


def launch(ns, launch_file, env_vars, out):
    args = ["ip", "netns", "exec", ns, sys.executable, "-m", "tools.launch", str(REPO / "config" / launch_file),
            *[f"--env={k}={v}" for k, v in env_vars.items()]]
    return subprocess.Popen(args, cwd=REPO, stdout=out, stderr=subprocess.STDOUT, text=True)


def test_stack_split_across_two_namespaces_stands_and_walks(two_hosts, tmp_path):
    robot, pc = two_hosts
    log = tmp_path / "pc.lcmlog"
    env_vars = dict(PC_ADDR=PC_ADDR, LCM_PORT=free_udp_port(), CAN_PORT=free_udp_port(),
                    MAV_PORT=free_udp_port(), LCM_TTL=1, LOG=log, RT_PRIORITY=0)
    outs = [open(tmp_path / f"{n}.out", "w") for n in ("robot", "pc")]
    procs = [launch(robot, "robot_host.toml", env_vars, outs[0]),
             launch(pc, "pc_host.toml", env_vars, outs[1])]
    url = f"udpm://239.255.76.67:{env_vars['LCM_PORT']}?ttl=1"
    try:
        drive = subprocess.run(["ip", "netns", "exec", pc, sys.executable, "-c", DRIVE, "6"], cwd=REPO,
                               env=dict(os.environ, LCM_DEFAULT_URL=url, PYTHONPATH=str(REPO)),
                               capture_output=True, text=True, timeout=120)
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)      # the launchers stop their stacks cleanly
        for p in procs:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
        for f in outs:
            f.close()
    text = "\n".join((tmp_path / f"{n}.out").read_text()[-2000:] for n in ("robot", "pc"))
    assert drive.returncode == 0, (drive.stdout, drive.stderr[-2000:], text)
    words = drive.stdout.split()
    assert words[0] == "walked" and float(words[1]) > 0.08, (drive.stdout, text)
    ev = read_log(log)
    # The robot's messages crossed the link into the PC's recording, and the PC's commands
    # reached the driver (it reported 'ok', under command, while walking).
    for ch in ("SIM_STATE", "JOINT_STATE", "DRIVER_STATUS", "BODY_POSE", "JOINT_COMMAND", "EXECUTOR_STATUS"):
        assert len(ev.get(ch, [])) > 50, (ch, {k: len(v) for k, v in ev.items()})
    assert any(m.watchdog == "ok" for _, m in ev["DRIVER_STATUS"])
    assert any(m.mode_name == "walk" for _, m in ev["EXECUTOR_STATUS"])
