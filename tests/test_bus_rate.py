"""LCM helper over real udpm on loopback, and the fixed-rate loop."""

import math
import time

import pytest

from common.bus import Bus, Latest
from common.rate import RateLoop
from lcmtypes import joint_state_t, teleop_t


def test_typed_pubsub_and_decode_errors_are_counted(lcm_url):
    bus = Bus(lcm_url)
    got = []
    bus.subscribe("TELEOP", teleop_t, lambda m, ch: got.append(m))
    latest = Latest(bus, "TELEOP", teleop_t)
    m = teleop_t()
    m.vx = 0.05
    bus.publish("TELEOP", m)
    bus.publish("TELEOP", joint_state_t())          # wrong type on the channel: counted, not fatal
    bus.lc.publish("TELEOP", b"garbage")
    m.vx = 0.07
    bus.publish("TELEOP", m)
    deadline = time.monotonic() + 3.0
    while len(got) < 2 and time.monotonic() < deadline:
        bus.handle(0.05)
    bus.drain()
    assert [g.vx for g in got] == [0.05, 0.07]
    assert bus.decode_errors["TELEOP"] == 2 * 2     # two subscriptions, two bad messages each
    assert latest.get().msg.vx == 0.07 and latest.age() < 3.0


def test_rate_loop_keeps_absolute_deadlines():
    loop = RateLoop(200.0)
    t0 = loop.wait()
    for k in range(1, 100):
        t = loop.wait()
        if k == 50:
            time.sleep(0.002)                       # a slow tick: later deadlines do not move
    # Ticks start on the grid t0 + n * period (n counts skipped deadlines too), whatever the
    # machine's load: only how late each start is varies.
    n = 99 + loop.overruns
    assert t - t0 >= n * loop.period - 1e-6
    assert t - t0 - n * loop.period < 0.05
    s = loop.stats()
    assert s.ticks == 100
    assert s.period_mean >= 0.005 * 0.8
    assert s.compute_max >= 0.0015


def test_rate_loop_counts_overruns_without_catch_up_burst():
    fake = [0.0]
    loop = RateLoop(100.0, clock=lambda: fake[0], sleep=lambda d: fake.__setitem__(0, fake[0] + d), spin=0.0)
    loop.wait()
    fake[0] += 0.055                                 # a 55 ms stall: five deadlines missed
    loop.wait()
    assert loop.overruns == 4 and loop.late_ticks == 1
    start = fake[0]
    loop.wait()
    assert fake[0] - start == pytest.approx(0.005, abs=1e-9)   # back on the grid, no burst
    with pytest.raises(ValueError):
        RateLoop(0)


def test_rate_loop_maxima_cover_the_whole_run():
    # Percentiles are over the last `window` ticks; a late tick long before them still
    # shows in the maxima (the 5 ms goal is about every tick).
    fake = [0.0]
    loop = RateLoop(100.0, window=50, clock=lambda: fake[0],
                    sleep=lambda d: fake.__setitem__(0, fake[0] + d), spin=0.0)
    loop.wait()
    fake[0] += 0.0170                                 # one tick computes 17 ms: the next starts 7 ms late
    loop.wait()
    for _ in range(200):
        fake[0] += 0.001
        loop.wait()
    s = loop.stats()
    assert s.period_err_max == pytest.approx(0.007, abs=1e-9)
    assert s.compute_max == pytest.approx(0.017, abs=1e-9)
    assert s.period_err_p99 == pytest.approx(0.0, abs=1e-9) and s.late_ticks == 1


def test_rate_loop_says_when_the_next_tick_starts():
    """What the executor's planning thread asks before it gives way to a tick that is due."""
    now = [100.0]
    loop = RateLoop(100.0, clock=lambda: now[0], sleep=lambda s: now.__setitem__(0, now[0] + s), spin=0.0)
    assert loop.next_start(now[0]) == -math.inf
    t0 = loop.wait()                              # the grid's origin
    assert loop.next_start(t0 + 0.004) == pytest.approx(t0 + 0.01)
    t1 = loop.wait()
    assert t1 == pytest.approx(t0 + 0.01)
    assert loop.next_start(t1 - 0.001) == pytest.approx(t1)    # seen before it started
