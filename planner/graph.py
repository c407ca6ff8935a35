"""The topological graph of section V (Algorithm 1): transferred steps joined by footstep plans.

Nodes are the start stance, the goal and every transferred step. For every node p, succ(p)
are the n steps p' whose start feet are nearest to p's final feet by the sum of Euclidean
foot distances (the goal is a candidate too, by four times its centre's distance beyond the
tolerance, the same scale). Each edge p -> p' is filled by the footstep planner when the
graph is built; its cost is roughly the number of additional steps, planned steps costing
more than recorded ones (they are the risky ones). An edge the planner cannot fill is left
out. Beyond the paper (docs/planner.md): bridges across gaps, and the footstep planner's
own plan from the start to the goal as an edge and a spine that steps join onto and off.

Also beyond it, the Discussion's "local search at every expansion": with the source library
given (`Anchors`), the search matches its steps at the stance each node ends in (search-time
matching, `anchored_steps`): a step whose start feet fit that stance by a rigid x-y-yaw
motion and whose height feature, sampled there, is within the transfer threshold of its
own becomes a node with an edge of one recorded step. Transfer places a step once, where it
matches best; on ground that looks the same everywhere (flat) that place is arbitrary and
rarely on the way, so its steps never joined a plan. Matched where the robot stands, the same
steps chain along the way, and only where their terrain feature matches.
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
    anchor: "AnchorConfig" = field(default_factory=lambda: AnchorConfig())


@dataclass(frozen=True)
class AnchorConfig:
    """Search-time matching of the source library's steps at a node's stance."""
    enabled: bool = True
    fit: float = 0.015                  # each start foot this near the stance's after the fit (3D), m:
                                        # the graph's `joined`, so the step needs no planned one
    threshold: float | None = None      # feature score bound, m^2 (None: transfer's DEFAULT_THRESHOLD)
    successors: int = 3                 # matched steps kept per stance, most progress first
    max_steps: int = 80                 # matched steps per plan: bounds the search's time
    ground: float = 0.015               # every foot of the placed step this near the map's height, m
    crawl_order: bool = True            # the step swings the leg the crawl would swing next
    weight: float = 2.0                 # the search's heuristic inflation while it matches steps
    exits_at_chain_end: bool = True     # off a matched step onto the spine only where no matched
                                        # step follows it (a join costs a footstep plan; one more
                                        # recorded step costs a third of a planned one)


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
    # Nodes made during the search (index GOAL + 1 + k): the spine's stances and the steps
    # matched at search time, each a dict with "kind" ("spine" or "anchored") and "final".
    extra: list = field(default_factory=list)
    expand: object = None               # (graph, node, g) -> [Edge], once per node, by the search
    expanded: set = field(default_factory=set)
    max_progress: float = 0.0           # longest stance-centre move of a step the search may add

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
        if node == self.START:
            return self.start_feet
        if node > self.GOAL:
            return self.extra[node - self.GOAL - 1]["final"]
        return self.step_final[node]

    def node_info(self, node: int) -> dict | None:
        """The dict of a node made during the search, None for the others."""
        return self.extra[node - self.GOAL - 1] if node > self.GOAL else None

    def is_step(self, node: int) -> bool:
        """A node the executor plays: a transferred step or one matched at search time."""
        info = self.node_info(node)
        return node < self.n_steps if info is None else info["kind"] == "anchored"

    def add_node(self, info: dict) -> int:
        self.extra.append(info)
        return self.GOAL + len(self.extra)

    def out_edges(self, node: int, g: float = 0.0) -> list:
        """The node's edges; those of the search-time matching made on the first call, when
        the search reaches the node at cost g."""
        edges = self.edges.setdefault(node, [])
        if self.expand is not None and node != self.GOAL and node not in self.expanded:
            self.expanded.add(node)
            edges += self.expand(self, node, g)
        return edges

    def n_edges(self) -> int:
        return sum(len(v) for v in self.edges.values())

    @property
    def n_anchored(self) -> int:
        return sum(1 for x in self.extra if x["kind"] == "anchored")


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
                progress=None, anchors: "Anchors | None" = None, step_legs=None) -> TopologicalGraph:
    """The graph over transferred steps (start and final feet (N, 4, 3) each), with the
    footstep planner's plans on its edges. progress(done, total) is called per node.
    anchors (the source library, `Anchors`): the search also matches its steps at the
    stances it reaches (config.anchor); step_legs: the transferred steps' swing legs."""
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
    # With search-time matching, no bridge leaves a step that no other step chains into: a
    # lone match (flat ground: anywhere, at any yaw) is not the end of a walk cut by a gap,
    # and its bridges, footstep searches that mostly fail, cost most of the graph's time.
    matching = anchors is not None and len(anchors) > 0 and c.anchor.enabled
    chained = np.ones(n, bool)
    if matching and n:
        near = np.linalg.norm(F[:, None] - S[None], axis=-1).max(axis=-1) <= c.joined   # [p, q]: p -> q joined
        np.fill_diagonal(near, False)
        chained = near.any(axis=0)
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
        if not any(progressing[e.to] for e in edges) and (p == g.START or chained[p]):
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
    if matching:
        _attach_anchoring(g, spine, anchors, planner, edge_planner, c, step_legs)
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


# ---------------------------------------------------------------- search-time matching

NEXT_LEG = {3: 1, 1: 2, 2: 0, 0: 3}     # the crawl's cycle (planner.footsteps.SWING_ORDER)


@dataclass
class Anchors:
    """The source library as search-time matching sees it: per step (one swing leg each) its
    start and final feet and local frame where it was recorded, and its height feature."""
    steps: list                         # the source Steps
    index: np.ndarray                   # (N,) their index in the source library
    start: np.ndarray                   # (N, 4, 3)
    final: np.ndarray                   # (N, 4, 3)
    frame: np.ndarray                   # (N, 4): x, y, z, yaw of the local frame
    mean: np.ndarray                    # (N,) mean height of the feature's window
    proj: np.ndarray                    # (N, k) PCA coordinates of the feature
    leg: np.ndarray                     # (N,) the swing leg
    basis: object                       # planner.features.PCABasis
    threshold: float
    name: str = ""

    def __len__(self):
        return len(self.steps)

    @property
    def max_progress(self) -> float:
        d = self.final[:, :, :2].mean(axis=1) - self.start[:, :, :2].mean(axis=1)
        return float(np.linalg.norm(d, axis=1).max()) if len(self) else 0.0


def anchors_from_library(library, source=None, basis=None, threshold: float | None = None) -> Anchors:
    """`Anchors` of a source library: features from its stored ones or from `source`, the
    terrain it was recorded on, by the transfer's own code (planner.transfer.step_features)."""
    from .features import PCABasis, stored_grid
    from .transfer import DEFAULT_THRESHOLD, step_features
    basis = basis if basis is not None else PCABasis.load()
    feats = step_features(library.steps, source, basis, stored_grid(library))
    keep = [i for i, (st, f) in enumerate(zip(library.steps, feats))
            if not isinstance(f, str) and len(st.swing_legs()) == 1]
    k = basis.k
    return Anchors(
        steps=[library.steps[i] for i in keep], index=np.array(keep, int),
        start=np.array([library.steps[i].start_feet for i in keep]).reshape(-1, 4, 3),
        final=np.array([library.steps[i].final_feet() for i in keep]).reshape(-1, 4, 3),
        frame=np.array([[feats[i].frame.x, feats[i].frame.y, feats[i].frame.z, feats[i].frame.yaw]
                        for i in keep]).reshape(-1, 4),
        mean=np.array([feats[i].mean for i in keep]), proj=np.array([feats[i].proj for i in keep]).reshape(-1, k),
        leg=np.array([library.steps[i].swing_legs()[0] for i in keep], int), basis=basis,
        threshold=DEFAULT_THRESHOLD if threshold is None else float(threshold),
        name=library.name or library.source or "library")


@dataclass
class Placement:
    """A source step placed at a stance: the rigid motion T and where its feet go."""
    step: int                           # index into Anchors
    T: object                           # common.frames.Pose, source world -> terrain
    start: np.ndarray                   # (4, 3)
    final: np.ndarray                   # (4, 3)
    score: float                        # feature score, m^2
    fit: float                          # largest start-foot distance from the stance, m


def rigid_fit(A, B):
    """The x-y-yaw motions taking each stance A (N, 4, 2) closest onto B (4, 2) (least
    squares, Kabsch in the plane): (yaw (N,), translation (N, 2))."""
    ca, cb = A.mean(axis=1), B.mean(axis=0)
    a, b = A - ca[:, None], B - cb
    H = np.einsum("nki,kj->nij", a, b)
    yaw = np.arctan2(H[:, 0, 1] - H[:, 1, 0], H[:, 0, 0] + H[:, 1, 1])
    c, s = np.cos(yaw), np.sin(yaw)
    t = cb - np.stack([c * ca[:, 0] - s * ca[:, 1], s * ca[:, 0] + c * ca[:, 1]], axis=1)
    return yaw, t


def anchored_steps(anchors: Anchors, stance, terrain, goal, last_leg: int = -1,
                   config: AnchorConfig = AnchorConfig(), foot_radius: float | None = None) -> list:
    """The source steps that can be walked from `stance` (4, 3) on `terrain`: start feet
    fitted onto it (x, y, yaw) within config.fit, the height feature at the fitted frame
    within the threshold of the step's own (the transfer's score, on its PCA basis), every
    foot on the map at its height, the stance centre ending nearer the goal. Most progress
    first, config.successors at most."""
    from common.frames import LocalFrame
    from .features import raw_window, window_inside
    from .transfer import Match, StepFeature, transfer_pose
    c = config
    stance = np.asarray(stance, float).reshape(4, 3)
    cand = np.arange(len(anchors))
    if c.crawl_order and last_leg in NEXT_LEG:
        cand = cand[anchors.leg == NEXT_LEG[last_leg]]
    if not len(cand):
        return []
    yaw, t = rigid_fit(anchors.start[cand, :, :2], stance[:, :2])
    cy, sy = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    sx, sxy = anchors.start[cand, :, 0], anchors.start[cand, :, 1]
    fitted = np.stack([cy * sx - sy * sxy + t[:, :1], sy * sx + cy * sxy + t[:, 1:]], axis=-1)
    ok = np.linalg.norm(fitted - stance[None, :, :2], axis=-1).max(axis=1) <= c.fit
    cand, yaw, t = cand[ok], yaw[ok], t[ok]
    if not len(cand):
        return []
    # The step's local frame carried by the same motion, and its feature there.
    fx, fy = anchors.frame[cand, 0], anchors.frame[cand, 1]
    x = np.cos(yaw) * fx - np.sin(yaw) * fy + t[:, 0]
    y = np.sin(yaw) * fx + np.cos(yaw) * fy + t[:, 1]
    fyaw = anchors.frame[cand, 3] + yaw
    inside = window_inside(terrain, x, y, fyaw, anchors.basis.grid)
    cand, yaw, x, y, fyaw = cand[inside], yaw[inside], x[inside], y[inside], fyaw[inside]
    if not len(cand):
        return []
    w = raw_window(terrain, x, y, fyaw, anchors.basis.grid).reshape(len(cand), -1)
    m = w.mean(axis=1)
    score = ((anchors.basis.project(w - m[:, None]) - anchors.proj[cand]) ** 2).sum(axis=1)
    good = score <= anchors.threshold
    cand, yaw, x, y, fyaw, m, score = (v[good] for v in (cand, yaw, x, y, fyaw, m, score))
    if not len(cand):
        return []
    # The matched frame's height as transfer sets it (transfer_pose): the window's mean plus
    # the step's own height above the mean of its window. The feet follow the same motion.
    dz = m - anchors.mean[cand]
    c3, s3 = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    tx = (x - np.cos(yaw) * anchors.frame[cand, 0] + np.sin(yaw) * anchors.frame[cand, 1])[:, None]
    ty = (y - np.sin(yaw) * anchors.frame[cand, 0] - np.cos(yaw) * anchors.frame[cand, 1])[:, None]

    def move(P):
        return np.stack([c3 * P[..., 0] - s3 * P[..., 1] + tx, s3 * P[..., 0] + c3 * P[..., 1] + ty,
                         P[..., 2] + dz[:, None]], axis=-1)
    start, final = move(anchors.start[cand]), move(anchors.final[cand])
    fit = np.linalg.norm(start - stance[None], axis=-1).max(axis=1)
    feet = np.concatenate([start, final], axis=1).reshape(-1, 3)
    on = np.asarray(terrain.contains(feet[:, 0], feet[:, 1]), bool).reshape(len(cand), 8).all(axis=1)
    if foot_radius is None:
        from common.model import load_model
        foot_radius = load_model().foot_radius
    ground = (terrain.height(feet[:, 0], feet[:, 1]) + foot_radius).reshape(len(cand), 8)
    on &= np.abs(feet[:, 2].reshape(len(cand), 8) - ground).max(axis=1) <= c.ground
    # A step that leads away from the goal is never taken (nor is one in place).
    goal = np.asarray(goal, float)
    d0 = np.hypot(*(stance[:, :2].mean(axis=0) - goal))
    d1 = np.hypot(*(final[:, :, :2].mean(axis=1) - goal).T)
    keep = np.flatnonzero(on & (fit <= c.fit) & (d1 < d0))
    keep = keep[np.lexsort((fit[keep], d1[keep]))][:c.successors]
    out = []
    for j in keep:
        i = int(cand[j])
        T = transfer_pose(StepFeature(LocalFrame(*anchors.frame[i]), float(anchors.mean[i]), anchors.proj[i]),
                          Match(float(x[j]), float(y[j]), float(fyaw[j]), float(score[j]), float(m[j])))
        out.append(Placement(i, T, T.apply(anchors.start[i]), T.apply(anchors.final[i]), float(score[j]),
                             float(fit[j])))
    return out


def placed_step(anchors: Anchors, p: Placement):
    """The library Step of a placement, as transfer makes its steps."""
    return anchors.steps[p.step].transformed(p.T, origin="transferred", source_library=anchors.name,
                                             source_step=int(anchors.index[p.step]), match_score=p.score)


def _attach_anchoring(g, spine, anchors, planner, edge_planner, c, step_legs):
    """Make the spine's stances nodes (each a planned step from the one before, the last at
    the goal) and let the search match source steps at every node it expands."""
    a = c.anchor
    foot_radius = planner.model.foot_radius
    spine_nodes = [g.START]
    if spine is not None:
        for k, st in enumerate(spine.steps):
            spine_nodes.append(g.add_node({"kind": "spine", "final": st.end_feet, "leg": int(st.leg), "k": k + 1}))
        for k, st in enumerate(spine.steps):
            g.edges.setdefault(spine_nodes[k], []).append(
                Edge(spine_nodes[k + 1], _part([st]), c.planned_step_cost))
        g.edges.setdefault(spine_nodes[-1], []).append(Edge(g.GOAL, None, 0.0))
        stances = _spine_stances(g, spine)
    placed = {}                                          # (leg, final feet at 1 cm) -> node
    g.max_progress = max(g.max_progress, anchors.max_progress)

    def last_leg(node):
        info = g.node_info(node)
        if info is not None:
            return info["leg"]
        if node < g.n_steps and step_legs is not None:
            return int(step_legs[node])
        return -1

    def expand(graph, node, g_node):
        final = graph.final_feet(node)
        info = graph.node_info(node)
        edges = []
        if graph.n_anchored < a.max_steps:
            for p in anchored_steps(anchors, final, planner.terrain, graph.goal, last_leg(node), a, foot_radius):
                # One node per final stance (1 cm a foot) and swing leg: the search's state.
                key = (int(anchors.leg[p.step]),) + tuple(np.round(p.final[:, :2].ravel() / 0.01).astype(int).tolist())
                q = placed.get(key)
                if q is None or np.linalg.norm(graph.node_info(q)["start"] - final, axis=1).max() > a.fit:
                    q = graph.add_node({"kind": "anchored", "final": p.final, "start": p.start,
                                        "leg": int(anchors.leg[p.step]), "placement": p})
                    placed[key] = q
                edges.append(Edge(q, None, c.recorded_step_cost))
        if info is None or info["kind"] != "anchored" or (edges and a.exits_at_chain_end):
            return edges
        # Off a matched step: into the goal region, or straight onto a stance of the spine.
        fr = stance_frame(final)
        if math.hypot(fr.x - graph.goal[0], fr.y - graph.goal[1]) <= graph.tolerance:
            edges.append(Edge(graph.GOAL, None, 0.0))
        elif spine is not None:
            # Only a join that can arrive cheaper than the spine does (3 per step from the
            # start; a direct join moves every foot that is off at least once) is tried.
            off = (np.linalg.norm(stances - final[None], axis=-1) > c.joined).sum(axis=1)
            useful = g_node + c.planned_step_cost * off < c.planned_step_cost * np.arange(len(stances)) - 1e-9
            for k in [k for k in np.argsort(foot_distance(stances, final[None])) if useful[k]][:c.spine_joins]:
                join = _join(graph, final, stances[k], edge_planner, c)
                if join is not None:
                    edges.append(Edge(spine_nodes[k], _part(join) if join else None,
                                      c.planned_step_cost * len(join)))
                    break
        return edges

    g.expand = expand
