"""Search-time matching (planner.graph.anchored_steps): the source library's steps placed at
the stance a graph node ends in, wherever their terrain feature matches there, and chained
by the search into plans with fewer planned steps than the footstep planner alone."""

from __future__ import annotations

import numpy as np
import pytest

from common.frames import Pose
from common.terrain import load_terrain
from planner.features import start_feature
from planner.footsteps import FootstepPlanner
from planner.graph import AnchorConfig, GraphConfig, anchored_steps, anchors_from_library, placed_step, rigid_fit
from planner.plan import PlanConfig, nominal_stance, plan_from_library
from planner.transfer import DEFAULT_THRESHOLD

Y = 0.305


@pytest.fixture(scope="module")
def shipped():
    from tools.eval import source_library
    return source_library().library


@pytest.fixture(scope="module")
def anchors(shipped):
    return anchors_from_library(shipped)


def flat_step(anchors) -> int:
    """A source step recorded on flat ground: its feature scores under the threshold against a
    flat window."""
    flat = anchors.basis.project(np.zeros(anchors.basis.grid.size))
    score = ((anchors.proj - flat) ** 2).sum(axis=1)
    i = int(np.argmin(score))
    assert score[i] <= DEFAULT_THRESHOLD
    return i


def test_rigid_fit_recovers_a_motion():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(5, 4, 2)) * 0.1
    yaw = rng.uniform(-1, 1, 5)
    t = rng.normal(size=(5, 2))
    c, s = np.cos(yaw), np.sin(yaw)
    B = np.stack([c[:, None] * A[..., 0] - s[:, None] * A[..., 1], s[:, None] * A[..., 0] + c[:, None] * A[..., 1]],
                 axis=-1) + t[:, None]
    for k in range(5):
        y, tt = rigid_fit(A[k:k + 1], B[k])
        assert y[0] == pytest.approx(yaw[k], abs=1e-9)
        assert tt[0] == pytest.approx(t[k], abs=1e-9)


def test_a_flat_step_is_placed_where_the_robot_stands_on_flat_ground(anchors):
    flat = load_terrain("flat,flat")
    i = flat_step(anchors)
    # The step's own start stance, moved onto the flat course by a known motion.
    T = Pose.from_xyz_yaw(0.0, 0.0, 0.0, 0.3)
    src = anchors.start[i]
    moved = T.apply(src - np.r_[src[:, :2].mean(axis=0), 0.0])
    stance = moved + np.r_[0.6, Y, 0.0]
    # Heights as transfer sets them: the step's feet above the mean of its window, on this map's.
    stance[:, 2] = src[:, 2] - anchors.mean[i] + float(flat.height(0.6, Y))
    cfg = AnchorConfig(crawl_order=False, successors=200)
    found = {p.step: p for p in anchored_steps(anchors, stance, flat, (2.0, Y), -1, cfg)}
    assert i in found
    p = found[i]
    assert p.score <= anchors.threshold and p.fit <= 1e-6 + 0.005
    assert np.allclose(p.start[:, :2], stance[:, :2], atol=1e-6)
    step = placed_step(anchors, p)
    assert step.origin == "transferred" and step.source_step == int(anchors.index[i])
    assert np.allclose(step.start_feet, p.start, atol=1e-9)
    assert np.allclose(step.final_feet(), p.final, atol=1e-6)
    # Every step matched there scores under the threshold when sampled afresh, and leads on.
    for q in found.values():
        f, _ = start_feature(flat, q.start, anchors.basis.grid)
        assert float(((anchors.basis.project(f) - anchors.proj[q.step]) ** 2).sum()) <= anchors.threshold + 1e-9
        assert np.hypot(*(q.final[:, :2].mean(axis=0) - (2.0, Y))) < np.hypot(*(stance[:, :2].mean(axis=0) - (2.0, Y)))


def test_no_step_is_placed_where_its_terrain_does_not_match(anchors):
    rocks = load_terrain("rocks1")
    flat = load_terrain("flat")
    i = flat_step(anchors)
    cfg = AnchorConfig(crawl_order=False, successors=200)
    for hm in (rocks, flat):
        stance = nominal_stance(hm, 0.3, Y, 0.0)
        found = anchored_steps(anchors, stance, hm, (0.6, Y), -1, cfg)
        for q in found:
            f, _ = start_feature(hm, q.start, anchors.basis.grid)
            assert float(((anchors.basis.project(f) - anchors.proj[q.step]) ** 2).sum()) <= anchors.threshold + 1e-9
        if hm is rocks:
            assert i not in {q.step for q in found}
        else:
            assert found


@pytest.fixture(scope="module")
def course_plan(shipped):
    terrain = load_terrain("flat,rocks1")
    start = nominal_stance(terrain, 0.25, Y, 0.0)
    cfg = PlanConfig(graph=GraphConfig(edge_time=600.0))
    res = plan_from_library(shipped, None, terrain, start, (1.0, Y), cfg)
    alone = FootstepPlanner(terrain).plan(start, goal=(1.0, Y), tolerance=cfg.tolerance - cfg.goal_margin)
    return res, alone, terrain


def test_the_plan_walks_matched_steps_where_they_match_and_needs_fewer_planned_steps(course_plan, anchors):
    res, alone, terrain = course_plan
    rep = res.report
    assert rep["graph"]["anchored_on_path"] > 0
    assert rep["planned_steps"] < len(alone.steps)
    assert rep["graph"]["anchored"] <= AnchorConfig().max_steps + AnchorConfig().successors
    steps = res.library.steps
    by_source = {int(j): k for k, j in enumerate(anchors.index)}
    for st in steps:
        if st.origin == "planned":
            continue
        # Honest: the feature where it now starts matches the one it was recorded on.
        f, _ = start_feature(terrain, st.start_feet, anchors.basis.grid)
        k = by_source[st.source_step]
        assert float(((anchors.basis.project(f) - anchors.proj[k]) ** 2).sum()) <= anchors.threshold + 1e-9
        assert np.hypot(*(st.final_feet()[:, :2].mean(axis=0) - (1.0, Y))) <= \
            np.hypot(*(st.start_feet[:, :2].mean(axis=0) - (1.0, Y))) + 0.005
    # The stances chain, and the plan ends in the goal region.
    for a, b in zip(steps, steps[1:]):
        assert np.all(np.linalg.norm(a.final_feet() - b.start_feet, axis=1) <= 0.02 + 1e-6)
    assert np.hypot(*(steps[-1].final_feet()[:, :2].mean(axis=0) - (1.0, Y))) <= 0.05


def test_without_matching_the_plan_is_as_before(shipped):
    """AnchorConfig(enabled=False): the graph and search of Algorithm 1 alone."""
    terrain = load_terrain("flat,rocks1")
    start = nominal_stance(terrain, 0.25, Y, 0.0)
    off = PlanConfig(graph=GraphConfig(edge_time=600.0, anchor=AnchorConfig(enabled=False)))
    res = plan_from_library(shipped, None, terrain, start, (1.0, Y), off)
    assert res.report["graph"]["anchored"] == 0 and "anchors" not in res.report["timings_s"]


def test_a_library_that_matches_nowhere_plans_as_the_footstep_planner(shipped):
    terrain = load_terrain("rocks1,rocks2")
    start = nominal_stance(terrain, 0.25, Y, 0.0)
    cfg = PlanConfig(graph=GraphConfig(edge_time=600.0))
    res = plan_from_library(shipped, None, terrain, start, (0.9, Y), cfg, transfer_kw={"threshold": 0.0})
    alone = FootstepPlanner(terrain).plan(start, goal=(0.9, Y), tolerance=cfg.tolerance - cfg.goal_margin)
    assert res.report["transfer"]["matched"] == 0 and res.report["library_steps"] == 0
    assert res.report["planned_steps"] == len(alone.steps)


def test_the_weighted_search_never_costs_more_than_the_planners_own_plan():
    """Weighted A* (AnchorConfig.weight) may miss the cheapest path, but the goal leaves the
    queue at the lowest cost it was reached by: never above the edge start -> goal."""
    from planner.graph import Edge, TopologicalGraph
    from planner.search import search
    feet = nominal_stance(load_terrain("flat"), 0.2, Y, 0.0)
    ahead = feet + np.r_[0.3, 0.0, 0.0]
    g = TopologicalGraph(feet, np.array([0.5, Y]), 0.03, ahead[None], ahead[None])
    g.edges = {g.START: [Edge(g.GOAL, None, 10.0), Edge(0, None, 1.0)], 0: [Edge(g.GOAL, None, 20.0)]}
    for weight in (1.0, 2.0, 5.0):
        found = search(g, 3.0, 0.11, weight=weight)
        assert found.cost == 10.0 and found.nodes == [g.START, g.GOAL]
