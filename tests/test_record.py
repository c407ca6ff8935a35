"""The recorder is lcm-logger itself: a SIGINT reaches it and it closes its file, even when
it was started by a parent that ignores SIGINT (a child inherits an ignored signal)."""

import os
import signal
import subprocess
import sys
import time

import lcm

from tools.record import lcm_tool, logger_executable


def test_the_logger_is_the_lcm_binary_not_the_pip_script():
    exe = logger_executable()
    with open(exe, "rb") as f:
        assert f.read(4) == b"\x7fELF", exe            # a script would start with '#!'
    assert lcm_tool("lcm-logplayer").endswith("lcm-logplayer")


def test_sigint_stops_the_logger_started_with_sigint_ignored(tmp_path, lcm_url):
    out = tmp_path / "rec.lcmlog"
    # The parent ignores SIGINT while it starts the logger, as a parent can.
    starter = ("import signal, subprocess, sys; signal.signal(signal.SIGINT, signal.SIG_IGN); "
               "p = subprocess.Popen(sys.argv[1:]); print(p.pid, flush=True); p.wait()")
    parent = subprocess.Popen([sys.executable, "-c", starter, logger_executable(), "--quiet", "--force",
                               "--lcm-url", lcm_url, str(out)], stdout=subprocess.PIPE, text=True)
    pid = int(parent.stdout.readline())
    lc = lcm.LCM(lcm_url)
    try:
        for _ in range(20):
            lc.publish("REC_TEST", b"x")
            time.sleep(0.02)
        os.kill(pid, signal.SIGINT)
        deadline = time.monotonic() + 5.0
        while parent.poll() is None and time.monotonic() < deadline:
            lc.publish("REC_TEST", b"y")              # it looks at the signal when one arrives
            time.sleep(0.05)
        assert parent.poll() is not None, "lcm-logger did not stop on SIGINT"
    finally:
        if parent.poll() is None:
            os.kill(pid, signal.SIGKILL)
            parent.kill()
    n = sum(1 for ev in lcm.EventLog(str(out), "r") if ev.channel == "REC_TEST")
    assert n >= 10
