"""Transfer and search on a modified course (the paper's Figs. 9 and 10): steps walked on a
course are transferred onto the same course with its last board replaced by rocks; the
plan reaches the goal, keeps the library's steps where the terrain is unchanged and plans
steps where nothing matched, and every stance on it is feasible, checked here with the
closed-form IK and plain geometry, not with the planner's own bookkeeping."""

from __future__ import annotations

import json

import numpy as np
import pytest

from common.errors import KinematicsError
from common.frames import Pose, quat_normalize
from common.kinematics import leg_ik
from common.library import Library
from common.terrain import load_terrain
from planner.__main__ import main as planner_main
from planner.footsteps import FootstepConfig
from planner.plan import PlanError, nominal_stance, plan_from_library, plan_transferred
from planner.synthetic import walking_library
from test_footsteps import assert_step_feasible

SOURCE = "flat,rocks1,logs1,flat"
MODIFIED = "flat,rocks1,logs1,rocks2"      # the last board: new rocks where it was flat
Y = 0.305
GOAL = (2.2, Y)


@pytest.fixture(scope="module")
def walks():
    source = load_terrain(SOURCE)
    lib = walking_library(source, [(0.25, 0.2, 0.0, 2.2, 0.2), (0.25, 0.3, 0.1, 2.2, 0.3),
                                   (0.25, 0.4, -0.1, 2.2, 0.4)], name="walks")
    lib.terrain = SOURCE
    return lib


@pytest.fixture(scope="module")
def planned(walks):
    source, modified = load_terrain(SOURCE), load_terrain(MODIFIED)
    start = nominal_stance(modified, 0.25, Y, 0.0)
    return plan_from_library(walks, source, modified, start, GOAL), modified


def test_the_plan_reaches_the_goal_with_library_steps_where_the_terrain_is_unchanged(planned):
    res, modified = planned
    lib = res.library
    end = lib.steps[-1].final_feet()[:, :2].mean(axis=0)
    assert np.hypot(*(end - GOAL)) <= 0.05 + 1e-9
    changed_from = 3 * modified.extent[1] / 4                    # the fourth board
    library_steps = [s for s in lib.steps if s.origin != "planned"]
    planned_steps = [s for s in lib.steps if s.origin == "planned"]
    assert len(library_steps) >= 30 and planned_steps
    assert all(s.final_feet()[:, 0].max() < changed_from + 0.02 for s in library_steps)
    assert any(s.start_feet[:, 0].mean() > changed_from for s in planned_steps)
    assert res.report["library_steps"] == len(library_steps)
    # No spurious step leading away from the goal.
    for s in library_steps:
        d0 = np.hypot(*(s.start_feet[:, :2].mean(axis=0) - GOAL))
        d1 = np.hypot(*(s.final_feet()[:, :2].mean(axis=0) - GOAL))
        assert d1 <= d0 + 0.005
    # The stances chain: each step starts where the one before it ended.
    for a, b in zip(lib.steps, lib.steps[1:]):
        assert np.all(np.linalg.norm(a.final_feet() - b.start_feet, axis=1) <= 0.02 + 1e-6)


def test_every_stance_on_the_plan_is_feasible(planned):
    res, _ = planned
    from planner.footsteps import PlannedStep
    cfg = FootstepConfig()
    for s in res.library.steps:
        if s.origin == "planned":
            x, y, z, yaw = s.planned_body
            pitch = float(np.arcsin(-np.clip(2 * (s.start_body_quat[0] * s.start_body_quat[2]
                                                  - s.start_body_quat[3] * s.start_body_quat[1]), -1, 1)))
            step = PlannedStep(int(np.flatnonzero(np.linalg.norm(s.final_feet() - s.start_feet, axis=1) > 1e-9)[0]),
                               s.start_feet, s.final_feet(), np.array([x, y, z]), yaw, -pitch, 1.0)
            assert_step_feasible(step, cfg)
        else:
            fb = Pose(s.start_body_pos, quat_normalize(s.start_body_quat)).apply_inverse(s.start_feet)
            for leg in range(4):
                try:
                    leg_ik(leg, fb[leg])
                except KinematicsError as e:
                    pytest.fail(f"library step from {s.source_library}:{s.source_step}: {e}")


def test_the_command_writes_plan_report_and_figure(tmp_path, walks):
    src = walks.save(tmp_path / "walks.npz")
    out = tmp_path / "plan.npz"
    code = planner_main(["plan", "--library", str(src), "--terrain", MODIFIED, "--start", "0.25,0.305,0",
                         "--goal", "2.2,0.305", "--out", str(out), "--figure", str(tmp_path / "plan.png")])
    assert code == 0
    plan = Library.load(out)
    report = json.loads((tmp_path / "plan.report.json").read_text())
    assert report["steps"] == len(plan) and plan.plan_id == report["plan_id"] > 0
    assert {"transfer", "graph", "search"} <= set(report["timings_s"])
    assert report["graph"]["edges"] > 0 and report["path"][0]["step"] == 0
    assert (tmp_path / "plan.png").stat().st_size > 10000
    # Bad input: exit 2 with the reason, nothing written.
    for args, why in ((["--goal", "9,0.3"], "off the map"), (["--goal", "1,x"], "expected X,Y"),
                      (["--start", "5,0.3"], "off the map")):
        bad = tmp_path / "bad.npz"
        argv = ["plan", "--library", str(src), "--terrain", MODIFIED, "--start", "0.25,0.305",
                "--goal", "2.2,0.305", "--out", str(bad)]
        for k in range(0, len(args), 2):
            argv[argv.index(args[k]) + 1] = args[k + 1]
        assert planner_main(argv) == 2
        assert not bad.exists()


def test_no_step_left_after_transfer_is_a_clear_failure(walks):
    """Without search-time matching (GraphConfig.anchor) nothing is left to plan with; with it
    (the default) the plan is the footstep planner's (tests/test_anchor.py)."""
    from planner.graph import AnchorConfig, GraphConfig
    from planner.plan import PlanConfig
    source = load_terrain(SOURCE)
    other = load_terrain("steps1,steps1")
    with pytest.raises(PlanError, match="nothing to plan with"):
        plan_from_library(walks, source, other, nominal_stance(other, 0.25, Y, 0.0), (1.0, Y),
                          PlanConfig(graph=GraphConfig(anchor=AnchorConfig(enabled=False))),
                          transfer_kw={"threshold": 0.0})
    with pytest.raises(PlanError, match="off the map"):
        plan_transferred(Library([]), other, nominal_stance(other, 0.25, Y, 0.0), (3.0, Y))


def test_the_planner_service_fails_with_the_reason_and_never_a_plan():
    """The process's core: a library nothing of which matches, a goal off the map, a
    malformed goal, no fresh state: each an outcome or error that says why."""
    from lcmtypes import goal_t
    from planner.service import FAILED, PlannerService, ServiceConfig
    from tools.goal import goal_message
    flat = load_terrain("flat,flat")
    walks = walking_library(flat, [(0.25, Y, 0.0, 0.6, Y)], name="flat walk")
    other = load_terrain("steps1,steps1")
    start = nominal_stance(other, 0.25, Y, 0.0)
    service = PlannerService(other, walks, flat, ServiceConfig(transfer_threshold=0.0))
    out = service.plan(service.goal_from(goal_message(0.9, Y), 0.0), start)
    assert out.state == FAILED and "nothing to plan with" in out.reason and out.library is None
    out = PlannerService(other).plan(service.goal_from(goal_message(9.0, Y), 0.0), start)
    assert out.state == FAILED and "off the map" in out.reason and out.library is None
    bad = goal_t()
    bad.utime, bad.pos, bad.yaw, bad.tolerance = 0, [0.5, 0.3, 0.0], 0.0, -1.0
    with pytest.raises(PlanError, match="tolerance"):
        service.goal_from(bad, 0.0)
    with pytest.raises(PlanError, match="no JOINT_STATE"):
        service.start_stance(None, float("inf"), None, float("inf"))
