"""Footstep planner: the single-leg steps that take one stance to another on a height map.

The paper fills the gaps between transferred steps with Chestnutt's footstep planner (its
ref. [21]); this is a planner of that kind, written for the crawl that walks its output:

- a node is a stance (four feet on the terrain, leg order FL, FR, BL, BR) and the leg that
  moved last;
- an action moves one leg (not the one that just moved) to one of a set of offsets around
  its nominal place in the stance's heading frame, or straight onto the target's foot when
  that is within a stride; its cost is one step plus the terrain's foothold cost there
  (common.footholds: slope, roughness, edges, the lower leg running into rising ground);
- a stance is feasible only if a body placement exists with the centre of mass inside the
  support triangle of the three other feet by a margin and every foot, the swing foot at
  lift-off and at touchdown included, within reach inside the joint limits;
- weighted A* with an admissible heuristic (each step moves one foot at most one stride),
  bounded by an expansion and a time budget; a spent budget is a FootstepPlanError.

The result carries footholds and a hypothetical body placement per step, no joint samples:
the executor's crawl walks planned steps with its online body and leg control.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import time
from dataclasses import dataclass, field

import numpy as np

from common.errors import TrajlibError
from common.footholds import FootholdWeights, foothold_costs
from common.frames import stance_frame
from common.kinematics import knee_fk, leg_fk
from common.model import load_model, standing_pose

SWING_ORDER = (3, 1, 2, 0)      # the crawl's order: back_right, front_right, back_left, front_left


class FootstepPlanError(TrajlibError):
    """No footstep plan: the budget ran out, or the start or target stance is infeasible."""


@dataclass(frozen=True)
class FootstepConfig:
    max_stride: float = 0.11            # longest step of one foot, m (the crawl's)
    # Foot offsets from its nominal place in the heading frame, m: ahead of the nominal place
    # (a steady crawl lands 5/8 of a stride ahead), a little behind it, and to either side.
    forward: tuple = (-0.02, 0.0, 0.02, 0.04, 0.06)
    lateral: tuple = (-0.02, 0.0, 0.02)
    stance_x: float = 0.08              # nominal feet at (+-stance_x, +-stance_y) about the
    stance_y: float = 0.085             # stance centre, as the crawl's GaitConfig
    body_height: float = 0.125          # body above the mean foot centre, m
    max_pitch: float = 0.15             # body pitch follows the feet up to this, rad
    margin: float = 0.03                # centre of mass inside the support triangle, m
    com_offset: tuple = (0.0, 0.0)      # centre of mass from the body origin, body frame
    reach_margin: float = 0.03          # joint angles this far inside their limits, rad
    clearance: float = 0.035            # swing foot above the higher end of its path, m (the crawl's)
    turn_per_step: float = 0.25         # heading change of the action lattice per step, rad
    target_tol: float = 0.02            # each foot within this of the target stance's (3D), m
    weight: float = 2.0                 # A* inflation: plans at most this much above optimal
    terrain_weight: float = 1.0         # foothold cost (common.footholds units) per step
    grid: float = 0.01                  # stances closer than this per foot are one node, m
    # The legs swing in the crawl's cyclic order (SWING_ORDER), as the crawl that walks the
    # plan does: any other order (both front legs, then both rear ones) asks the crawl for
    # body shifts across the whole stance between steps, which slip the feet on rough ground.
    crawl_order: bool = True
    max_expansions: int = 20000
    time_budget: float = 2.0            # s
    foothold: FootholdWeights = field(default_factory=FootholdWeights)

    def nominal(self) -> np.ndarray:
        """(4, 2) nominal foot offsets from the stance centre in the heading frame."""
        sx = np.array([1.0, 1.0, -1.0, -1.0]) * self.stance_x
        sy = np.array([1.0, -1.0, 1.0, -1.0]) * self.stance_y
        return np.stack([sx, sy], axis=1)


@dataclass
class PlannedStep:
    leg: int                    # the swing leg
    start_feet: np.ndarray      # (4, 3) world, before the swing
    end_feet: np.ndarray        # (4, 3) world, after it
    body_pos: np.ndarray        # (3,) hypothetical body position during the swing
    body_yaw: float
    body_pitch: float
    cost: float                 # this step's cost (1 + terrain)


@dataclass
class FootstepPlan:
    steps: list
    cost: float
    expansions: int
    elapsed: float

    @property
    def final_feet(self) -> np.ndarray | None:
        return self.steps[-1].end_feet if self.steps else None


# ---------------------------------------------------------------- reach and support

def _rot(yaw, pitch):
    """Body rotations Rz(yaw) Ry(pitch) for arrays of yaw and pitch: (..., 3, 3)."""
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    z, o = np.zeros_like(cy), np.ones_like(cy)
    return np.stack([np.stack([cy * cp, -sy, cy * sp], -1),
                     np.stack([sy * cp, cy, sy * sp], -1),
                     np.stack([-sp, z, cp], -1)], -2) * o[..., None, None]


def _wrap_into(a, lo, hi):
    """Each angle shifted by a multiple of 2 pi into [lo, hi] where one shift does it."""
    out = a.copy()
    for k in (-1.0, 1.0):
        b = a + 2 * math.pi * k
        fix = ((out < lo) | (out > hi)) & (b >= lo) & (b <= hi)
        out = np.where(fix, b, out)
    return out


@dataclass(frozen=True)
class _LegTable:
    """Per-leg constants of the closed-form IK, indexable by an array of leg numbers."""
    hip: np.ndarray         # (4, 3)
    s: np.ndarray           # (4,) lateral offset of the leg plane
    L1: np.ndarray
    L2: np.ndarray
    psi_f: np.ndarray       # lower-leg angle offset to the foot
    front: np.ndarray       # (4,) bool
    lo: np.ndarray          # (4, 3) joint limits
    hi: np.ndarray


_TABLES: dict = {}


def _leg_table(model) -> _LegTable:
    hit = _TABLES.get(id(model))
    t = hit[1] if hit is not None and hit[0] is model else None
    if t is None:
        legs = model.legs
        t = _LegTable(np.array([g.hip for g in legs]), np.array([g.pitch_offset[1] for g in legs]),
                      np.array([-g.knee_offset[2] for g in legs]),
                      np.array([math.hypot(g.foot_offset[0], g.foot_offset[2]) for g in legs]),
                      np.array([math.atan2(-g.foot_offset[0], -g.foot_offset[2]) for g in legs]),
                      np.array([True, True, False, False]),
                      np.asarray(model.q_min, float).reshape(4, 3), np.asarray(model.q_max, float).reshape(4, 3))
        _TABLES[id(model)] = (model, t)        # the model kept alive: its id is never reused
    return t


def reachable(legs, feet_body, margin: float = 0.0, model=None) -> np.ndarray:
    """Whether each foot target (..., 3), body frame, is reachable by its leg (legs: an int
    or an array broadcasting with the targets' leading shape) with the joint angles at least
    `margin` inside their limits: the walking branch (foot below the hip) of
    common.kinematics' closed-form IK, vectorised for the planner's feasibility checks."""
    t = _leg_table(model or load_model())
    p = np.asarray(feet_body, float)
    if np.ndim(legs) == 0:              # one leg: its constants as scalars, no indexing
        legs = int(legs)
        hip, front, psi_f = t.hip[legs], bool(t.front[legs]), float(t.psi_f[legs])
        s, L1, L2 = float(t.s[legs]), float(t.L1[legs]), float(t.L2[legs])
        lo, hi = t.lo[legs], t.hi[legs]
    else:
        legs = np.broadcast_to(np.asarray(legs, int), p.shape[:-1])
        hip, front, psi_f = t.hip[legs], t.front[legs], t.psi_f[legs]
        s, L1, L2 = t.s[legs], t.L1[legs], t.L2[legs]
        lo, hi = t.lo[legs], t.hi[legs]
    dx, dy, dz = p[..., 0] - hip[..., 0], p[..., 1] - hip[..., 1], p[..., 2] - hip[..., 2]
    ryz2 = dy * dy + dz * dz
    ok = ryz2 >= s * s
    z_l = -np.sqrt(np.maximum(ryz2 - s * s, 0.0))
    roll = (np.arctan2(dz, dy) - np.arctan2(z_l, s) + math.pi) % (2 * math.pi) - math.pi
    r2 = dx * dx + z_l * z_l
    c = (r2 - L1 * L1 - L2 * L2) / (2 * L1 * L2)
    ok &= np.abs(c) <= 1.0
    gamma = np.arccos(np.clip(c, -1.0, 1.0))
    gamma = np.where(front, -gamma, gamma)             # front knees fold backwards
    pitch = np.arctan2(-dx, -z_l) - np.arctan2(L2 * np.sin(gamma), L1 + L2 * np.cos(gamma))
    knee = gamma - psi_f
    lo, hi = lo + margin, hi - margin
    for j, a in enumerate((roll, pitch, knee)):
        if j:
            a = _wrap_into(a, lo[..., j], hi[..., j])
        ok &= (a >= lo[..., j]) & (a <= hi[..., j])
    return ok


# Barycentric weights of the body-placement candidates over the inset support triangle:
# its corners, edge midpoints, centroid and the points between.
_BARY = np.array([(a, b, 1 - a - b) for a in np.linspace(0, 1, 3) for b in np.linspace(0, 1, 3)
                  if a + b <= 1 + 1e-9] + [(1 / 3, 1 / 3, 1 / 3), (0.5, 0.25, 0.25),
                                           (0.25, 0.5, 0.25), (0.25, 0.25, 0.5)])


def inset_triangle(tri, margin):
    """The triangle (3, 2) shrunk by margin on every side, counter-clockwise; None if gone."""
    t = np.asarray(tri, float)
    area2 = (t[1, 0] - t[0, 0]) * (t[2, 1] - t[0, 1]) - (t[1, 1] - t[0, 1]) * (t[2, 0] - t[0, 0])
    if abs(area2) < 1e-12:
        return None
    if area2 < 0:
        t = t[[0, 2, 1]]
    lengths = np.array([np.hypot(*(t[(i + 1) % 3] - t[i])) for i in range(3)])
    inradius = abs(area2) / lengths.sum()
    if inradius <= margin:
        return None
    incentre = (lengths[[1, 2, 0]][:, None] * t).sum(axis=0) / lengths.sum()
    return incentre + (t - incentre) * (1.0 - margin / inradius)


# ---------------------------------------------------------------- the search

@dataclass(order=True)
class _Node:
    f: float
    h: float                # ties of f go to the node nearer the target, then the newest
    tie: int
    g: float = field(compare=False)
    feet: np.ndarray = field(compare=False)
    last: int = field(compare=False)
    parent: "_Node | None" = field(compare=False)
    step: PlannedStep | None = field(compare=False)


class FootstepPlanner:
    """Plans on one height map; `plan(start_feet, target_feet=... | goal=(x, y), tolerance=)`."""

    def __init__(self, terrain, config: FootstepConfig = FootstepConfig(), model=None):
        self.terrain = terrain
        self.cfg = config
        self.model = model or load_model()
        c = config
        dx, dy = np.meshgrid(np.asarray(c.forward, float), np.asarray(c.lateral, float))
        self._offsets = np.stack([dx.ravel(), dy.ravel()], axis=1)
        self._nominal = c.nominal()
        # Every candidate is its own nominal point here: only the terrain terms count.
        self._weights = dataclasses.replace(c.foothold, distance=0.0)
        self._knee = np.array([self._knee_from_foot(leg) for leg in range(4)])
        self._cache: dict = {}

    def _knee_from_foot(self, leg):
        """Knee minus foot at the standing pose, body frame (for the shin check)."""
        q = standing_pose()[3 * leg:3 * leg + 3]
        return knee_fk(leg, q, self.model) - leg_fk(leg, q, self.model)

    # -- terrain

    def _ground(self, xy):
        xy = np.asarray(xy, float).reshape(-1, 2)
        return self.terrain.height(xy[:, 0], xy[:, 1]) + self.model.foot_radius

    def _inside(self, xy):
        xy = np.asarray(xy, float).reshape(-1, 2)
        return self.terrain.contains(xy[:, 0], xy[:, 1])

    # -- feasibility

    def _body_orientation(self, feet, yaw):
        """Body pitch that follows the feet: front pair against the rear pair."""
        c = self.cfg
        front, rear = feet[:2].mean(axis=0), feet[2:].mean(axis=0)
        run = math.hypot(front[0] - rear[0], front[1] - rear[1])
        pitch = -math.atan2(front[2] - rear[2], max(run, 1e-6))
        return yaw, float(np.clip(pitch, -c.max_pitch, c.max_pitch))

    def _placements(self, feet, leg, yaw):
        """The body placements over the support triangle of the feet other than `leg`, and
        which of them reach all four feet (the swing foot at lift-off too); cached, since
        every edge out of a stance and every leg order tried from it asks again."""
        key = (feet.tobytes(), leg, round(float(yaw), 9))
        hit = self._cache.get(key)
        if hit is not None or key in self._cache:
            return hit
        c = self.cfg
        stance = [i for i in range(4) if i != leg]
        region = inset_triangle(feet[stance, :2], c.margin)
        out = None
        if region is not None:
            yaw, pitch = self._body_orientation(feet, yaw)
            R = _rot(np.float64(yaw), np.float64(pitch))
            com = R[:2, :2] @ np.asarray(c.com_offset, float)
            bxy = _BARY @ region - com                       # (M, 2): body origins
            bz = feet[:, 2].mean() + c.body_height
            bodies = np.column_stack([bxy, np.full(len(bxy), bz)])
            fb = (feet[None, :, :] - bodies[:, None, :]) @ R           # (M, 4, 3)
            ok = reachable(np.arange(4), fb, c.reach_margin, self.model).all(axis=1)
            out = (bodies, bxy, R, pitch, ok)
        if len(self._cache) > 20000:
            self._cache.clear()
        self._cache[key] = out
        return out

    def support(self, feet, leg, ends, yaw):
        """For a swing of `leg` from feet[leg] to each of ends (N, 3): index of the body
        placement of _BARY that carries it (-1 where none does), the placements (M, 3), and
        the body pitch. The body stays put during the swing (a static crawl)."""
        c = self.cfg
        n = len(ends)
        placements = self._placements(feet, leg, yaw)
        if placements is None:
            return np.full(n, -1), None, 0.0
        bodies, bxy, R, pitch, ok = placements
        if not ok.any():
            return np.full(n, -1), bodies, pitch
        ends = np.asarray(ends, float)
        # The swing foot at touchdown and at the top of its path (over the middle, clearance
        # above the higher end), as the crawl lifts it.
        apex = np.column_stack([0.5 * (ends[:, :2] + feet[leg, :2]),
                                np.maximum(ends[:, 2], feet[leg, 2]) + c.clearance])
        fb = (np.stack([ends, apex], axis=1)[:, :, None, :] - bodies[None, None]) @ R   # (N, 2, M, 3)
        ok_end = reachable(leg, fb, c.reach_margin, self.model).all(axis=1) & ok[None]
        # The placement nearest the centroid of the feet after the step, among those that work.
        centre = (feet[:, :2].sum(axis=0) - feet[leg, :2])[None, :] + np.asarray(ends)[:, :2]
        d = np.linalg.norm(bxy[None] - 0.25 * centre[:, None], axis=-1)
        d = np.where(ok_end, d, np.inf)
        best = np.argmin(d, axis=1)
        best[~np.isfinite(d[np.arange(n), best])] = -1
        return best, bodies, pitch

    def feasible(self, feet, leg, end, yaw=None) -> bool:
        """Whether the swing of `leg` from feet[leg] to end is statically feasible."""
        feet = np.asarray(feet, float)
        if yaw is None:
            yaw = stance_frame(feet).yaw
        best, _, _ = self.support(feet, leg, np.asarray(end, float)[None], yaw)
        return bool(best[0] >= 0)

    # -- actions

    def _heading(self, feet, goal_xy, goal_yaw):
        fr = stance_frame(feet)
        c = self.cfg
        to = np.asarray(goal_xy, float) - (fr.x, fr.y)
        if goal_yaw is not None and math.hypot(*to) < 2 * c.max_stride:
            want = goal_yaw
        elif math.hypot(*to) > 1e-6:
            want = math.atan2(to[1], to[0])
        else:
            want = fr.yaw
        turn = (want - fr.yaw + math.pi) % (2 * math.pi) - math.pi
        return fr, fr.yaw + float(np.clip(turn, -c.turn_per_step, c.turn_per_step))

    def _successors(self, node, target, goal_xy, goal_yaw):
        c = self.cfg
        feet = node.feet
        fr, yaw = self._heading(feet, goal_xy, goal_yaw)
        cy, sy = math.cos(yaw), math.sin(yaw)
        R2 = np.array([[cy, -sy], [sy, cy]])
        out = []
        for leg in self._next_legs(node.last, feet, target):
            xy = (self._nominal[leg] + self._offsets) @ R2.T + (fr.x, fr.y)
            if target is not None:
                # Straight towards the target's foot, onto it when it is within a stride.
                d = target[leg, :2] - feet[leg, :2]
                dist = math.hypot(*d)
                if dist > c.target_tol:
                    reach = np.array([min(dist, 0.95 * c.max_stride), 0.5 * min(dist, c.max_stride)])
                    xy = np.vstack([xy, feet[leg, :2] + np.outer(reach / dist, d)])
            xy = xy[np.hypot(*(xy - feet[leg, :2]).T) <= c.max_stride]
            xy = xy[self._inside(xy)]
            if len(xy) == 0:
                continue
            kr = self._knee[leg]
            knee_rel = np.array([cy * kr[0] - sy * kr[1], sy * kr[0] + cy * kr[1], kr[2]])
            terrain_cost, h = foothold_costs(self.terrain, xy, xy[0], knee_rel,
                                             self.model.foot_radius, self._weights)
            ends = np.column_stack([xy, h + self.model.foot_radius])
            if target is not None:
                snap = np.hypot(*(ends[:, :2] - target[leg, :2]).T) < 1e-9
                ends[snap] = target[leg]           # the target's own height, not the map's
            best, bodies, pitch = self.support(feet, leg, ends, yaw)
            for k in np.flatnonzero(best >= 0):
                new = feet.copy()
                new[leg] = ends[k]
                step_cost = 1.0 + c.terrain_weight * float(max(terrain_cost[k], 0.0))
                out.append((new, leg, step_cost,
                            PlannedStep(leg, feet, new, bodies[best[k]].copy(), yaw, pitch, step_cost)))
        return out

    def _next_legs(self, last, feet, target):
        """The legs that may swing after `last` (-1: none yet): any other one, or in the
        crawl's order the next one, passing over feet already on the target's (unless all
        are: then the next one steps off and back, as a foot twice in a row may not)."""
        if last < 0 or not self.cfg.crawl_order:
            return [leg for leg in SWING_ORDER if leg != last]
        k = SWING_ORDER.index(last)
        order = [SWING_ORDER[(k + i) % 4] for i in range(1, 4)]
        off = [leg for leg in order
               if target is None or np.linalg.norm(feet[leg] - target[leg]) > self.cfg.target_tol]
        return (off or order)[:1]

    def _direct(self, start, target):
        """Each foot that is off the target but within a stride of it stepped straight onto
        it, in the first order (a rotation of the crawl's) that keeps every stance feasible:
        as few steps as the heuristic allows, found without a search. None if no order works."""
        c = self.cfg
        d = np.linalg.norm(target - start, axis=1)
        legs = [leg for leg in SWING_ORDER if d[leg] > c.target_tol]
        if not legs or d.max() > c.max_stride:
            return None if legs else []
        yaw = stance_frame(target).yaw
        for r in range(len(legs)):
            order = legs[r:] + legs[:r]
            feet, steps = start.copy(), []
            for leg in order:
                best, bodies, pitch = self.support(feet, leg, target[leg][None], yaw)
                if best[0] < 0:
                    break
                new = feet.copy()
                new[leg] = target[leg]
                steps.append(PlannedStep(leg, feet, new, bodies[best[0]].copy(), yaw, pitch, 1.0))
                feet = new
            else:
                # One step per foot, onto footholds the target stance stands on: no terrain
                # term, they are the same whichever way the feet get there.
                return steps
        return None

    # -- the search

    def _key(self, feet, last):
        return (last,) + tuple(np.round(feet[:, :2].ravel() / self.cfg.grid).astype(int).tolist())

    def _inputs(self, start_feet, target_feet, goal):
        """(start, target or None, goal xy, goal yaw or None), checked: FootstepPlanError
        naming what is off the map or not finite."""
        start = np.asarray(start_feet, float).reshape(4, 3)
        if not np.all(np.isfinite(start)):
            raise FootstepPlanError("start stance has non-finite foot positions")
        if target_feet is None and goal is None:
            raise FootstepPlanError("give a target stance or a goal position")
        if not self._inside(start[:, :2]).all():
            raise FootstepPlanError(f"start stance {np.round(start, 3).tolist()} is not on the map")
        if target_feet is None:
            goal_xy = np.asarray(goal, float).reshape(2)
            if not np.all(np.isfinite(goal_xy)) or not self._inside(goal_xy).all():
                raise FootstepPlanError(f"goal {np.round(goal_xy, 3).tolist()} is not on the map")
            return start, None, goal_xy, None
        target = np.asarray(target_feet, float).reshape(4, 3)
        if not np.all(np.isfinite(target)):
            raise FootstepPlanError("target stance has non-finite foot positions")
        if not self._inside(target[:, :2]).all():
            raise FootstepPlanError(f"target stance {np.round(target, 3).tolist()} is not on the map")
        tf = stance_frame(target)
        return start, target, np.array([tf.x, tf.y]), tf.yaw

    def plan(self, start_feet, target_feet=None, goal=None, tolerance: float = 0.05,
             search: bool = True) -> FootstepPlan:
        """Steps from start_feet (4, 3) to target_feet (4, 3) (each foot within target_tol)
        or, with goal=(x, y), until the stance centre is within `tolerance` of it.
        search=False: only the direct plan (each foot straight onto the target's)."""
        c = self.cfg
        t0 = time.perf_counter()
        start, target, goal_xy, goal_yaw = self._inputs(start_feet, target_feet, goal)
        tol = float(tolerance)
        if target is not None:
            direct = self._direct(start, target)
            if direct is not None:
                return FootstepPlan(direct, sum(s.cost for s in direct), 0, time.perf_counter() - t0)
            if not search:
                raise FootstepPlanError("no direct plan: a foot is more than a stride from the "
                                        "target's, or no order of single steps keeps every stance feasible")

        def h(feet):
            if target is not None:
                d = np.linalg.norm(feet - target, axis=1)
                return float(np.ceil(np.maximum(d - c.target_tol, 0.0) / c.max_stride).sum())
            d = math.hypot(*(feet[:, :2].mean(axis=0) - goal_xy))
            return 4.0 * max(d - tol, 0.0) / c.max_stride

        def done(feet):
            if target is not None:
                return bool(np.all(np.linalg.norm(feet - target, axis=1) <= c.target_tol))
            return math.hypot(*(feet[:, :2].mean(axis=0) - goal_xy)) <= tol

        tie = 0
        root = _Node(c.weight * h(start), h(start), 0, 0.0, start, -1, None, None)
        heap = [root]
        best_g = {self._key(start, -1): 0.0}
        expansions = 0
        while heap:
            node = heapq.heappop(heap)
            finish = [] if done(node.feet) else None
            if finish is None and target is not None and node.last >= 0:
                # Every foot within a stride of the target's: try stepping straight on.
                finish = self._direct(node.feet, target)
            if finish is not None:
                steps = list(finish)
                n = node
                while n.step is not None:
                    steps.append(n.step)
                    n = n.parent
                steps = steps[len(finish):][::-1] + list(finish)
                cost = node.g + sum(s.cost for s in finish)
                return FootstepPlan(steps, cost, expansions, time.perf_counter() - t0)
            if node.g > best_g.get(self._key(node.feet, node.last), math.inf) + 1e-9:
                continue                                   # a cheaper way here was expanded
            expansions += 1
            if expansions > c.max_expansions:
                raise FootstepPlanError(f"no footstep plan within {c.max_expansions} expansions "
                                        f"({time.perf_counter() - t0:.2f} s)")
            if time.perf_counter() - t0 > c.time_budget:
                raise FootstepPlanError(f"no footstep plan within the time budget of {c.time_budget} s "
                                        f"({expansions} expansions)")
            for feet, leg, cost, step in self._successors(node, target, goal_xy, goal_yaw):
                g = node.g + cost
                key = self._key(feet, leg)
                if g >= best_g.get(key, math.inf) - 1e-9:
                    continue
                best_g[key] = g
                tie += 1
                hf = h(feet)
                heapq.heappush(heap, _Node(g + c.weight * hf, hf, -tie, g, feet, leg, node, step))
        raise FootstepPlanError(f"no footstep plan: every stance reachable from the start was "
                                f"expanded ({expansions}) without reaching the target")
