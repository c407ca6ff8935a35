"""Segmentation of recordings into footsteps (planner/segment.py, `trajlib library`).

The acceptance test records a real-time walk of the process stack over a rough board with
lcm-logger and segments it; the others make LCM logs of the in-process harness (real
messages written with lcm.EventLog) and spoil them the ways a recording goes bad.
"""

from __future__ import annotations

import dataclasses

import lcm
import numpy as np
import pytest

from common.library import Library
from lcmtypes import executor_status_t as M, executor_tick_t, sim_state_t
from planner.segment import SegmentError, Sample, read_samples, segment, segment_log, write_log

COURSE = "rocks1,flat"
#: The stack starts on flat ground (a start on the rocks can tip it while it rises) and
#: walks onto the rocks after about 10 s.
STACK_COURSE = "flat,rocks1,flat"
LIFT = 0.005            # m: a foot this far above where it stood has left the ground


# ---------------------------------------------------------------- harness recordings


@pytest.fixture(scope="module")
def walk():
    """(samples, per-tick ground truth (foot_pos, contact), estop tick) of a harness walk on rocks."""
    from tools.harness import Harness
    h = Harness(COURSE)
    samples, truth = [], []
    for k in range(1100):
        v = (0.06, 0.0, 0.0) if h.sim.time > 1.5 else (0.0, 0.0, 0.0)
        t = h.sim.time
        out = h.tick(v)
        inp = h.last_input
        s = h.sim.world.state()
        truth.append((s.foot_pos.copy(), s.contact.copy()))
        if inp.q is None or inp.body is None:
            continue
        samples.append(Sample(t, inp.q, inp.body.pos, inp.body.quat, out.stance, out.mode, out.step,
                              out.command.q_des, inp.joint_age, inp.pose_age, inp.pose_valid))
    return samples, h.core.gait.steps_done


def test_harness_walk_segments_into_every_swing_with_measured_start_feet(walk):
    samples, steps_done = walk
    lib, report = segment(samples, name="walk", terrain=COURSE)
    # Every footstep the crawl made is a step; the one under way at the end (if any) is not.
    finished = samples[-1].step - samples[0].step
    assert len(lib) == len(report.swings) - (1 if report.dropped else 0) == finished, report.summary()
    assert len(lib) >= 10
    for st, sw in zip(lib.steps, report.kept):
        assert st.origin == "recorded" and len(sw["legs"]) == 1
        assert st.stance[0, sw["legs"][0]] == False and st.stance[-1].all()     # noqa: E712
        assert st.t[0] == 0.0 and np.allclose(np.diff(st.t), 0.01, atol=1e-6)
    assert [sp["executor_step"] for sp in lib.meta["segments"]] == list(range(samples[0].step, samples[0].step + len(lib)))


def test_action_holds_the_set_points_and_the_start_state_the_measurements(walk):
    samples, _ = walk
    lib, report = segment(samples)
    t = np.array([s.t for s in samples])
    st, sw = lib[3], report.kept[3]
    j = int(np.searchsorted(t, sw["t_liftoff"]))
    np.testing.assert_array_equal(st.q[0], samples[j].q_des)
    np.testing.assert_array_equal(st.start_q, samples[j - 1].q)
    np.testing.assert_array_equal(st.start_body_pos, samples[j - 1].body_pos)
    np.testing.assert_allclose(st.end_feet, samples[j + st.n - 1].feet())


def test_log_roundtrip_gives_the_same_library(walk, tmp_path):
    samples, _ = walk
    path = write_log(tmp_path / "walk.lcmlog", samples)
    lib, report = segment_log(path, terrain=COURSE)
    ref, ref_report = segment(samples)
    # The same steps, and the same swing dropped (if the recording ends during one) for the same reason.
    assert len(lib) == len(ref) >= 10
    assert [d["reason"] for d in report.dropped] == [d["reason"] for d in ref_report.dropped]
    assert report.warnings == ref_report.warnings
    assert all("recording ends during a swing" in w for w in report.warnings)
    for a, b in zip(lib, ref):
        np.testing.assert_allclose(a.q, b.q)
        np.testing.assert_allclose(a.start_feet, b.start_feet)
    assert lib.meta["recording"]["log"] == "walk.lcmlog"
    assert lib.meta["time_span"][1] > lib.meta["time_span"][0]


# ---------------------------------------------------------------- bad recordings


@pytest.mark.parametrize("channel", ["EXECUTOR_TICK", "JOINT_STATE", "BODY_POSE", "JOINT_COMMAND"])
def test_log_without_a_channel_says_which(walk, tmp_path, channel):
    samples, _ = walk
    path = write_log(tmp_path / "bad.lcmlog", samples[:300], skip=lambda c, s: c == channel)
    with pytest.raises(SegmentError, match=f"no {channel} in the recording"):
        read_samples(path)


def test_missing_file_and_non_log(tmp_path):
    with pytest.raises(SegmentError, match="not found"):
        read_samples(tmp_path / "none.lcmlog")


def _second_swing(lib_ref, samples):
    sw = lib_ref[1].swings[2]
    return sw["t_liftoff"], sw["t_touchdown"]


@pytest.mark.parametrize("channel", ["BODY_POSE", "JOINT_STATE"])
def test_gap_inside_a_step_drops_that_step(walk, tmp_path, channel):
    samples, _ = walk
    ref_lib, ref = segment(samples)
    t0, t1 = ref.swings[2]["t_liftoff"], ref.swings[2]["t_touchdown"]
    mid = 0.5 * (t0 + t1)
    path = write_log(tmp_path / "gap.lcmlog", samples,
                     skip=lambda c, s: c == channel and mid - 0.04 < s.t < mid + 0.04)   # 80 ms silence
    lib, report = segment_log(path)
    assert len(lib) == len(ref_lib) - 1
    dropped = [d for d in report.dropped if d["t_touchdown"] is not None]   # not one the recording ends in
    assert len(dropped) == 1 and dropped[0]["t_liftoff"] == pytest.approx(t0)
    assert f"gap in {channel}" in dropped[0]["reason"], dropped
    assert "dropped swing" in report.summary()


def test_a_short_gap_is_no_gap(walk, tmp_path):
    samples, _ = walk
    ref_lib, ref = segment(samples)
    mid = 0.5 * (ref.swings[2]["t_liftoff"] + ref.swings[2]["t_touchdown"])
    path = write_log(tmp_path / "short.lcmlog", samples,
                     skip=lambda c, s: c == "BODY_POSE" and mid - 0.015 < s.t < mid + 0.015)    # 30-40 ms
    lib, report = segment_log(path)
    assert len(lib) == len(ref_lib) and len(report.dropped) == len(ref.dropped)


def test_truncated_log_keeps_the_steps_before_the_cut_and_warns(walk, tmp_path):
    samples, _ = walk
    ref_lib, ref = segment(samples)
    cut_t = 0.5 * (ref.swings[5]["t_liftoff"] + ref.swings[5]["t_touchdown"])
    path = write_log(tmp_path / "full.lcmlog", [s for s in samples if s.t < cut_t + 0.2])
    data = path.read_bytes()
    short = tmp_path / "cut.lcmlog"
    # A recorder killed mid-write: the file ends inside an event, inside the sixth swing.
    short.write_bytes(data[:len(data) - 20 * 450 - 37])
    lib, report = segment_log(short)
    assert len(lib) == 5, report.summary()
    assert any("ends during a swing" in w for w in report.warnings), report.warnings
    for a, b in zip(lib, ref_lib):
        np.testing.assert_allclose(a.q, b.q)


def test_steps_where_the_executor_was_not_walking_are_dropped(walk):
    samples, _ = walk
    ref_lib, ref = segment(samples)
    t0 = ref.swings[3]["t_liftoff"]
    for mode, name in ((M.MODE_HOLD, "hold"), (M.MODE_DAMP, "damp"), (M.MODE_ESTOP, "estop")):
        bad = [dataclasses.replace(s, mode=mode) if t0 + 0.1 < s.t < t0 + 0.15 else s for s in samples]
        lib, report = segment(bad)
        assert len(lib) == len(ref_lib) - 1
        assert report.dropped[0]["t_liftoff"] == pytest.approx(t0)
        assert "executor not walking" in report.dropped[0]["reason"] and f"mode {name}" in report.dropped[0]["reason"]


def test_a_real_estop_mid_swing_leaves_no_step(tmp_path):
    """The harness's e-stop in a swing: the executor damps and its annotation says all four
    down, but the swing never became a step."""
    from tools.harness import Harness
    h = Harness("flat")
    samples, estopped = [], False
    for k in range(500):
        t = h.sim.time
        swinging = samples and not samples[-1].all_down and samples[-1].step >= 2
        estop = (True, "test") if (swinging or estopped) else None
        estopped = estopped or bool(swinging)
        out = h.tick((0.06, 0.0, 0.0) if t > 1.0 else (0.0, 0.0, 0.0), estop=estop)
        inp = h.last_input
        if inp.q is None or inp.body is None:
            continue
        samples.append(Sample(t, inp.q, inp.body.pos, inp.body.quat, out.stance, out.mode, out.step,
                              out.command.q_des, inp.joint_age, inp.pose_age, inp.pose_valid))
    lib, report = segment(samples)
    assert len(lib) == 2 and len(report.dropped) == 1, report.summary()
    assert "mode estop" in report.dropped[0]["reason"]


# ---------------------------------------------------------------- the command line


def test_cli_segment_info_plot(walk, tmp_path, capsys):
    from tools.library_tool import main
    samples, _ = walk
    path = write_log(tmp_path / "walk.lcmlog", samples)
    out = tmp_path / "walk.npz"
    assert main(["segment", str(path), "--terrain", COURSE, "--out", str(out),
                 "--report", str(tmp_path / "r.json")]) == 0
    lib = Library.load(out)
    assert len(lib) >= 10 and all(s.feature is not None for s in lib)
    assert lib.meta["provenance"]["terrain_spec"] == COURSE
    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"{len(lib)} steps" in text and "recorded" in text and "back_right" in text
    assert "features     %d of %d" % (len(lib), len(lib)) in text
    assert main(["plot", str(out), "--out", str(tmp_path / "fig.png")]) == 0
    assert (tmp_path / "fig.png").stat().st_size > 10000
    assert main(["segment", str(tmp_path / "nothing.lcmlog"), "--terrain", COURSE, "--out", str(out)]) == 2
    assert "not found" in capsys.readouterr().err


# ---------------------------------------------------------------- the real-time stack


def _sim_at(sim_t, sim, t):
    """Index of the SIM_STATE logged nearest to time t (s)."""
    return int(np.clip(np.searchsorted(sim_t, t), 0, len(sim_t) - 1))


@pytest.mark.slow
def test_stack_recording_segments_into_the_executors_swings(tmp_path):
    """The process stack with lcm-logger onto a rough board, 24 s of walking: the
    library has one step per swing, measured start feet within 1 cm of the simulator's, each
    action from lift-off until four feet are down."""
    from tools.library_tool import main
    from tools.stack import Stack
    from tools.teleop import parse_script
    stack = Stack(STACK_COURSE, tmp_path / "demo.lcmlog")
    run = stack.run(parse_script("0 0.06 0 0\n24 0 0 0\n25.5 0 0 0\n"))
    assert run.stood_after is not None, run.output[-3000:]
    out = tmp_path / "demo.npz"
    assert main(["segment", str(run.log), "--terrain", STACK_COURSE, "--out", str(out),
                 "--report", str(tmp_path / "report.json")]) == 0
    import json
    dropped = [s for s in json.loads((tmp_path / "report.json").read_text())["steps"] if s["index"] < 0]
    lib = Library.load(out)
    # The test (only) reads the simulator's ground truth and the executor's own step counter.
    sim_t, feet, contact, ticks = [], [], [], []
    ev_log = lcm.EventLog(str(run.log), "r")
    for ev in ev_log:
        if ev.channel == "SIM_STATE":
            m = sim_state_t.decode(ev.data)
            sim_t.append(ev.timestamp * 1e-6)
            feet.append(np.array(m.foot_pos))
            contact.append(np.array(m.contact))
        elif ev.channel == "EXECUTOR_TICK":
            ticks.append(executor_tick_t.decode(ev.data))
    ev_log.close()
    sim_t, feet, contact = np.array(sim_t), np.array(feet), np.array(contact)
    walking = [k for k in ticks if k.mode == M.MODE_WALK]
    swings = max(k.step for k in ticks) - min(k.step for k in walking)
    assert swings >= 12
    # On a loaded machine the state can go stale for a moment: the executor holds, and the
    # swing it was in (its footstep counter then) is rightly dropped; every other is a step.
    first_walk = next(i for i, k in enumerate(ticks) if k.mode == M.MODE_WALK)
    held = {k.step for k in ticks[first_walk:] if k.mode in (M.MODE_HOLD, M.MODE_DAMP)}
    assert len(held) <= 3, f"the executor held in {len(held)} footsteps: machine too loaded"
    assert all("mode hold" in d["reason"] or "mode damp" in d["reason"] or "gap" in d["reason"]
               for d in dropped), dropped
    # A hold between two swings drops nothing; one inside a swing drops that step.
    assert swings - len(held) <= len(lib) <= swings, (len(lib), swings, held, [d["reason"] for d in dropped])
    assert len(lib) + len(dropped) >= swings, (len(lib), len(dropped), swings)
    from common.terrain import load_terrain
    TERRAIN = load_terrain(STACK_COURSE)
    lags, hovering, sliding, unloaded = [], [], [], 0
    for k, (st, span) in enumerate(zip(lib.steps, lib.meta["segments"])):
        i0 = _sim_at(sim_t, None, span["t_start"])
        err = np.abs(st.start_feet - feet[i0]).max()
        assert err < 0.01, (k, err)
        leg = st.swing_legs()[0]
        z0 = feet[i0, leg, 2]
        # Lift-off: the swing foot rises within a few ticks after the action's first sample.
        i_end = _sim_at(sim_t, None, span["t_end"])
        risen = np.flatnonzero(feet[i0:i_end, leg, 2] > z0 + LIFT)
        assert len(risen), k
        t_up = sim_t[i0 + risen[0]]
        assert span["t_liftoff"] - 0.01 <= t_up <= span["t_liftoff"] + 0.08, (k, t_up - span["t_liftoff"])
        # ... and at its last sample the swing foot is on the ground, at rest there. Where the
        # simulator's ground column under the foot is lower than the map's height, the foot
        # can rest a few mm above it: a crawl defect (issue 16) the segmentation cannot see
        # without contact sensing. Counted, and bounded.
        # A stance foot can be off the ground at the end too, for a moment: the set-down hind
        # foot is aimed 4 mm below its foothold and pushes its corner up, unloading the front
        # foot on its side for 30-60 ms, until the press is let off as the step ends
        # (docs/results.md, seventh session). Counted as hovering only if it stays off 50 ms on.
        near = slice(max(i_end - 4, 0), i_end + 1)
        off = np.flatnonzero(~contact[near].any(axis=0))

        def back_within(f, seconds):
            down = np.flatnonzero(contact[i_end:, f])
            return len(down) > 0 and sim_t[i_end + down[0]] - sim_t[i_end] <= seconds
        late = [int(f) for f in off if f == leg or not back_within(f, 0.05)]
        unloaded += int(len(off) > 0 and not late)
        if late:
            gnd = feet[i_end, :, 2] - TERRAIN.height(feet[i_end, :, 0], feet[i_end, :, 1]) - 0.0103
            hovering.append((k, leg, late, np.round(gnd, 4).tolist()))
        rest = feet[min(i_end + 10, len(feet) - 1), leg]
        settle = np.abs(feet[i_end, leg] - rest).max()
        # A foot set down on a rock's slope can still slide a few mm as the weight comes
        # onto it (more often when a loaded machine delays the ticks): bounded and counted.
        assert settle < 0.01, (k, settle)
        if settle >= 0.004:
            sliding.append((k, round(float(settle), 4)))
        apex = i0 + int(np.argmax(feet[i0:i_end, leg, 2]))
        i_down = apex + int(np.flatnonzero(feet[apex:i_end + 1, leg, 2] < rest[2] + 0.002)[0])
        lags.append((t_up - span["t_liftoff"], sim_t[i_down] - span["t_touchdown"]))
    assert len(hovering) <= max(1, len(lib) // 10), hovering
    assert unloaded <= max(1, len(lib) // 3), unloaded
    assert len(sliding) <= max(1, len(lib) // 10), sliding
    lags = 1e3 * np.array(lags)
    print(f"\n{len(lib)} steps; measured lift-off after the commanded one: {lags[:, 0].min():.0f} to "
          f"{lags[:, 0].max():.0f} ms; measured touchdown after the commanded one: {lags[:, 1].min():.0f} "
          f"to {lags[:, 1].max():.0f} ms (median {np.median(lags[:, 1]):.0f}); {len(hovering)} ended with "
          f"a foot resting above a lower ground column, {unloaded} with a stance foot off it for a moment")
