"""Faults injected into the real process stack while the robot walks (tools/faults.py): one
test per row of `trajlib faults`, in its shorter form, each with the row's bound.

Each run is the launcher's stack of config/sim.toml on its own ports with lcm-logger
recording; the recording must be readable by lcm.EventLog to its end with no message lost
before the fault. The mocap drop-outs and the kills of the planner and the mocap bridge
share one stack, one after the other (each measured up to the next). CAN loss runs at 5 and
10 %: 1 % is in the full table (`trajlib faults --only "CAN loss 1"`), bounded by 5 %.

The log: read to its end, nothing lost on the way (a JOINT_COMMAND missing from it before
the fault must have reached a second listener on the bus: sent, and lost by the recorder),
and lcm-logger's own losses bounded: with normal scheduling
on the shared 2-core machine it lost 2-47 of about 700 commands in some runs that the other
listener all received; under SCHED_FIFO (config/sim.toml's RT_PRIORITY) none in the runs
measured (docs/results.md, "Faults"). The table reports them exactly.
"""

import math

import pytest

from tools.faults import SEQUENCE_KINDS, faults, run_fault, run_sequence

pytestmark = pytest.mark.slow

SHORT = {f.name: f for f in faults(short=True)}


LOGGER_LOSS_BOUND = 0.02     # of the JOINT_COMMANDs before the fault, lost by lcm-logger alone


def explain(row):
    return f"{row.fault}: {row.reaction}; log {row.log}; {row.details}"


def assert_log(row):
    c = row.check
    assert c is not None and c.readable, explain(row)
    assert c.lost_before_fault <= LOGGER_LOSS_BOUND * max(1, c.commands_before_fault), explain(row)
    # Commands missing from the recording were sent: the second listener got them (the
    # recorder lost them). The listener is the test's own process, with normal scheduling:
    # starved on a loaded machine it can miss some itself, which says nothing of the stack.
    if c.lost_before_fault:
        assert row.details.get("missing_at_second_listener") == 0, explain(row)


@pytest.fixture(scope="module")
def sequence_rows(tmp_path_factory):
    seq = [f for f in SHORT.values() if f.kind in SEQUENCE_KINDS]
    return {r.fault: r for r in run_sequence(seq, tmp_path_factory.mktemp("faults"))}


def run_one(name, tmp_path):
    row = run_fault(SHORT[name], tmp_path)
    if SHORT[name].kind != "kill_launcher":
        assert_log(row)
    return row


def test_can_loss_5_percent_walks_on(tmp_path):
    row = run_one("CAN loss 5 %", tmp_path)
    assert row.reaction.startswith("walked on") and row.walked_m > 0.05 and not row.fell, explain(row)


def test_can_loss_10_percent_walks_on_or_stops_safely(tmp_path):
    row = run_one("CAN loss 10 %", tmp_path)
    assert row.reaction.startswith(("walked on", "stopped safely")) and not row.fell, explain(row)


def test_silent_actuator_is_flagged_and_the_executor_damps(tmp_path):
    row = run_one("silent actuator (knee FR)", tmp_path)
    assert row.details.get("walking_at_fault"), explain(row)
    assert row.time_ms < 100.0, explain(row)                       # flagged within 100 ms
    assert not math.isnan(row.details["damp_ms"]) and not row.fell, explain(row)   # sat down, not fell


@pytest.mark.parametrize("name", ["mocap drop-out 1 frame", "mocap drop-out 5 frames"])
def test_short_mocap_dropouts_never_damp(sequence_rows, name):
    row = sequence_rows[name]
    assert "damp" not in row.details.get("modes", ["?"]), explain(row)
    assert row.time_ms < row.bound_ms and not row.fell, explain(row)   # walking again within 1 s
    assert_log(row)


def test_one_second_mocap_dropout_holds_damps_and_recovers(sequence_rows):
    row = sequence_rows["mocap drop-out 1 s"]
    d = row.details
    assert d["hold_ms"] < d["damp_ms"] < 1200.0, explain(row)
    # Walking (or standing, after the rise from sitting) again once the pose is back, no e-stop.
    assert d["recover_ms"] < 5000.0 and not row.fell, explain(row)
    assert_log(row)


def test_kill_planner_mid_walk_the_walk_goes_on(sequence_rows):
    row = sequence_rows["kill -9 planner"]
    assert row.reaction.startswith("walked on") and not row.fell, explain(row)
    assert_log(row)


def test_kill_mocap_bridge_mid_walk_holds_then_damps(sequence_rows):
    row = sequence_rows["kill -9 mocap bridge"]
    assert row.details["hold_ms"] < row.details["damp_ms"] < 1200.0, explain(row)
    assert_log(row)


def test_kill_executor_mid_walk_driver_damps_then_goes_limp(tmp_path):
    row = run_one("kill -9 executor", tmp_path)
    assert row.time_ms < 60.0, explain(row)
    assert row.details["limp_ms"] < 1100.0, explain(row)


def test_kill_driver_mid_walk_actuators_time_out(tmp_path):
    row = run_one("kill -9 driver", tmp_path)
    assert row.time_ms < row.bound_ms, explain(row)          # the firmware's 50 ms, seen in SIM_STATE
    assert not math.isnan(row.details["damp_ms"]), explain(row)            # the executor damps too


def test_kill_launcher_leaves_no_orphan(tmp_path):
    row = run_one("kill -9 launcher", tmp_path)
    assert row.details.get("children", 0) >= 5, explain(row)
    assert row.details["orphans"] == 0, explain(row)
