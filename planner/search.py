"""Best-first search through the topological graph, from the start stance to the goal.

A* with an admissible heuristic: the goal's distance from a node's final stance centre,
less the tolerance, over the most progress any unit of cost can make (a recorded step moves
the stance centre at most as far as the longest recorded step does, a planned step at most a
quarter of a stride). The result is the final library of Algorithm 1: every step on the path
and every planned step between them, in order.
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass

import numpy as np

from common.errors import TrajlibError

from .graph import Edge, TopologicalGraph


class SearchError(TrajlibError):
    """No path through the graph reaches the goal."""


@dataclass
class PathItem:
    kind: str                   # "library" (a transferred step or one matched by the search) or "planned"
    step: int                   # its graph node (a transferred step's index), -1 for planned steps
    planned: object = None      # planner.footsteps.PlannedStep for planned items


@dataclass
class SearchResult:
    nodes: list                 # graph nodes from START to GOAL
    edges: list                 # the Edge taken between each pair
    items: list                 # PathItem, in execution order
    cost: float
    expansions: int
    elapsed: float

    @property
    def library_steps(self) -> int:
        return sum(1 for i in self.items if i.kind == "library")

    @property
    def planned_steps(self) -> int:
        return sum(1 for i in self.items if i.kind == "planned")


def progress_bound(graph: TopologicalGraph, planned_step_cost: float, max_stride: float,
                   recorded_step_cost: float = 1.0) -> float:
    """The most the stance centre can move towards the goal per unit of cost."""
    rec = graph.max_progress / recorded_step_cost       # steps the search matches as it goes
    if graph.n_steps:
        d = graph.step_final[:, :, :2].mean(axis=1) - graph.step_start[:, :, :2].mean(axis=1)
        rec = max(rec, float(np.linalg.norm(d, axis=1).max()) / recorded_step_cost)
    return max(rec, 0.25 * max_stride / planned_step_cost, 1e-6)


def search(graph: TopologicalGraph, planned_step_cost: float, max_stride: float,
           recorded_step_cost: float = 1.0, max_expansions: int = 100000,
           weight: float = 1.0) -> SearchResult:
    """A* from START to GOAL; weight > 1 inflates the heuristic (weighted A*: a path at most
    that factor above the cheapest, found with fewer expansions). Whatever the weight, the
    path costs no more than any edge START -> GOAL (the footstep planner's own plan): the
    goal leaves the queue at the lowest cost it was reached by."""
    t0 = time.perf_counter()
    rate = progress_bound(graph, planned_step_cost, max_stride, recorded_step_cost) / weight

    def h(node):
        if node == graph.GOAL:
            return 0.0
        c = graph.final_feet(node)[:, :2].mean(axis=0)
        return max(math.hypot(*(c - graph.goal)) - graph.tolerance, 0.0) / rate

    start = graph.START
    best = {start: 0.0}
    parent: dict[int, tuple[int, Edge]] = {}
    heap = [(h(start), 0, 0.0, start)]
    tie = 0
    expansions = 0
    closed = set()
    while heap:
        _, _, g, node = heapq.heappop(heap)
        if node in closed:
            continue
        if node == graph.GOAL:
            return _result(graph, parent, g, expansions, time.perf_counter() - t0)
        closed.add(node)
        expansions += 1
        if expansions > max_expansions:
            break
        for e in graph.out_edges(node, g):
            ng = g + e.cost
            if ng < best.get(e.to, math.inf) - 1e-12:
                best[e.to] = ng
                parent[e.to] = (node, e)
                tie += 1
                heapq.heappush(heap, (ng + h(e.to), tie, ng, e.to))
    nodes = graph.n_steps + 2 + len(graph.extra)
    raise SearchError(f"no path to the goal ({graph.goal[0]:.2f}, {graph.goal[1]:.2f}) within "
                      f"{graph.tolerance:.2f} m: {expansions} of {nodes} nodes expanded, "
                      f"{graph.n_edges()} edges")


def _result(graph, parent, cost, expansions, elapsed) -> SearchResult:
    nodes, edges = [graph.GOAL], []
    while nodes[-1] != graph.START:
        prev, e = parent[nodes[-1]]
        edges.append(e)
        nodes.append(prev)
    nodes.reverse()
    edges.reverse()
    items = []
    for e in edges:
        if e.plan is not None:
            items += [PathItem("planned", -1, s) for s in e.plan.steps]
        if graph.is_step(e.to):
            items.append(PathItem("library", e.to))
    return SearchResult(nodes, edges, items, cost, expansions, elapsed)
