"""Transfer and search in one (Algorithm 1): from a source library, a terrain, the robot's
stance and a goal to the final library that the executor plays (PLAN).

Phases, each timed in the report: transfer (planner.transfer, skipped for a library already
transferred), the topological graph with its edges filled by the footstep planner
(planner.graph), best-first search (planner.search), and the final library: every step on
the path and every planned step between them, in order.
"""

from __future__ import annotations

import json
import math
import time
import zlib
from dataclasses import dataclass, field

import numpy as np

from common.errors import KinematicsError, TrajlibError
from common.frames import Pose, quat_from_rpy
from common.kinematics import feet_body, ik_world
from common.library import Library, Step
from common.model import standing_pose
from common.terrain import HeightMap

from .footsteps import FootstepConfig, FootstepPlanner
from .graph import Anchors, GraphConfig, anchors_from_library, build_graph, placed_step
from .search import SearchError, search


class PlanError(TrajlibError):
    """No plan: bad start or goal, nothing left after transfer, or no path to the goal."""


@dataclass(frozen=True)
class PlanConfig:
    tolerance: float = 0.05             # goal region radius, m
    goal_margin: float = 0.02           # the plan ends this far inside it (at most half of it), m
    footsteps: FootstepConfig = field(default_factory=FootstepConfig)
    graph: GraphConfig = field(default_factory=GraphConfig)


def nominal_stance(terrain: HeightMap, x: float, y: float, yaw: float,
                   config: FootstepConfig = FootstepConfig()) -> np.ndarray:
    """The crawl's nominal stance (4, 3) centred at (x, y) with heading yaw, on the map."""
    c, s = math.cos(yaw), math.sin(yaw)
    xy = config.nominal() @ np.array([[c, s], [-s, c]]) + (x, y)
    from common.model import load_model
    return np.column_stack([xy, terrain.height(xy[:, 0], xy[:, 1]) + load_model().foot_radius])


def new_plan_id(goal, t: float | None = None) -> int:
    """A positive 63-bit id, different for every plan the planner publishes."""
    t = time.time() if t is None else t
    key = f"{t:.6f}:{goal[0]:.4f}:{goal[1]:.4f}".encode()
    return (int(t * 1e6) << 8 | zlib.crc32(key) & 0xFF) & ((1 << 63) - 1) or 1


def check_goal(terrain: HeightMap, goal, tolerance: float) -> np.ndarray:
    g = np.asarray(goal, float).reshape(-1)[:2]
    if not np.all(np.isfinite(g)):
        raise PlanError(f"goal {goal!r} is not a finite position")
    if not (math.isfinite(tolerance) and tolerance > 0):
        raise PlanError(f"goal tolerance {tolerance!r} must be a finite number > 0")
    if not bool(terrain.contains(g[0], g[1])):
        xmin, xmax, ymin, ymax = terrain.extent
        raise PlanError(f"goal ({g[0]:.3f}, {g[1]:.3f}) is off the map "
                        f"(x {xmin:.2f}..{xmax:.2f}, y {ymin:.2f}..{ymax:.2f})")
    return g


def planned_step(p, model=None) -> Step:
    """A planner.footsteps.PlannedStep as a library Step: footholds and the hypothetical
    body placement, no joint samples (the crawl walks it)."""
    x, y, z = (float(v) for v in p.body_pos)
    body = Pose(np.array([x, y, z]), quat_from_rpy(0.0, p.body_pitch, p.body_yaw))
    try:
        q = ik_world(p.start_feet, body, model)
    except KinematicsError:
        q = standing_pose()
    empty = dict(t=np.zeros(0), q=np.zeros((0, 12)), body_pos=np.zeros((0, 3)),
                 body_quat=np.zeros((0, 4)), stance=np.zeros((0, 4), bool))
    return Step(p.start_feet, body.pos, body.quat, q, **empty, origin="planned",
                end_feet=p.end_feet, planned_body=[x, y, z, p.body_yaw])


@dataclass
class PlanResult:
    library: Library                    # the final library (PLAN)
    report: dict


def plan_transferred(transferred: Library, terrain: HeightMap, start_feet, goal,
                     config: PlanConfig = PlanConfig(), plan_id: int | None = None,
                     progress=None, timings: dict | None = None,
                     anchors: Anchors | None = None) -> PlanResult:
    """Graph and search over a library already on `terrain`, from the stance start_feet
    (4, 3) to the goal (x, y) within config.tolerance. anchors (the source library,
    planner.graph.anchors_from_library): the search also places its steps where it stands
    wherever their terrain feature matches (GraphConfig.anchor)."""
    timings = dict(timings or {})
    start = np.asarray(start_feet, float).reshape(4, 3)
    if not np.all(np.isfinite(start)):
        raise PlanError("start stance has non-finite foot positions")
    if not bool(np.all(terrain.contains(start[:, 0], start[:, 1]))):
        raise PlanError(f"start stance {np.round(start, 3).tolist()} is off the map")
    g_xy = check_goal(terrain, goal, config.tolerance)
    planner = FootstepPlanner(terrain, config.footsteps)
    steps = transferred.steps
    S = np.array([s.start_feet for s in steps]).reshape(-1, 4, 3)
    F = np.array([s.final_feet() for s in steps]).reshape(-1, 4, 3)
    t0 = time.perf_counter()
    # The search aims inside the goal region by a margin: the executor checks the full
    # tolerance against the feet it measures, which land within a cm or two of the plan's.
    aim = max(config.tolerance - config.goal_margin, 0.5 * config.tolerance)
    legs = [(s.swing_legs() or [-1])[0] for s in steps]
    graph = build_graph(S, F, start, g_xy, aim, planner, config.graph, progress, anchors, legs)
    timings["graph"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    try:
        found = search(graph, config.graph.planned_step_cost, config.footsteps.max_stride,
                       config.graph.recorded_step_cost,
                       weight=config.graph.anchor.weight if graph.expand is not None else 1.0)
    except SearchError as e:
        raise PlanError(f"{e} ({len(steps)} steps in the library)") from None
    timings["search"] = time.perf_counter() - t0
    out, path = [], []
    for item in found.items:
        if item.kind == "library" and item.step >= len(steps):
            # Matched by the search where it stood (planner.graph.anchored_steps).
            p = graph.node_info(item.step)["placement"]
            st = placed_step(anchors, p)
            out.append(st)
            path.append({"step": len(out) - 1, "origin": st.origin, "library_step": None, "anchored": True,
                         "source_library": st.source_library, "source_step": int(st.source_step),
                         "score": round(p.score, 6), "fit": round(p.fit, 4)})
        elif item.kind == "library":
            st = steps[item.step]
            out.append(st)
            path.append({"step": len(out) - 1, "origin": st.origin, "library_step": int(item.step),
                         "source_library": st.source_library, "source_step": int(st.source_step)})
        else:
            out.append(planned_step(item.planned))
            path.append({"step": len(out) - 1, "origin": "planned", "leg": int(item.planned.leg)})
    pid = new_plan_id(g_xy) if plan_id is None else int(plan_id)
    z = float(terrain.height(g_xy[0], g_xy[1]))
    lib = Library(out, name=f"plan-{pid}", terrain=transferred.terrain or terrain.name,
                  source=f"plan from {transferred.name or 'a library'}",
                  meta={"goal": [float(g_xy[0]), float(g_xy[1])], "tolerance": config.tolerance},
                  plan_id=pid, goal=np.array([g_xy[0], g_xy[1], z]), goal_tolerance=config.tolerance)
    def name(node):
        info = graph.node_info(node)
        if info is not None:
            return f"{info['kind']} {node - graph.GOAL}"
        return int(node) if node < graph.n_steps else ("start" if node == graph.START else "goal")
    edges = [{"from": name(a), "to": name(e.to), "planned_steps": e.planned_steps, "cost": round(float(e.cost), 4)}
             for a, e in zip(found.nodes[:-1], found.edges)]
    report = {
        "plan_id": pid, "goal": [float(g_xy[0]), float(g_xy[1])], "tolerance": config.tolerance,
        "steps": len(out), "library_steps": found.library_steps, "planned_steps": found.planned_steps,
        "cost": round(float(found.cost), 4), "path": path, "edges": edges,
        "graph": {"nodes": graph.n_steps + 2 + len(graph.extra), "edges": graph.n_edges(),
                  "plans_tried": graph.plans_tried, "plans_failed": graph.plans_failed,
                  "anchored": graph.n_anchored, "anchored_on_path": sum(1 for p in path if p.get("anchored"))},
        "search_expansions": found.expansions,
        "timings_s": {k: round(v, 4) for k, v in timings.items()},
    }
    return PlanResult(lib, report)


def plan_from_library(library: Library, source: HeightMap, terrain: HeightMap, start_feet, goal,
                      config: PlanConfig = PlanConfig(), basis=None, plan_id: int | None = None,
                      progress=None, transfer_kw: dict | None = None) -> PlanResult:
    """Transfer `library` (recorded on `source`) onto `terrain`, then plan_transferred, with
    the search matching the library's steps where it stands too (GraphConfig.anchor)."""
    from .features import PCABasis
    from .transfer import transfer_library
    check_goal(terrain, goal, config.tolerance)
    t0 = time.perf_counter()
    basis = basis if basis is not None else PCABasis.load()
    transferred, treport = transfer_library(library, source, terrain, basis, **(transfer_kw or {}))
    dt = time.perf_counter() - t0
    anchors = None
    if config.graph.anchor.enabled:
        t1 = time.perf_counter()
        threshold = config.graph.anchor.threshold
        if threshold is None:
            threshold = (transfer_kw or {}).get("threshold")
        anchors = anchors_from_library(library, source, basis, threshold)
        dt_anchor = time.perf_counter() - t1
    elif len(transferred) == 0:
        raise PlanError(f"no step of {library.name or 'the library'} ({len(library)} steps) matched on "
                        f"{terrain.name}: nothing to plan with")
    # Nothing placed by transfer: the search may still match steps where it stands, and the
    # footstep planner's plan is in the graph, so the library never does worse than it.
    timings = {"transfer": dt} if anchors is None else {"transfer": dt, "anchors": dt_anchor}
    res = plan_transferred(transferred, terrain, start_feet, goal, config, plan_id, progress, timings, anchors)
    res.report["transfer"] = {"matched": len(transferred), "of": len(library)}
    return res


def combine_libraries(libraries, name: str | None = None) -> Library:
    """Several libraries as one source library (the paper's seven demonstrations on two
    terrains). Their steps' stored height features (library format 2) let transfer do
    without the terrains they were recorded on; the features must come from one basis."""
    libraries = list(libraries)
    infos = {json.dumps({k: lib.feature_info.get(k) for k in ("grid", "basis")}, sort_keys=True)
             for lib in libraries if lib.feature_info}
    if len(infos) > 1:
        raise PlanError("the libraries' stored features come from different grids or PCA bases: "
                        "transfer them one by one")
    terrains = sorted({lib.terrain for lib in libraries})
    return Library([s for lib in libraries for s in lib.steps],
                   name=name or "+".join(lib.name for lib in libraries if lib.name),
                   terrain=terrains[0] if len(terrains) == 1 else "",
                   source=",".join(lib.source for lib in libraries if lib.source),
                   meta={"libraries": [lib.name for lib in libraries], "terrains": terrains},
                   feature_info=next((lib.feature_info for lib in libraries if lib.feature_info), None))


def has_features(library: Library) -> bool:
    """Every step carries its height feature: transfer needs no source terrain."""
    return len(library) > 0 and all(s.feature is not None for s in library.steps)


def start_stance_from_state(q, body: Pose) -> np.ndarray:
    """The robot's stance in terrain coordinates: FK of the measured joints through the
    measured body pose."""
    return body.apply(feet_body(q))
