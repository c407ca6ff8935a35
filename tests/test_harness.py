"""The in-process harness's latency model (tools/harness.py Latency): the command reaches
the simulated bus after the configured delay and the pose the executor sees is older."""

import numpy as np

from tools.harness import Harness, Latency


def _timings(latency, ticks=30):
    h = Harness("flat", latency=latency)
    sent, ages = [], []
    on_command = h.driver.on_command

    def spy(msg, now, wall_utime):
        sent.append(now - msg.utime * 1e-6)       # bus time minus the tick's time
        return on_command(msg, now, wall_utime)
    h.driver.on_command = spy
    update = h.estimator.update

    def spy_update(frame):
        ages.append(frame.stamp_us)
        return update(frame)
    h.estimator.update = spy_update
    newest = []
    for _ in range(ticks):
        now = h.sim.time
        ages.clear()
        h.tick()
        if ages:
            newest.append(now - max(ages) * 1e-6)  # age of the newest pose at the tick
    return np.array(sent), np.array(newest)


def test_no_latency_by_default():
    sent, age = _timings(None)
    assert len(sent) == 30 and np.allclose(sent, 0.0, atol=1e-9)
    assert len(age) > 20 and np.allclose(age, 0.0, atol=1e-6)


def test_latency_delays_the_command_and_ages_the_pose():
    sent, age = _timings(Latency(pose_s=0.005, command_s=0.004))
    assert len(sent) == 30 and np.allclose(sent, 0.004, atol=1e-9), sent
    # Sampled at 100 Hz on the tick grid and held 5 ms: the executor sees it a tick later.
    assert len(age) > 20 and np.allclose(age, 0.01, atol=1e-6), age


def test_latency_out_of_range_is_refused():
    import pytest
    with pytest.raises(ValueError, match="command_s"):
        Latency(command_s=0.02)
    with pytest.raises(ValueError, match="pose_s"):
        Latency(pose_s=-0.001)


def test_a_plan_goes_to_the_core_as_the_plan_message_and_a_bad_one_is_refused():
    import pytest
    from test_playback import standing_steps_library
    h = Harness("flat")
    h.tick()
    h.load_plan(standing_steps_library(n=3), plan_id=21)
    h.tick()
    assert h.core.plan_id == 21 and len(h.core.plan) == 3
    bad = standing_steps_library(n=3)
    bad.goal_tolerance = -1.0
    with pytest.raises(ValueError, match="goal_tolerance = -1.0 is negative"):
        h.load_plan(bad)
    h.tick()
    assert h.core.plan_id == 21


def test_recording_leaves_one_sample_per_tick_for_segmentation():
    h = Harness("flat", record=True)
    for _ in range(20):
        h.tick()
    assert 18 <= len(h.samples) <= 20                     # from the first state of the robot on
    s = h.samples[-1]
    assert np.allclose(s.q, h.last_input.q) and np.allclose(s.body_pos, h.last_input.body.pos)
    lib, report = h.recording()
    assert len(lib) == 0 and report.samples == len(h.samples)     # standing only: no swing


def test_restoring_a_snapshot_repeats_the_run_bit_for_bit():
    # Walking over rocks: contacts, the moving contact patches, the firmware's PD, the mocap
    # queue and the crawl's plan all carry state across the snapshot.
    import numpy as np
    h = Harness("rocks1,flat", start=(0.2, None, 0.0), record=True)

    def run(seconds):
        trace = []
        for _ in range(int(round(seconds / 0.01))):
            h.tick((0.06, 0.0, 0.0))
            s = h.sim.world.state()
            trace.append(np.r_[s.time, s.pos, s.quat, s.q])
        return np.array(trace)

    run(2.0)
    snap = h.snapshot()
    n = len(h.samples)
    first = run(3.0)
    steps = h.core.gait.steps_done
    h.restore(snap)
    assert len(h.samples) == n and abs(h.sim.time - (first[0, 0] - 0.01)) < 1e-9
    second = run(3.0)
    assert steps >= 3                              # it walked: the snapshot was taken mid-walk
    assert np.array_equal(first, second)
    assert h.core.gait.steps_done == steps and len(h.samples) == n + len(first)
    h.restore(snap)                                # a snapshot can be restored again
    assert np.array_equal(run(1.0), first[:100])
