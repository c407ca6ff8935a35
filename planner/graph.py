"""The topological graph of section V (Algorithm 1): transferred steps joined by footstep plans.

Nodes are the start stance, the goal and every transferred step. For every node p, succ(p)
are the n steps p' whose start feet are nearest to p's final feet by the sum of Euclidean
foot distances (the goal is a candidate too, by four times its centre's distance beyond the
tolerance, the same scale). Each edge p -> p' is filled by the footstep planner when the
graph is built; its cost is roughly the number of additional steps, planned steps costing
more than recorded ones (they are the risky ones). An edge the planner cannot fill is left
out. Beyond the paper (docs/planner.md): bridges across gaps, and the footstep planner's
own plan from the start to the goal as an edge and a spine that steps join onto and off.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from common.frames import stance_frame

from .footsteps import FootstepPlan, FootstepPlanError, FootstepPlanner


@dataclass(frozen=True)
class GraphConfig:
    successors: int = 6                 # n of succ(p)
    planned_step_cost: float = 3.0      # a planned step against a recorded one (cost 1)
    recorded_step_cost: float = 1.0
    joined: float = 0.02                # every foot this close: no planned step needed, m
    progress: float = 0.01              # a step "ends nearer the goal" by at least this, m
    gap_successors: int = 2             # planned bridges across a gap from one node
    direct_goal: bool = True            # an edge start -> goal by the footstep planner alone
    spine_joins: int = 3                # stances of that plan tried for a join onto or off it
    max_gap: float = 2.0                # sum of foot distances beyond which no edge is tried, m
    goal_gap: float = 0.8               # the goal is tried from every node this near it (same metric)
    edge_expansions: int = 400          # footstep-planner budget per edge
    bridge_expansions: int = 150        # ... per bridge across a gap
    edge_time: float = 1.0              # s per edge: a bound for a stalled machine; expansions bind first


@dataclass
class Edge:
    to: int
    plan: FootstepPlan | None           # None: the stances already join
    cost: float

    @property
    def planned_steps(self) -> int:
        return 0 if self.plan is None else len(self.plan.steps)


@dataclass
class TopologicalGraph:
    start_feet: np.ndarray              # (4, 3)
    goal: np.ndarray                    # (2,) x, y
    tolerance: float
    step_start: np.ndarray              # (N, 4, 3) start feet of the transferred steps
    step_final: np.ndarray              # (N, 4, 3) final feet
    edges: dict = field(default_factory=dict)      # node -> [Edge]
    plans_tried: int = 0
    plans_failed: int = 0
    elapsed: float = 0.0

    @property
    def n_steps(self) -> int:
        return len(self.step_start)

    @property
    def START(self) -> int:
        return self.n_steps

    @property
    def GOAL(self) -> int:
        return self.n_steps + 1

    def final_feet(self, node: int) -> np.ndarray:
        return self.start_feet if node == self.START else self.step_final[node]

    def n_edges(self) -> int:
        return sum(len(v) for v in self.edges.values())


def foot_distance(a, b) -> np.ndarray:
    """Sum over the four feet of the Euclidean distances: a (..., 4, 3) against b (..., 4, 3)."""
    return np.linalg.norm(np.asarray(a, float) - np.asarray(b, float), axis=-1).sum(axis=-1)


def goal_distance(feet, goal, tolerance) -> np.ndarray:
    """The goal's place in the foot metric: four times the stance centre's distance beyond
    the tolerance (each foot must move at least that far)."""
    c = np.asarray(feet, float)[..., :2].mean(axis=-2)
    return 4.0 * np.maximum(np.linalg.norm(c - np.asarray(goal, float), axis=-1) - tolerance, 0.0)


def build_graph(step_start, step_final, start_feet, goal, tolerance: float,
                planner: FootstepPlanner, config: GraphConfig = GraphConfig(),
                progress=None) -> TopologicalGraph:
    """The graph over transferred steps (start and final feet (N, 4, 3) each), with the
    footstep planner's plans on its edges. progress(done, total) is called per node."""
    t0 = time.perf_counter()
    c = config
    S = np.asarray(step_start, float).reshape(-1, 4, 3)
    F = np.asarray(step_final, float).reshape(-1, 4, 3)
    g = TopologicalGraph(np.asarray(start_feet, float).reshape(4, 3), np.asarray(goal, float).reshape(2),
                         float(tolerance), S, F)
    n = len(S)
    sources = list(range(n)) + [g.START]
    goal_dist_final = goal_distance(F, g.goal, 0.0) if n else np.zeros(0)
    # The goal is tried from the steps near it and from the n nearest to it, however far.
    dgs = goal_distance(np.concatenate([F, g.start_feet[None]]), g.goal, g.tolerance)
    nearest_goal = {sources[i] for i in np.argsort(dgs)[:c.successors]}
    fplan = planner.cfg
    edge_cfg = dataclasses.replace(fplan, max_expansions=c.edge_expansions, time_budget=c.edge_time)
    edge_planner = FootstepPlanner(planner.terrain, edge_cfg, planner.model)
    # A bridge that finds nothing costs its whole budget, and there are other ways across.
    bridge_planner = FootstepPlanner(planner.terrain, dataclasses.replace(edge_cfg, max_expansions=c.bridge_expansions),
                                     planner.model)
    # Beyond the paper: the footstep planner's own plan from the start to the goal, with its
    # full budget, is an edge, so that the search never does worse than the planner alone.
    # Its stances are a spine that library steps join from and rejoin: where the transferred
    # steps lie in clusters further apart than an edge's budget bridges (spurious matches on
    # a flat start board, steps back home on a board further on), the search can still walk
    # the planner's steps up to a cluster, the recorded ones through it, and on.
    spine = _spine(g, planner) if c.direct_goal else None
    for k, p in enumerate(sources):
        final = g.final_feet(p)
        d = foot_distance(final[None], S) if n else np.zeros(0)
        if p < n:
            d[p] = np.inf                                # a step does not follow itself
        dg = float(goal_distance(final, g.goal, g.tolerance))
        near = [int(i) for i in np.argsort(d)[:c.successors] if d[i] <= c.max_gap]
        progressing = goal_dist_final < float(goal_distance(final, g.goal, 0.0)) - c.progress
        # succ(p): the n nearest, joined directly where they can be (each foot at most one
        # stride from the target's: one planned step per foot, no search).
        edges = [e for e in (_fill(g, p, q, final, edge_planner, c, search=False) for q in near)
                 if e is not None]
        if not any(progressing[e.to] for e in edges):
            # Beyond the paper: none of them leads nearer the goal, so also the nearest steps
            # that do, joined directly or else by the footstep planner's search; a gap wider
            # than the spacing of the steps around it is then still bridged forwards.
            # The bridges may go to the nearest ones too: they were only tried directly.
            ahead = np.flatnonzero(progressing & (d <= c.max_gap))
            ahead = [int(i) for i in ahead[np.argsort(d[ahead])[:c.successors]]]
            more = [e for e in (_fill(g, p, q, final, edge_planner, c, search=False)
                                for q in ahead if q not in near) if e is not None]
            for q in ahead if not more else ():
                e = _fill(g, p, q, final, bridge_planner, c, search=True)
                if e is not None:
                    more.append(e)
                    if len(more) >= c.gap_successors:
                        break
            edges += more
        if p == g.START and c.direct_goal:
            if spine is not None:
                edges.append(Edge(g.GOAL, spine, c.planned_step_cost * len(spine.steps)))
                edges += _onto_spine(g, spine, edge_planner, c)
        elif dg <= c.goal_gap or p in nearest_goal:
            edge = _fill(g, p, g.GOAL, final, edge_planner, c, search=True)
            if edge is not None:
                edges.append(edge)
        if p != g.START and spine is not None:
            edge = _off_spine(g, p, final, spine, edge_planner, c)
            if edge is not None:
                edges.append(edge)
        g.edges[p] = edges
        if progress is not None:
            progress(k + 1, len(sources))
    g.elapsed = time.perf_counter() - t0
    return g


def _fill(g, p, q, final, planner, c, search: bool) -> Edge | None:
    """The edge p -> q with its footstep plan, or None when the planner cannot fill it."""
    arrive = 0.0 if q == g.GOAL else c.recorded_step_cost
    if q == g.GOAL:
        fr = stance_frame(final)
        if math.hypot(fr.x - g.goal[0], fr.y - g.goal[1]) <= g.tolerance:
            return Edge(q, None, arrive)
    elif np.all(np.linalg.norm(final - g.step_start[q], axis=-1) <= c.joined):
        return Edge(q, None, arrive)
    g.plans_tried += 1
    try:
        if q == g.GOAL:
            plan = planner.plan(final, goal=g.goal, tolerance=g.tolerance)
        else:
            plan = planner.plan(final, target_feet=g.step_start[q], search=search)
    except FootstepPlanError:
        g.plans_failed += 1
        return None
    return Edge(q, plan, arrive + c.planned_step_cost * len(plan.steps))


def _spine(g, planner) -> FootstepPlan | None:
    """The footstep planner's plan from the start stance to the goal, or None."""
    g.plans_tried += 1
    try:
        return planner.plan(g.start_feet, goal=g.goal, tolerance=g.tolerance)
    except FootstepPlanError:
        g.plans_failed += 1
        return None


def _spine_stances(g, spine) -> np.ndarray:
    """(m + 1, 4, 3): the start stance and the stance after each step of the spine."""
    return np.array([g.start_feet] + [s.end_feet for s in spine.steps])


def _part(steps) -> FootstepPlan:
    """Steps of the spine and a join as one plan."""
    return FootstepPlan(list(steps), sum(s.cost for s in steps), 0, 0.0)


def _join(g, a, b, planner, c) -> list | None:
    """The planned steps from stance a straight onto stance b (each foot within a stride of
    its target; none when they already join), or None."""
    if np.all(np.linalg.norm(a - b, axis=-1) <= c.joined):
        return []
    g.plans_tried += 1
    try:
        return planner.plan(a, target_feet=b, search=False).steps
    except FootstepPlanError:
        g.plans_failed += 1
        return None


def _onto_spine(g, spine, planner, c) -> list:
    """Edges start -> q: the spine's steps up to one of its stances near q's start, then a
    direct join onto q's, for every transferred step q that has one."""
    stances = _spine_stances(g, spine)
    out = []
    for q in range(g.n_steps):
        for k in np.argsort(foot_distance(stances, g.step_start[q][None]))[:c.spine_joins]:
            join = _join(g, stances[k], g.step_start[q], planner, c)
            if join is not None:
                steps = spine.steps[:k] + join
                out.append(Edge(q, _part(steps), c.recorded_step_cost + c.planned_step_cost * len(steps)))
                break
    return out


def _off_spine(g, p, final, spine, planner, c) -> Edge | None:
    """The edge p -> goal: a direct join from p's final stance onto one of the spine's
    stances near it, then the spine's steps from there to the goal; None if none joins."""
    stances = _spine_stances(g, spine)
    for k in np.argsort(foot_distance(stances, final[None]))[:c.spine_joins]:
        join = _join(g, final, stances[k], planner, c)
        if join is not None:
            steps = join + spine.steps[k:]
            return Edge(g.GOAL, _part(steps), c.planned_step_cost * len(steps))
    return None
