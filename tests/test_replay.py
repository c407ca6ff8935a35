"""Replay regression: a short recorded run of the real stack, replayed through the executor
core in shadow mode, gives the same commands; a changed core is reported as different."""

import dataclasses
import signal
import subprocess
import time

import lcm
import pytest

from common.terrain import load_terrain
from executor.core import ExecutorConfig
from tools.record import logger_executable
from tools.replay import ReplayError, main, replay
from tools.stack import Stack
from tools.teleop import parse_script

pytestmark = pytest.mark.slow

COURSE = "flat,flat"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """About 15 s of the stack: launch, stand, a few seconds of crawl under teleop, stop.

    On a loaded machine the kernel can drop datagrams for every receiver at once, and a lost
    tick ends the exact comparison: a second logger with a large receive buffer records too,
    and the log with the longer run of ticks before its first gap is the one replayed."""
    folder = tmp_path_factory.mktemp("replay")
    stack = Stack(COURSE, folder / "stack.lcmlog")
    second = subprocess.Popen([logger_executable(), "--quiet", "--force", "--lcm-url",
                               stack.url + "&recv_buf_size=4194304", str(folder / "second.lcmlog")])
    logs = ["stack.lcmlog", "second.lcmlog"]
    try:
        run = stack.run(parse_script("0 0.06 0 0\n4 0 0 0\n5 0 0 0\n"))
    finally:
        second.send_signal(signal.SIGINT)
        # lcm-logger looks at its SIGINT when a message arrives, and the stack has stopped
        # publishing: wake it (a channel the replay does not read).
        wake = lcm.LCM(stack.url)
        deadline = time.monotonic() + 5.0
        while second.poll() is None and time.monotonic() < deadline:
            wake.publish("TEST_LOGGER_WAKE", b"")
            time.sleep(0.05)
        if second.poll() is None:
            # Seen late in full fresh-clone runs while lcm-logger ran under pip's wrapper
            # script (it now runs the binary itself, tools/record.py): should it happen
            # again, the spare recording is left out and the launcher's own is replayed.
            second.kill()
            second.wait(timeout=5)
            logs.remove("second.lcmlog")
    assert run.stood_after is not None, run.output[-3000:]
    terrain = load_terrain(COURSE)
    reports = [replay(folder / name, ExecutorConfig(), terrain) for name in logs]
    best = max(reports, key=lambda r: r.compared)
    return best, terrain


def test_replay_gives_the_recorded_commands(recorded):
    report, _ = recorded
    # The stand-up (from about tick 30) and, unless the log lost a tick early, the walk.
    assert report.compared >= 60, report.lines()
    assert report.same, "\n".join(report.lines())
    print("\n" + "\n".join(report.lines()))
    assert main([report.log, "--terrain", COURSE]) == 0


def test_a_changed_core_is_reported_different(recorded, capsys):
    report, terrain = recorded
    cfg = ExecutorConfig()
    changed = replay(report.log, dataclasses.replace(cfg, kp=(25.0,) + cfg.kp[1:]), terrain)
    assert not changed.same and changed.differing > 0, changed.lines()
    assert changed.first.field == "kp" and changed.first.joint % 3 == 0 and changed.first.replayed == 25.0
    assert main([report.log, "--terrain", COURSE, "--stale-ms", "1"]) == 1
    assert "first difference" in capsys.readouterr().out


def test_a_log_without_executor_ticks_is_refused(tmp_path):
    with pytest.raises(ReplayError, match="no log"):
        replay(tmp_path / "none.lcmlog")
    assert main([str(tmp_path / "none.lcmlog")]) == 2
