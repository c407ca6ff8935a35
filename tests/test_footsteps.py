"""The footstep planner, the topological graph and the search (planner/footsteps.py,
planner/graph.py, planner/search.py), checked independently of their own bookkeeping: the
closed-form IK of common.kinematics for reach, plain geometry for support."""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest

from common.errors import KinematicsError
from common.frames import Pose, quat_from_rpy
from common.kinematics import feet_body, leg_ik
from common.model import standing_pose
from common.terrain import load_terrain
from planner.footsteps import (SWING_ORDER, FootstepConfig, FootstepPlanError, FootstepPlanner,
                               inset_triangle, reachable)
from planner.graph import GraphConfig, build_graph
from planner.search import SearchError, search


def stance(terrain, x, y, yaw=0.0):
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.array([[0.08, 0.085], [0.08, -0.085], [-0.08, 0.085], [-0.08, -0.085]])
    xy = local @ np.array([[c, s], [-s, c]]) + (x, y)
    return np.column_stack([xy, terrain.height(xy[:, 0], xy[:, 1]) + 0.0103])


def cross2(a, b) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def margin_in_triangle(p, tri) -> float:
    """Signed distance of p inside the triangle (positive inside), by its three edges."""
    tri = np.asarray(tri, float)
    area = cross2(tri[1] - tri[0], tri[2] - tri[0])
    if area < 0:
        tri = tri[[0, 2, 1]]
    d = []
    for i in range(3):
        a, b = tri[i], tri[(i + 1) % 3]
        e = b - a
        d.append(cross2(e, p - a) / np.linalg.norm(e))
    return float(min(d))


def assert_step_feasible(step, cfg: FootstepConfig):
    """The swing leg's step is statically feasible at its own body placement: the centre of
    mass inside the other three feet's triangle by the margin, every foot (the swing foot at
    lift-off and touchdown) reachable by the leg's IK inside the joint limits."""
    body = Pose(step.body_pos, quat_from_rpy(0.0, step.body_pitch, step.body_yaw))
    others = [i for i in range(4) if i != step.leg]
    assert np.allclose(step.start_feet[others], step.end_feet[others]), "only the swing foot moves"
    com = body.apply(np.array([*cfg.com_offset, 0.0]))[:2]
    assert margin_in_triangle(com, step.start_feet[others, :2]) >= cfg.margin - 1e-6
    for feet in (step.start_feet, step.end_feet):
        fb = body.apply_inverse(feet)
        for leg in range(4):
            leg_ik(leg, fb[leg])                    # raises KinematicsError when out of reach


@pytest.fixture(scope="module")
def course():
    return load_terrain("flat,rocks1,logs1")


def test_vectorised_reach_agrees_with_the_closed_form_ik():
    rng = np.random.default_rng(1)
    fb = feet_body(standing_pose())
    for leg in range(4):
        pts = fb[leg] + rng.uniform(-0.07, 0.07, (600, 3))
        got = reachable(leg, pts)
        for p, ok in zip(pts, got):
            try:
                q = leg_ik(leg, p)
                ik = True
            except KinematicsError:
                ik = False
            if ok:
                assert ik, (leg, p)
            elif ik:
                # The only other solutions are the folded-up branch, never a walking pose.
                assert q[0] * (1 if leg % 2 == 0 else -1) < -0.3 or abs(q[0]) > 0.3, (leg, p, q)
        assert 0.2 < got.mean() < 0.9


def test_inset_triangle_shrinks_by_the_margin():
    tri = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    small = inset_triangle(tri, 0.1)
    for p in small:
        assert margin_in_triangle(p, tri) == pytest.approx(0.1, abs=1e-9)
    assert inset_triangle(tri, 0.5) is None


def test_plan_to_a_goal_on_rough_ground_is_feasible_step_by_step(course):
    y = 0.305
    p = FootstepPlanner(course)
    plan = p.plan(stance(course, 0.25, y), goal=(1.5, y), tolerance=0.05)
    centre = plan.final_feet[:, :2].mean(axis=0)
    assert np.hypot(*(centre - (1.5, y))) <= 0.05
    assert len(plan.steps) >= 4 * (1.25 - 0.05) / p.cfg.max_stride - 1e-9   # no foot leaps
    for a, b in zip(plan.steps, plan.steps[1:]):
        assert np.allclose(a.end_feet, b.start_feet)
        assert a.leg != b.leg
    for st in plan.steps:
        assert np.hypot(*(st.end_feet[st.leg, :2] - st.start_feet[st.leg, :2])) <= p.cfg.max_stride + 1e-9
        ground = course.height(st.end_feet[st.leg, 0], st.end_feet[st.leg, 1]) + 0.0103
        assert st.end_feet[st.leg, 2] == pytest.approx(float(ground), abs=1e-9)
        assert_step_feasible(st, p.cfg)


def test_plan_to_a_target_stance_ends_on_it_whatever_the_leg_order(course):
    p = FootstepPlanner(course)
    start = stance(course, 0.3, 0.3)
    target = stance(course, 0.5, 0.33, 0.1)
    target[[0, 3]] += (0.015, 0.0, 0.0)             # an irregular stance
    plan = p.plan(start, target_feet=target)
    assert np.all(np.linalg.norm(plan.final_feet - target, axis=1) <= 0.02)
    for st in plan.steps:
        assert_step_feasible(st, p.cfg)
    # One foot off: one step, that foot.
    near = start.copy()
    near[2, 0] += 0.05
    one = p.plan(start, target_feet=near)
    assert [s.leg for s in one.steps] == [2]


def _in_crawl_order(legs) -> bool:
    after = dict(zip(SWING_ORDER, SWING_ORDER[1:] + SWING_ORDER[:1]))
    return all(after[a] == b for a, b in pairwise(legs))


def test_plans_swing_the_legs_in_the_crawls_order(course):
    """The crawl walks the plan: in its cyclic order (back right, front right, back left,
    front left) each step asks for the body shift the crawl makes anyway."""
    p = FootstepPlanner(course)
    plan = p.plan(stance(course, 0.25, 0.305), goal=(1.0, 0.305), tolerance=0.03)
    legs = [s.leg for s in plan.steps]
    assert len(legs) > 8 and _in_crawl_order(legs)
    # To a target: feet already on the target's are passed over, the rest keep the order.
    start = stance(course, 0.3, 0.3)
    target = start.copy()
    target[[0, 1], 0] += (0.13, 0.06)                # front left more than a stride ahead
    plan = p.plan(start, target_feet=target)
    assert np.all(np.linalg.norm(plan.final_feet - target, axis=1) <= 0.02)
    assert {s.leg for s in plan.steps} == {0, 1}
    # The free order is still there for whoever wants it.
    free = FootstepPlanner(course, FootstepConfig(crawl_order=False))
    assert free.plan(stance(course, 0.25, 0.305), goal=(1.0, 0.305), tolerance=0.03).steps


def test_budgets_and_bad_input_fail_clearly(course):
    p = FootstepPlanner(course, FootstepConfig(max_expansions=3))
    with pytest.raises(FootstepPlanError, match="3 expansions"):
        p.plan(stance(course, 0.25, 0.3), goal=(1.5, 0.3))
    p = FootstepPlanner(course, FootstepConfig(time_budget=1e-6))
    with pytest.raises(FootstepPlanError, match="time budget"):
        p.plan(stance(course, 0.25, 0.3), goal=(1.5, 0.3))
    p = FootstepPlanner(course)
    with pytest.raises(FootstepPlanError, match="not on the map"):
        p.plan(stance(course, 0.25, 0.3), goal=(5.0, 0.3))
    bad = stance(course, 0.25, 0.3)
    bad[1, 0] = np.nan
    with pytest.raises(FootstepPlanError, match="non-finite"):
        p.plan(bad, goal=(1.0, 0.3))


def _crawl(course, x0, x1, y):
    p = FootstepPlanner(course)
    demo = p.plan(stance(course, x0, y), goal=(x1, y), tolerance=0.03)
    S = np.array([s.start_feet for s in demo.steps])
    F = np.array([s.end_feet for s in demo.steps])
    return p, S, F


def test_search_fills_a_gap_and_leaves_steps_that_lead_away(course):
    y = 0.305
    p, S, F = _crawl(course, 0.25, 1.5, y)
    n = len(S)
    keep = np.r_[0:12, 24:n]                         # a gap of 12 steps (about 0.3 m)
    S, F = S[keep], F[keep]
    back = slice(3, 7)                               # spurious: the same steps, walked backwards
    S2, F2 = np.concatenate([S, F[back]]), np.concatenate([F, S[back]])
    g = build_graph(S2, F2, stance(course, 0.25, y), (1.5, y), 0.05, p)
    r = search(g, planned_step_cost=3.0, max_stride=p.cfg.max_stride)
    used = [i.step for i in r.items if i.kind == "library"]
    assert all(u < len(S) for u in used), used       # no spurious step
    assert used == sorted(used) and len(used) >= len(S) - 3, used    # forwards, nearly all
    kinds = "".join("l" if i.kind == "library" else "p" for i in r.items)
    assert kinds.startswith("l" * 12) and "p" in kinds[12:] and kinds.endswith("l")
    for item in r.items:
        if item.kind == "planned":
            assert_step_feasible(item.planned, p.cfg)
    # The stances chain: each item starts where the one before it ended (within 2 cm).
    feet = stance(course, 0.25, y)
    for item in r.items:
        start = S2[item.step] if item.kind == "library" else item.planned.start_feet
        end = F2[item.step] if item.kind == "library" else item.planned.end_feet
        assert np.all(np.linalg.norm(start - feet, axis=1) <= 0.02 + 1e-9)
        feet = end
    assert np.hypot(*(feet[:, :2].mean(axis=0) - (1.5, y))) <= 0.05 + 1e-9


def test_search_says_when_nothing_reaches_the_goal(course):
    p, S, F = _crawl(course, 0.25, 0.6, 0.305)
    g = build_graph(S, F, stance(course, 0.25, 0.305), (1.5, 0.305), 0.05,
                    FootstepPlanner(course, FootstepConfig(max_expansions=10)), GraphConfig(edge_expansions=10))
    with pytest.raises(SearchError, match="no path to the goal"):
        search(g, planned_step_cost=3.0, max_stride=0.11)


def test_steps_far_from_the_start_are_reached_along_the_planners_own_plan(course):
    """Recorded steps in a cluster further from the start than an edge's budget bridges (the
    transferred steps on a board further on, none between): the search walks the footstep
    planner's own steps up to the cluster, the recorded ones through it, and on to the goal,
    with fewer planned steps than the planner alone."""
    y = 0.305
    p, S, F = _crawl(course, 0.7, 1.25, y)           # 0.45 m beyond the start
    start, goal = stance(course, 0.25, y), (1.45, y)
    alone = p.plan(start, goal=goal, tolerance=0.03)
    g = build_graph(S, F, start, goal, 0.03, p)
    r = search(g, planned_step_cost=3.0, max_stride=p.cfg.max_stride)
    kinds = "".join("l" if i.kind == "library" else "p" for i in r.items)
    assert r.library_steps >= len(S) - 3 and r.planned_steps < len(alone.steps) - 10, kinds
    assert kinds.startswith("p") and "l" * (len(S) - 3) in kinds
    feet = start
    for item in r.items:                             # the stances chain (within 2 cm)
        s0 = S[item.step] if item.kind == "library" else item.planned.start_feet
        assert np.all(np.linalg.norm(s0 - feet, axis=1) <= 0.02 + 1e-9)
        feet = F[item.step] if item.kind == "library" else item.planned.end_feet
    assert np.hypot(*(feet[:, :2].mean(axis=0) - goal)) <= 0.03 + 1e-9
    # Without the joins onto and off the planner's plan the cluster is out of reach.
    g = build_graph(S, F, start, goal, 0.03, p, GraphConfig(spine_joins=0))
    assert search(g, planned_step_cost=3.0, max_stride=p.cfg.max_stride).library_steps == 0
