"""A statically stable crawl: the heuristic walking controller for footsteps and teleoperation.

One footstep at a time, in the order back_right, front_right, back_left, front_left (two
lateral body shifts per cycle):

  shift   all four feet down; the body moves so that its centre of mass lies inside the
          support triangle of the three feet that stay down, by a margin;
  swing   the foot rises above the highest terrain along its path, travels, and comes down
          slightly below the foothold so that it presses onto the ground; it starts when a
          quarter of the shift's time is left (the body 90 % of the way there);
  settle  a short pause with the foot down before the next step.

Body height and pitch follow the terrain under the feet. Footholds come either from a queue
(a footstep plan) or, under teleoperation, from the nominal step for the commanded velocity,
moved to the best nearby cell of the terrain map (common/footholds.py, which the footstep
planner scores with too).

Pure: `update(t)` takes a time in seconds and returns the feet and body the legs should
realise; the executor turns that into joint angles with the closed-form IK.
"""

from __future__ import annotations

import copy
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from common.frames import Pose, quat_from_rpy, quat_to_rpy, stance_frame
from common.errors import KinematicsError
from common.kinematics import knee_fk, leg_fk, leg_ik
from common.model import load_model, standing_pose

from common.footholds import SHIN_RADIUS, FootholdWeights, foothold_terms, select_foothold, terrain_height
from .spline import min_jerk
from .statics import gravity_torques

CRAWL_SEQUENCE = (3, 1, 2, 0)
ABORT_DOWN = 0.1                     # s an aborted swing takes to put its foot down        # back_right, front_right, back_left, front_left
# Barycentric weights of the body-position candidates over the support triangle.
_TRI_WEIGHTS = np.array([(a, b, 1 - a - b) for a in np.linspace(0, 1, 3) for b in np.linspace(0, 1, 3)
                         if a + b <= 1 + 1e-9] + [(0.5, 0.25, 0.25), (0.25, 0.5, 0.25), (0.25, 0.25, 0.5)])


# Points of the lower leg's axis checked against the terrain (fractions of the way from the
# foot to the knee), and the points of a swing (its phase) where the leg is on its way across.
_LEG_S = np.array([0.06, 0.2, 0.35, 0.5, 0.65, 0.8, 0.94])
_ACROSS_S = np.linspace(0.3, 0.75, 6)
# A shin this close to the ground beside the foot only grazes it (the capsule's bottom is
# 4 mm above flat ground there with the leg as it stands, and lower as it reaches out).
SHIN_GRAZE = 0.002

# The body's underside, body frame (x, y): where the ground must stay below it.
_BELLY = np.array([(x, y) for x in np.linspace(-0.12, 0.12, 7) for y in (-0.04, 0.0, 0.04)])


@dataclass(frozen=True)
class GaitConfig:
    # With a planning thread (the process; the harness between ticks) the crawl plans each
    # step from the stance `plan_lead` before the step before it ends, and the tick that
    # starts it only takes it (or plans it from that same stance when the thread has not
    # finished: the step does not depend on the thread's timing, and `trajlib replay` gives
    # the recorded commands). Off: every step is planned in the tick that starts it.
    plan_between_ticks: bool = True
    plan_lead: float = 0.02
    shift_time: float = 0.33          # shortest body shift
    shift_speed: float = 0.15         # m/s mean: longer shifts take longer
    shift_zmp: float = 0.01           # m: peak zero-moment-point excursion of a shift (0: off)
    swing_time: float = 0.32
    settle_time: float = 0.10
    # The swing starts this fraction of the shift before the shift ends: a minimum-jerk shift
    # is 90 % done at 0.75 of its time, and its deceleration moves the ZMP further into the
    # triangle it is entering (the matrix for other values: docs/results.md).
    lift_overlap: float = 0.25
    max_stride: float = 0.11          # longest step a leg takes, m
    max_turn: float = 0.25            # largest yaw change per cycle, rad
    max_body_yaw: float = 0.15        # body heading at most this far from the feet's, rad
    clearance: float = 0.035          # swing foot above the highest terrain on its path, m
    # The lower leg checked against the terrain where the leg will really be, at the body
    # placed for the step: at touchdown (the foothold chosen again if the shin would go more
    # than leg_refoot into the ground), in the body placement (every shin) and on the way
    # across (the swing's top raised, by at most leg_lift_max).
    leg_check: bool = True
    leg_lift_max: float = 0.03
    leg_refoot: float = 0.004         # m of the reaching shin in the ground that moves the foothold:
                                      # less only grazes it, not worth a steeper foothold
    margin: float = 0.03              # centre of mass inside the support triangle by this, m
    margin_tall: bool = True          # ... times the body's height over the lowest stance foot
                                      # against body_height (1 to 1.5)
    touchdown_depth: float = 0.004    # foot aimed this far below the foothold: a firm contact
    max_pitch: float = 0.15
    max_pitch_reach: float = 0.45     # ... and up to this where the feet are out of reach otherwise
    ref_slack: float = 0.065          # reference stance at most this far ahead of the real one, m
    place_weight: float = 0.3        # body placement: cost of 5 cm from the nominal place, against
                                      # the knee load (fraction of the peak torque)
    max_shift: float = 0.06           # body moves at most about this far in one shift, m
    abort_margin: float = 0.005       # swing aborted (foot put down) when the measured centre
    abort_tilt: float = 0.12          # of mass gets this close to the edge, or the body tilts
                                      # this far (rad) from its target
    com_offset: tuple = (0.0, 0.0)    # centre of mass from the body origin (x, y), body frame
    # Nominal feet at (+-stance_x, +-stance_y, -body_height) in the body frame. The knee
    # (1.02 N m peak) is the weak joint: feet a little inboard of the hips keep the shin
    # steep; 8 cm fore and aft gives support triangles long enough for a 3 cm margin on both
    # sides of the diagonal the body crosses twice a cycle. A little lower than standing
    # (0.135) for reach.
    body_height: float = 0.125
    stance_x: float = 0.08
    stance_y: float = 0.085
    foothold: FootholdWeights = field(default_factory=FootholdWeights)
    belly_clearance: float = 0.0      # body origin at least this far over the ground under the body, m (0: off)
    # The walking controller by name (executor/flow.py GAITS): "crawl" stops the body for each
    # leg; "flow", the flowing crawl, moves it through the swings (the settings below).
    style: str = "crawl"
    step_min: float = 0.30            # shortest step (four-foot phase and swing) on flat ground, s
    step_max: float = 0.80            # longest step, s (slow commands take shorter strides)
    rough_slowdown: float = 6.0       # s of step time per m of height spread under the step
    rough_full: float = 0.03          # height spread at which the flowing crawl is at its most careful, m
    lift_slack: float = 0.005         # ... and lifts a leg with the COM this much short of the margin, m
    rough_stride: float = 0.03        # the longest stride halves where the height spread is this, m
    swing_frac: float = 0.6           # swing's share of the step time ...
    swing_min: float = 0.20           # ... within swing_min .. swing_time
    ds_min: float = 0.08              # shortest four-foot phase, s
    swing_travel: float = 0.06        # the ZMP reference moves on at most this far during a swing, m
    ref_speed: float = 0.3            # the ZMP reference moves at most this fast between triangles, m/s
    first_shift: float = 0.35         # four-foot phase of the first step from standing, s
    preview_horizon: float = 0.6      # ZMP preview, s (the cart-table time constant is ~0.11 s)
    preview_r: float = 1e-6           # weight of the COM jerk against the ZMP error
    lookahead: float = 0.6            # steps planned this far beyond the preview horizon, s
    slip_tol: float = 0.015           # a stance foot this far from its foothold at lift-off re-plans, m
    lift_margin: float = 0.02         # a leg lifts once the planned COM is this far inside the triangle ...
    lift_margin_measured: float = 0.01  # ... and the measured one this far, m
    lift_wait: float = 0.4            # ... or after waiting this long, s
    lag_slow: float = 0.015           # the measured body this far behind its target slows the plan ...
    lag_stop: float = 0.035           # ... and this far stops it, m
    lag_timeout: float = 0.6          # stopped this long: plan on from the measured body, s

    @property
    def step_time(self) -> float:
        return self.shift_time + self.swing_time + self.settle_time

    @property
    def cycle_time(self) -> float:
        return 4 * self.step_time


#: Named gait settings (GaitConfig overrides), chosen by `trajlib executor --gait NAME` and
#: compared side by side by `trajlib bench walk --compare preset=NAME`: "crawl", the default,
#: stops the body for each leg; "flow" moves it through the swings, keeps its belly clear of
#: the ground, and keeps the fixed margin (its ZMP preview has margins of its own).
GAIT_PRESETS: dict[str, dict] = {
    "crawl": {"style": "crawl"},
    "flow": {"style": "flow", "belly_clearance": 0.075, "max_pitch_reach": 0.35, "margin_tall": False},
}


@dataclass
class GaitOutput:
    feet: np.ndarray        # (4, 3) world targets
    body: Pose              # body pose the legs should realise
    stance: np.ndarray      # (4,) bool
    step: int               # footsteps completed
    phase: str              # "idle", "shift", "swing", "settle"
    swing_leg: int          # -1 when all feet are down


# ---------------------------------------------------------------- geometry helpers

def inset_polygon(poly, margin):
    """Shrink a convex counter-clockwise polygon (N, 2) by margin; None if nothing is left."""
    poly = np.asarray(poly, float)
    n = len(poly)
    lines = []
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        e = b - a
        L = np.hypot(*e)
        if L < 1e-9:
            return None
        nrm = np.array([-e[1], e[0]]) / L          # inward normal for CCW
        lines.append((nrm, nrm @ a + margin))      # inside: nrm . p >= c
    out = []
    for i in range(n):
        (n1, c1), (n2, c2) = lines[i - 1], lines[i]
        A = np.array([n1, n2])
        if abs(np.linalg.det(A)) < 1e-12:
            return None
        out.append(np.linalg.solve(A, [c1, c2]))
    out = np.array(out)
    # Collapsed (margin beyond the inradius): the offset lines still meet, in a polygon that
    # is turned inside out (or, past twice the inradius, point-reflected with its area
    # positive again); either way its corners lie outside some of the offset lines.
    for nrm, c in lines:
        if np.any(out @ nrm < c - 1e-9):
            return None
    area = 0.5 * np.sum(out[:, 0] * np.roll(out[:, 1], -1) - np.roll(out[:, 0], -1) * out[:, 1])
    return out if area > 1e-10 else None


def ccw(poly):
    poly = np.asarray(poly, float)
    area = 0.5 * np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    return poly if area > 0 else poly[::-1]


def project_to_polygon(p, poly):
    """Closest point of a convex CCW polygon to p (p itself when inside)."""
    p = np.asarray(p, float)
    n = len(poly)
    inside = True
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        e = b - a
        if e[0] * (p[1] - a[1]) - e[1] * (p[0] - a[0]) < 0:
            inside = False
            break
    if inside:
        return p.copy()
    best, best_d = None, np.inf
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        e = b - a
        s = np.clip((p - a) @ e / (e @ e), 0.0, 1.0)
        c = a + s * e
        d = np.hypot(*(p - c))
        if d < best_d:
            best, best_d = c, d
    return best


def stability_margin(p, feet_xy):
    """Signed distance of p inside the convex hull of the support feet (negative outside).

    Scalar arithmetic (it runs every swinging tick): the operations of ccw() and of the edge
    loop in the same order, np.hypot for the edge length, so the same bits as the arrays."""
    pts = np.asarray(feet_xy, float)[:, :2]
    n = len(pts)
    if n >= 8:                   # np.sum adds 8 or more terms in another order
        pts = ccw(pts).tolist()
    else:
        pts = pts.tolist()
        area = 0.0
        for i in range(n):       # twice ccw()'s area
            a, b = pts[i], pts[(i + 1) % n]
            area += a[0] * b[1] - b[0] * a[1]
        if not 0.5 * area > 0:
            pts = pts[::-1]
    px, py = float(p[0]), float(p[1])
    m = np.inf
    for i in range(n):
        a, b = pts[i], pts[(i + 1) % n]
        e0, e1 = b[0] - a[0], b[1] - a[1]
        m = min(m, (e0 * (py - a[1]) - e1 * (px - a[0])) / np.hypot(e0, e1))
    return m


def _min_jerk(s: float) -> float:
    """executor.spline.min_jerk on one float, without NumPy's scalar overhead (same bits)."""
    s = min(max(s, 0.0), 1.0)
    return s ** 3 * (10.0 + s * (-15.0 + 6.0 * s))


def lerp_pose_rpy(a: Pose, b: Pose, s: float) -> Pose:
    """The pose a fraction s of the way from a to b: position linear, roll, pitch and yaw each
    by the shorter way (playback.lerp_pose interpolates the quaternion instead)."""
    ra, rb = quat_to_rpy(a.quat), quat_to_rpy(b.quat)
    d = wrap_angle(rb - ra)
    r = ra + s * d
    return Pose(a.pos + s * (b.pos - a.pos), quat_from_rpy(*r))


# ---------------------------------------------------------------- the crawl

class CrawlGait:
    def __init__(self, config: GaitConfig = GaitConfig(), terrain=None, model=None):
        self.cfg = config
        self.terrain = terrain
        self.model = model or load_model()
        sx = np.array([1.0, 1.0, -1.0, -1.0])
        sy = np.array([1.0, -1.0, 1.0, -1.0])
        self.nominal = np.stack([sx * config.stance_x, sy * config.stance_y,
                                 np.full(4, -config.body_height)], axis=1)   # body frame
        self.body_height = config.body_height
        self.queue: deque = deque()      # (leg, xyz) footholds of a plan
        self.velocity = np.zeros(3)      # vx, vy (body frame), yaw rate
        self.footholds = None
        self.body = None
        self.steps_done = 0
        self._step = None                # the step under way (dict), or None when idle
        self._request = None             # background: what the next step is planned from
        self._restarts = 0               # start() calls: a step planned before one is void
        self._seq_pos = 0
        self.ik_failures = 0
        self.aborts = 0                  # swings cut short because the body was tipping
        self.step_observers: list = []   # f(step, t) called as each step starts (tools/falls.py)

    # -------------------------------------------------------- inputs

    def start(self, feet_world, body: Pose, t: float):
        """Begin from the measured stance: feet where they are, the body where it is."""
        self.footholds = np.asarray(feet_world, float).copy()
        self.body = Pose(np.asarray(body.pos, float).copy(), np.asarray(body.quat, float).copy())
        self._step = None
        self._moving_steps = 0
        f = stance_frame(self.footholds)
        self.ref = np.array([f.x, f.y, f.yaw])   # where the stance should be
        self._t_idle = t
        self._request = None
        self._restarts += 1

    def set_velocity(self, vx: float, vy: float, yaw_rate: float):
        self.velocity = np.array([vx, vy, yaw_rate], float)

    def observe_feet(self, feet_world):
        """Measured foot positions (FK of the measured joints at the measured body pose).

        At the start of each step the stance footholds are taken from them, so that body
        targets and leg targets follow where the feet really are, not where they were aimed.
        """
        self._measured = np.asarray(feet_world, float).copy()

    def _tipping(self, st) -> bool:
        """The measured centre of mass is within `abort_margin` of the support triangle's edge
        (or outside it), or the body has rolled or pitched away from its target."""
        mb = getattr(self, "_measured_body", None)
        if mb is None:
            return False
        com = mb.pos[:2] + mb.R[:2, :2] @ np.asarray(self.cfg.com_offset)
        if stability_margin(com, self.footholds[st["stance"], :2]) < self.cfg.abort_margin:
            return True
        # Pose.rpy: each pose's angles computed once (the target's stays for the whole step).
        tilt = np.abs(mb.rpy[:2] - st["body_to"].rpy[:2]).max()
        return tilt > self.cfg.abort_tilt

    def observe_body(self, body: Pose):
        """The measured body pose (kept for the controller's use; the crawl itself plans from
        the feet)."""
        self._measured_body = body

    def add_footholds(self, plan):
        """Queue (leg, xyz) footholds of a footstep plan; they come before teleoperation."""
        for leg, xyz in plan:
            self.queue.append((int(leg), np.asarray(xyz, float)))

    @property
    def idle(self) -> bool:
        return self._step is None

    @property
    def step(self) -> dict | None:
        """The step under way (leg, start, target, body_from, body_to, t0, ...), or None."""
        return self._step

    @property
    def ahead(self) -> dict | None:
        """Background: the next step planned between ticks and not yet taken, or None."""
        return None if self._request is None else self._request["plan"]

    @property
    def planned(self) -> int:
        """Steps planned and not finished (the one under way included)."""
        return int(self._step is not None)

    #: True: somebody calls plan_ahead between ticks (the executor's planning thread, the
    #: harness). With GaitConfig.plan_between_ticks the crawl then plans each step there,
    #: from the stance a tick recorded for it (`_request_next`), and the tick that starts it
    #: takes it; else it plans each step in the tick that starts it.
    background = False

    #: Called at safe points of step planning (between body-place candidates): the process
    #: shell sets it so that a planning thread gives way to a tick that is due (the call
    #: returns at once on the tick's own thread). Never called holding a lock the tick takes.
    yield_point = staticmethod(lambda: None)

    #: A command that changed by more than this (vx, vy m/s; yaw rate rad/s) since a step
    #: was requested makes the tick plan that step again from the stance as it is.
    COMMAND_TOLERANCE = np.array([0.01, 0.01, 0.05])

    def plan_ahead(self, now=None, max_steps: int = 8) -> int:
        """With `background`: plan the step a tick requested, from the state recorded with
        the request (nothing of the crawl itself is read or changed, so a tick may run
        meanwhile). Returns how many steps it planned (0 or 1)."""
        req = self._request
        if not self._ahead_planning() or req is None or req["plan"] is not None:
            return 0
        req["plan"] = req["state"]._make_step(0.0)
        return 1

    def _request_next(self, t: float, done_state: dict | None = None) -> None:
        """Background: record what the next step is planned from, copied so that later ticks
        change nothing of it. done_state (the step under way, about to end) gives the stance
        as it will be then: its foot at the target, the step counters advanced."""
        state = copy.copy(self)
        state.footholds = self.footholds.copy()
        state.queue = deque(self.queue)
        state.velocity = self.velocity.copy()
        state.ref = np.array(self.ref, float)
        m = getattr(self, "_measured", None)
        state._measured = None if m is None else m.copy()
        state.step_observers, state._request = [], None
        if done_state is not None:
            state.footholds[done_state["leg"]] = done_state["target"]
            state.body = done_state["body_to"]
            state._moving_steps, state._seq_pos = self._moving_steps + 1, self._seq_pos + 1
        self._request = dict(state=state, plan=None, restarts=self._restarts, t=t,
                             queued=self.queue[0] if self.queue else None)

    def _take_request(self, t: float) -> None:
        """Background: start the requested step: the planning thread's, or planned here from
        the same recorded state when the thread has not finished it (the same step either
        way); planned anew from the stance as it is when the queue, the command or the
        stance changed since the request."""
        req, self._request = self._request, None
        stale = req is None or req["restarts"] != self._restarts \
            or np.any(np.abs(req["state"].velocity - self.velocity) > self.COMMAND_TOLERANCE) \
            or (req["queued"] is not None and not (self.queue and self.queue[0] is req["queued"])) \
            or (req["queued"] is None and bool(self.queue))
        if stale:
            self._plan_step(t)
            return
        plan = req["plan"] if req["plan"] is not None else req["state"]._make_step(0.0)
        self._adopt(plan, t)

    def wants_to_move(self) -> bool:
        return bool(self.queue) or bool(np.any(np.abs(self.velocity) > 1e-4))

    def _ahead_planning(self) -> bool:
        return self.background and self.cfg.plan_between_ticks

    # -------------------------------------------------------- planning

    def next_leg(self) -> int:
        seq = CRAWL_SEQUENCE if self.velocity[0] >= 0 else CRAWL_SEQUENCE[::-1]
        leg = seq[self._seq_pos % 4]
        return leg

    def _stride_target(self, leg: int, footholds, ref, moving_steps: int, step_time: float, max_stride=None,
                       knee_rel=None):
        """The foothold of `leg` under teleoperation, and the reference stance advanced by one
        step of `step_time` (pure: the crawl and the flowing crawl both plan with it).
        knee_rel: the knee relative to the foot for the lower-leg check (default: as standing)."""
        cfg = self.cfg
        ref = np.array(ref, float)
        cycle_time = 4.0 * step_time
        # From a standstill the stride grows over the first cycle: the last leg of that cycle
        # would otherwise be left a whole stride behind, out of reach.
        v = self.velocity * min(1.0, (moving_steps + 1) / 4.0)
        speed = np.hypot(v[0], v[1]) * cycle_time
        max_stride = cfg.max_stride if max_stride is None else max_stride
        if speed > max_stride:
            v[:2] *= max_stride / speed
        v[2] = np.clip(v[2], -cfg.max_turn / cycle_time, cfg.max_turn / cycle_time)
        # The reference stance advances with the commanded velocity, one step's worth per
        # step. Footholds are placed from it, not from the last footholds, so that foothold
        # adjustments do not add up to a drift; it is kept within reach of the real stance.
        frame = stance_frame(footholds)
        centre = np.array([frame.x, frame.y])
        c, s = np.cos(ref[2]), np.sin(ref[2])
        ref[:2] += step_time * np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])
        ref[2] += step_time * v[2]
        off = ref[:2] - centre
        dist = np.hypot(*off)
        if dist > cfg.ref_slack:
            ref[:2] = centre + off * cfg.ref_slack / dist
        dyaw = wrap_angle(ref[2] - frame.yaw)
        ref[2] = frame.yaw + np.clip(dyaw, -0.35, 0.35)
        # In a steady crawl the leg about to swing sits 3/8 of a stride behind its nominal
        # place and lands 5/8 ahead; the reference is the stance centroid at a step's start,
        # so aim 5/8 of a cycle's travel ahead of it.
        lead = 5.0 / 8.0 * cycle_time - step_time
        yaw = ref[2] + v[2] * lead
        c, s = np.cos(ref[2]), np.sin(ref[2])
        ahead = ref[:2] + lead * np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])
        # Nominal foot relative to the (body-centred) feet frame.
        nom = self.nominal[leg, :2] - self.nominal[:, :2].mean(axis=0)
        cy, sy = np.cos(yaw), np.sin(yaw)
        nominal_xy = ahead + np.array([cy * nom[0] - sy * nom[1], sy * nom[0] + cy * nom[1]])
        knee_rel = self.knee_rel(leg, footholds) if knee_rel is None else knee_rel
        return select_foothold(self.terrain, nominal_xy, knee_rel, self.model.foot_radius, cfg.foothold), ref

    def knee_rel(self, leg: int, footholds=None) -> np.ndarray:
        """Knee minus foot at the standing pose, world axes (for the shin check)."""
        knee = knee_fk(leg, standing_pose()[3 * leg:3 * leg + 3], self.model)
        rel = knee - self.nominal[leg]
        yaw = stance_frame(self.footholds if footholds is None else footholds).yaw
        c, s = np.cos(yaw), np.sin(yaw)
        return np.array([c * rel[0] - s * rel[1], s * rel[0] + c * rel[1], rel[2]])

    def _body_target(self, stance_legs, feet_after, swing_apex=(), footholds=None, body_now=None,
                     ref_yaw=None) -> Pose:
        """The body pose for one step: the place over the support triangle of `stance_legs`
        (footholds before the step: `footholds`, default the crawl's own) that keeps every
        foot within reach and asks least of the knees; `body_now` (default the crawl's body)
        is where the body comes from."""
        cfg = self.cfg
        footholds = self.footholds if footholds is None else footholds
        body_now = self.body if body_now is None else body_now
        frame = stance_frame(feet_after)
        # Heading from the reference (the commanded one), not from the feet: the front and
        # rear feet are only about 16 cm apart, so a foothold moved 1 cm sideways to a better
        # cell turns the feet's frame by 0.06 rad, and a body that followed it would wander.
        yaw = frame.yaw
        ref_yaw = self.ref[2] if ref_yaw is None else ref_yaw
        yaw += float(np.clip(wrap_angle(ref_yaw - yaw), -cfg.max_body_yaw, cfg.max_body_yaw))
        tri3 = ccw(footholds[list(stance_legs)])
        tri = tri3[:, :2]
        z_front, z_rear = feet_after[:2, 2].mean(), feet_after[2:, 2].mean()
        z = feet_after[:, 2].mean() + self.body_height
        margin = cfg.margin
        if cfg.margin_tall:
            # Over its lowest stance foot (going down steps, a front foot a tread or two below
            # the rear one) the body stands taller than its nominal height, and the zero-moment
            # point leaves the centre of mass by a h / g: the margin grows in proportion.
            h = z - float(np.min(tri3[:, 2]))
            margin = cfg.margin * float(np.clip(h / self.body_height, 1.0, 1.5))
        region = inset_polygon(tri, margin)
        c, s = np.cos(yaw), np.sin(yaw)
        com = np.array([c * cfg.com_offset[0] - s * cfg.com_offset[1], s * cfg.com_offset[0] + c * cfg.com_offset[1]])
        # Aim between the stance before and after the step: aiming at the stance after it
        # leaves the swing leg, the rearmost relative to its hip, out of reach.
        want = 0.5 * (np.array([frame.x, frame.y]) + footholds[:, :2].mean(axis=0)) + com
        if region is None:       # margin wider than the triangle allows: its centroid
            region = tri.mean(axis=0, keepdims=True)
            xy = region[0]
        else:
            xy = project_to_polygon(want, region)
        length = np.hypot(*(feet_after[:2, :2].mean(axis=0) - feet_after[2:, :2].mean(axis=0)))
        pitch = float(np.clip(-np.arctan2(z_front - z_rear, max(length, 1e-3)), -cfg.max_pitch, cfg.max_pitch))
        if cfg.belly_clearance > 0:
            # Over a rock or a ridge between the feet the body rises (the legs' reach allowing,
            # which the candidates below check): it must not drag its belly over the ground.
            c_, s_ = np.cos(yaw), np.sin(yaw)
            u, v = _BELLY[:, 0], _BELLY[:, 1]
            under = terrain_height(self.terrain, xy[0] + c_ * u - s_ * v, xy[1] + s_ * u + c_ * v)
            z = max(z, float(np.max(under)) + cfg.belly_clearance)
        quat = quat_from_rpy(0.0, pitch, yaw)
        # Candidates over the support region; each must keep all four feet (the swing one at
        # lift-off and at touch-down) within reach. The knee (1.02 N m) is the joint that
        # gives out first, so the best candidate is the one that asks least of the knees
        # while the leg swings, with a small pull towards the nominal place.
        if region.shape[0] >= 3:
            cands = np.vstack([[xy], _TRI_WEIGHTS @ region])
        else:
            cands = region
        here = footholds[:, :2].mean(axis=0)
        now = body_now.pos[:2] + com
        # Also the places nearest to where the body is: the shortest shifts that are stable.
        cands = np.vstack([cands, [project_to_polygon(p, region) if region.shape[0] >= 3 else region[0]
                                   for p in (here + 0.5 * (xy - here), here, now, now + 0.5 * (xy - now))]])
        stance = np.zeros(4, bool)
        stance[list(stance_legs)] = True
        touchdown = feet_after.copy()                 # where the swing foot is aimed, pressing in
        touchdown[~stance, 2] -= cfg.touchdown_depth
        swing_leg = int(np.flatnonzero(~stance)[0]) if (~stance).any() else -1
        best = self._best_place(cands, com, z, quat, footholds, touchdown, stance, swing_leg, swing_apex, xy, body_now)
        if best is None and cfg.max_pitch_reach > cfg.max_pitch:
            # Nothing within reach at this height and pitch (a step up or down of a board's
            # height between the front and the rear feet): pitch with the ground, up to
            # max_pitch_reach, and try the body a little lower and higher.
            terrain_pitch = -np.arctan2(z_front - z_rear, max(length, 1e-3))
            for pt in (np.clip(terrain_pitch, -cfg.max_pitch_reach, cfg.max_pitch_reach), pitch):
                for dz in (0.0, -0.015, 0.015, -0.03, 0.03):
                    q2 = quat_from_rpy(0.0, float(pt), yaw)
                    best = self._best_place(cands, com, z + dz, q2, footholds, touchdown, stance, swing_leg,
                                            swing_apex, xy, body_now)
                    if best is not None:
                        return best
        if best is not None:
            return best
        return Pose(np.array([xy[0] - com[0], xy[1] - com[1], z]), quat)

    def _best_place(self, cands, com, z, quat, footholds, touchdown, stance, swing_leg, swing_apex, xy, body_now):
        """The candidate body place (at height z, orientation quat) within reach of every foot
        that asks least of the knees; None if none is within reach."""
        cfg = self.cfg
        best, best_cost = None, np.inf
        for p in cands:
            self.yield_point()
            body = Pose(np.array([p[0] - com[0], p[1] - com[1], z]), quat)
            q = self._ik_or_none(body, footholds)
            q_down = None if q is None else self._ik_or_none(body, touchdown)
            if q_down is None:
                continue
            tau = gravity_torques(q, body, stance, self.model, com_xy=p)
            load = np.max(np.abs(tau) / self.model.effort)
            # Long shifts drag the stance feet and launch the body: they cost too.
            cost = load + cfg.place_weight * np.hypot(*(p - xy)) / 0.05 + \
                max(0.0, np.hypot(*(p - body_now.pos[:2])) - cfg.max_shift) / 0.01
            shin = 0.0
            if cfg.leg_check and cost < best_cost:
                # A lower leg resting on the ground (a rear leg left far behind on a tread
                # going down, its shin flat along it): 1 cm costs as much as the knees' peak.
                q_legs = np.where(np.repeat(stance, 3), q, q_down)
                feet_legs = np.where(stance[:, None], footholds, touchdown)
                shin = self.shins_into_ground(body, feet_legs, q_legs)
                cost += shin / 0.01
            # The swing foot at its highest, over the start and over the foothold: out of
            # reach there (the hip roll at its limit, mostly) it cannot follow its path.
            apex_ok = swing_leg < 0 or all(self.reachable(swing_leg, body, a) for a in swing_apex)
            if not apex_ok:
                cost += 10.0
            if cost < best_cost:
                best, best_cost = body, cost
            if best is body and load < 0.6 and apex_ok and shin == 0.0:
                break          # the nominal place (tried first) asks little enough: keep it
        return best

    def reachable(self, leg: int, body: Pose, foot_world) -> bool:
        try:
            leg_ik(leg, body.apply_inverse(np.asarray(foot_world, float)[None])[0], self.model)
            return True
        except KinematicsError:
            return False

    def _ik_or_none(self, body: Pose, feet):
        local = body.apply_inverse(feet)
        try:
            return np.concatenate([leg_ik(i, local[i], self.model) for i in range(4)])
        except KinematicsError:
            return None

    def _clearance_height(self, start, target) -> float:
        """Height of the swing's top: the highest terrain under the straight path (and 1.5 cm
        either side), plus the clearance."""
        s = np.linspace(0.0, 1.0, 25)
        path = start[:2] + s[:, None] * (target[:2] - start[:2])
        d = target[:2] - start[:2]
        n = np.array([-d[1], d[0]]) / max(np.hypot(*d), 1e-9) * 0.015
        k = np.array([-1.0, 0.0, 1.0])[:, None]            # one height query: each costs ~0.3 ms
        top = terrain_height(self.terrain, path[:, 0] + k * n[0], path[:, 1] + k * n[1]).max()
        return float(max(top + self.model.foot_radius, start[2], target[2]) + self.cfg.clearance)

    def knee_rel_at(self, leg: int, body: Pose, foot_world):
        """The knee minus the foot, world axes, with the body at `body` and the foot at
        foot_world; None out of reach."""
        foot_world = np.asarray(foot_world, float)
        try:
            q = leg_ik(leg, body.apply_inverse(foot_world[None])[0], self.model)
        except KinematicsError:
            return None
        return body.apply(knee_fk(leg, q, self.model)[None])[0] - foot_world

    def foothold_shin(self, target, knee_rel) -> float:
        t = foothold_terms(self.terrain, np.asarray(target, float)[None, :2], target[:2], knee_rel,
                           self.model.foot_radius)
        return float(t["shin"][0])

    def shin_penetration(self, leg: int, body: Pose, feet) -> float:
        """How far the terrain rises into the lower leg (its capsule on the foot-knee line)
        over the foot positions `feet` (N, 3) of `leg`, the body at `body`; 0 when clear."""
        pts = []
        for f in feet:
            kr = self.knee_rel_at(leg, body, f)
            if kr is not None:
                pts.append(f + _LEG_S[:, None] * kr)
        return self._ground_in_shin(np.concatenate(pts)) if pts else 0.0

    def shins_into_ground(self, body: Pose, feet_world, q) -> float:
        """How far the terrain rises into any lower leg with the joints at q (12) and the feet
        at feet_world (4, 3), the body at `body`; 0 when every shin is clear."""
        knees = body.apply(np.array([knee_fk(i, q[3 * i:3 * i + 3], self.model) for i in range(4)]))
        feet_world = np.asarray(feet_world, float)
        pts = (feet_world[:, None, :] + _LEG_S[None, :, None] * (knees - feet_world)[:, None, :]).reshape(-1, 3)
        return self._ground_in_shin(pts)

    def _ground_in_shin(self, axis_points) -> float:
        """How far the terrain rises above the capsule's underside at points (N, 3) of a
        lower leg's axis, less the graze; 0 when clear (one height query)."""
        under = terrain_height(self.terrain, axis_points[:, 0], axis_points[:, 1])
        return float(max(0.0, np.max(under - (axis_points[:, 2] - SHIN_RADIUS)) - SHIN_GRAZE))

    def leg_clearance(self, leg: int, start, target, z_clear: float, body: Pose) -> float:
        """The swing's top raised until the whole lower leg, not only the foot, passes over
        the terrain on the way across (a reaching leg's knee hangs lower than its foot), as
        far as the leg reaches."""
        st = dict(start=start, target=target, z_clear=z_clear)
        across = [self.swing_point(st, s) for s in _ACROSS_S]
        pen = self.shin_penetration(leg, body, across)
        if pen <= 0.0:
            return z_clear
        for lift in (pen + 0.005, 0.5 * (pen + 0.005)):
            z = z_clear + min(lift, self.cfg.leg_lift_max)
            if all(self.reachable(leg, body, a) for a in ((start[0], start[1], z), (target[0], target[1], z))):
                return z
        return z_clear

    def check_leg(self, leg: int, start, target, z_clear: float, body_to: Pose, place, restride=None):
        """The lower-leg check of a planned step (GaitConfig.leg_check), both gaits: the
        foothold was scored with the lower leg as it stands; reaching out from the body
        placed for the step the shin lies much flatter (a front knee 9 cm behind and 5 cm
        above the foot, not 3 and 10) and can rest on a rock the standing check passed, so it
        is scored again with the knee where it will be and chosen again (`restride(knee_rel)`
        gives the new foothold; None for a queued, planned one), and the swing's top rises
        until the whole lower leg passes over the ground. `place(target)` gives the step's
        (z_clear, body_to) for a foothold. Returns (target, z_clear, body_to)."""
        if restride is not None:
            kr = self.knee_rel_at(leg, body_to, target)
            if kr is not None and self.foothold_shin(target, kr) > self.cfg.leg_refoot:
                again = restride(kr)
                if np.hypot(*(again[:2] - target[:2])) > 1e-6:
                    target = again
                    z_clear, body_to = place(target)
        return target, self.leg_clearance(leg, start, target, z_clear, body_to), body_to

    def _plan_step(self, t: float):
        self._adopt(self._make_step(t), t)

    def next_step(self, t: float = 0.0) -> dict:
        """The step the crawl would take next from its stance as it is (leg, start, target,
        z_clear, body_to, ...), planned and not taken: nothing of the crawl changes."""
        return self._make_step(t)["step"]

    def _make_step(self, t: float) -> dict:
        """The next step from the stance as it is, the feet taken where they were measured
        (within 3 cm): the step and what taking it changes (footholds, reference, queue);
        nothing of the crawl changes here (the planning thread calls it beside the ticks)."""
        footholds = self.footholds.copy()
        m = getattr(self, "_measured", None)
        if m is not None:
            close = np.linalg.norm(m - footholds, axis=1) < 0.03
            footholds[close] = m[close]
        queued = self.queue[0] if self.queue else None
        if queued is not None:
            leg, target = queued
            ref = self.ref
        else:
            leg = self.next_leg()
            target, ref = self._stride_target(leg, footholds, self.ref, self._moving_steps, self.cfg.step_time)
        stance = [i for i in range(4) if i != leg]
        start = footholds[leg].copy()

        def place(target):
            after = footholds.copy()
            after[leg] = target
            z_clear = self._clearance_height(start, target)
            apex = [(start[0], start[1], z_clear), (target[0], target[1], z_clear)]
            return z_clear, self._body_target(stance, after, apex, footholds=footholds, ref_yaw=ref[2])
        z_clear, body_to = place(target)
        if self.cfg.leg_check:
            restride = None if queued is not None else (lambda kr: self._stride_target(
                leg, footholds, self.ref, self._moving_steps, self.cfg.step_time, knee_rel=kr)[0])
            target, z_clear, body_to = self.check_leg(leg, start, target, z_clear, body_to, place, restride)
        # Long shifts take longer: dragged at speed, the stance feet slip and the body lunges.
        # And the body's acceleration moves the zero-moment point away from the centre of
        # mass by a h / g: a minimum-jerk shift of d in T peaks at 5.77 d / T^2, so T is long
        # enough to keep that within shift_zmp of the static place (the margin is static).
        d = float(np.hypot(*(body_to.pos[:2] - self.body.pos[:2])))
        h = max(float(body_to.pos[2] - np.mean(footholds[:, 2])), 0.05)
        t_zmp = np.sqrt(5.77 * d * h / (9.81 * self.cfg.shift_zmp)) if self.cfg.shift_zmp > 0 else 0.0
        t_shift = max(self.cfg.shift_time, d / self.cfg.shift_speed, t_zmp)
        step = dict(leg=leg, t0=t, t_shift=t_shift, start=start, target=target, z_clear=z_clear,
                    body_from=self.body, body_to=body_to, stance=stance)
        return dict(step=step, footholds=footholds, ref=ref, queued=queued)

    def _adopt(self, plan: dict, t: float) -> None:
        if plan["queued"] is not None:
            self.queue.popleft()
        self.footholds, self.ref = plan["footholds"], plan["ref"]
        self._step = dict(plan["step"], t0=t)
        for f in self.step_observers:
            f(self._step, t)

    # -------------------------------------------------------- output

    def _abort_swing(self, st, p, tau: float) -> None:
        """The centre of mass is leaving the support triangle: the swing foot, at p, goes down
        where it is, straight below (at most 5 cm below where it lifted), from time tau."""
        z = float(terrain_height(self.terrain, p[0], p[1])) + self.model.foot_radius
        st.update(target=np.array([p[0], p[1], max(z, st["start"][2] - 0.05)]), t_abort=tau, abort_from=p)
        self.aborts += 1

    def _lowering(self, st, tau: float):
        """An aborted swing's foot at time tau, going straight down over ABORT_DOWN, and
        whether it is down."""
        a = float(min_jerk((tau - st["t_abort"]) / ABORT_DOWN))
        down = st["target"] - [0.0, 0.0, self.cfg.touchdown_depth]
        return st["abort_from"] + a * (down - st["abort_from"]), a >= 1.0

    def swing_point(self, st, s: float) -> np.ndarray:
        # Up, across at clearance height, down: lift in the first 30 %, travel between 25 %
        # and 75 %, lower in the last 25 %. Moving across while still low stubs the toe on
        # the rock in front of it.
        # In floats (this runs every swinging tick): the arrays' operations, element by element.
        s = float(s)
        h = _min_jerk((s - 0.25) / 0.5)
        x0, y0, z0 = np.asarray(st["start"], float).tolist()
        x1, y1, z1 = np.asarray(st["target"], float).tolist()
        zc = float(st["z_clear"])
        down = z1 - self.cfg.touchdown_depth
        if s < 0.5:
            z = z0 + (zc - z0) * _min_jerk(s / 0.3)
        else:
            z = zc + (down - zc) * _min_jerk((s - 0.75) / 0.25)
        return np.array([x0 + h * (x1 - x0), y0 + h * (y1 - y0), z])

    def update(self, t: float) -> GaitOutput:
        cfg = self.cfg
        if self._step is None and self.wants_to_move():
            if not self._ahead_planning():
                self._plan_step(t)
            elif self._request is None:
                # From rest: the first step planned from the stance of this tick, taken
                # plan_lead later (the thread's time to plan it).
                self._request_next(t)
            elif t >= self._request["t"] + cfg.plan_lead - 1e-9 or self._request["restarts"] != self._restarts:
                self._take_request(t)
        elif self._step is None:
            self._moving_steps = 0
            self._request = None
        st = self._step
        feet = self.footholds.copy()
        stance = np.ones(4, bool)
        if st is None:
            return GaitOutput(feet, self.body, stance, self.steps_done, "idle", -1)
        tau = t - st["t0"]
        leg = st["leg"]
        self.body = st["body_to"]
        phase = "settle"
        done = False
        t_shift = st["t_shift"]
        if tau < t_shift:
            self.body = lerp_pose_rpy(st["body_from"], st["body_to"], float(min_jerk(tau / t_shift)))
        t_lift = t_shift * (1.0 - cfg.lift_overlap)
        if tau < t_lift:
            phase = "shift"
        elif "t_abort" in st:
            # Aborted swing: the foot goes straight down, then settles as usual.
            feet[leg], stance[leg] = self._lowering(st, tau)
            left = ABORT_DOWN + cfg.settle_time - (tau - st["t_abort"])
            done = left <= 0
            self._request_before_end(t, st, left)
        elif tau < t_lift + cfg.swing_time:
            p = self.swing_point(st, (tau - t_lift) / cfg.swing_time)
            if self._tipping(st):
                self._abort_swing(st, p, tau)       # carry on from four feet; the next step re-plans
            feet[leg] = p
            stance[leg] = False
            phase = "swing"
        else:
            feet[leg] = st["target"] - [0.0, 0.0, cfg.touchdown_depth]
            left = t_lift + cfg.swing_time + cfg.settle_time - tau
            done = left <= 0
            self._request_before_end(t, st, left)
        if done:
            self.footholds[leg] = st["target"]
            self.steps_done += 1
            self._moving_steps += 1
            self._seq_pos += 1
            self._step = None
            feet = self.footholds.copy()
        return GaitOutput(feet, self.body, stance, self.steps_done, phase, leg if phase == "swing" else -1)

    def _request_before_end(self, t: float, st: dict, left: float) -> None:
        """Background: the next step requested `plan_lead` (at most the settle) before this
        one ends, from the stance as it will be then."""
        lead = min(self.cfg.plan_lead, self.cfg.settle_time)
        if self._ahead_planning() and self._request is None and left <= lead + 1e-9:
            self._request_next(t, st)

    # -------------------------------------------------------- joints

    def joint_targets(self, out: GaitOutput, body_cmd: Pose | None = None) -> np.ndarray:
        """12 joint angles realising the feet relative to the (corrected) body pose."""
        body = body_cmd or out.body
        local = body.apply_inverse(out.feet)
        rows = local.tolist()            # leg_ik reads floats: cheaper from lists than from arrays
        q = np.empty(12)
        for i in range(4):
            try:
                q[3 * i:3 * i + 3] = leg_ik(i, rows[i], self.model)
            except KinematicsError:
                # Out of reach or past a limit: the nearest angles it can hold.
                self.ik_failures += 1
                q[3 * i:3 * i + 3] = ik_towards(i, local[i], self.model)
        return q


def wrap_angle(a):
    """Angle(s) into [-pi, pi)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


def ik_towards(leg, target, model):
    """Joint angles for a foot target the leg cannot reach within its limits: the angles
    closest to it that it can hold, and continuous as the target moves.

    Past a joint limit (the hip roll, mostly, when the swing foot rises beside a body
    shifted away from it) the angles are clipped to the limit. Out of reach (too far, or
    too close to the hip), the foot stops where the hip-foot line leaves the workspace.
    The standing pose only when nothing on that line solves: the old fallback jumped to it
    whenever the roll passed its limit, and a set-point that leaps 0.5 rad drives a swing
    foot into the ground.
    """
    target = np.asarray(target, float)
    i0 = 3 * leg
    lo, hi = model.q_min[i0:i0 + 3], model.q_max[i0:i0 + 3]
    try:
        return np.clip(leg_ik(leg, target, model, check_limits=False), lo, hi)
    except KinematicsError:
        pass
    g = model.legs[leg]

    def solve(f):                        # the point a fraction f of the way from the hip
        try:
            return leg_ik(leg, g.hip + f * (target - g.hip), model, check_limits=False)
        except KinematicsError:
            return None
    # On the ray from the hip through the target the leg reaches a range of distances, and
    # the standing foot's distance is inside it: bisect between that point (solves) and
    # the target (does not) for the reachable point nearest the target, beyond the reach
    # or inside the inner reach alike.
    dist = float(np.linalg.norm(target - g.hip))
    nominal = float(np.linalg.norm(leg_fk(leg, standing_pose()[i0:i0 + 3], model) - g.hip))
    a, b = nominal / max(dist, 1e-9), 1.0
    best = solve(a)
    if best is None:
        return np.clip(standing_pose()[i0:i0 + 3], lo, hi)
    for _ in range(20):
        mid = 0.5 * (a + b)
        q = solve(mid)
        if q is not None:
            best, a = q, mid
        else:
            b = mid
    return np.clip(best, lo, hi)
