"""Why the crawl fell: the story of the last steps before a fall, from the simulator's truth.

    python -m tools.falls SPEC [--terrain-dir D] [--vx 0.06] [--latency] [--seconds 90]

Runs the in-process harness (tools/harness.py) with a constant teleop speed and watches
every tick: the crawl's plan of each step (leg, foothold, timing, body target), the
simulator's ground truth (body pose, feet, joint torques) and MuJoCo's contacts (which
robot geoms touch the terrain). When the robot falls it prints, for the last few steps:
the foothold planned vs where the foot landed and when (early / late touchdown), the
foothold's terrain (common.footholds.foothold_terms), the slip of the stance feet, the
smallest stability margin of the measured centre of mass over the real support triangle
during the swing, the body tilt against its target, IK failures, swing aborts, the knee
torque, and the robot geoms other than the feet that touched the terrain; then a one-line
verdict (the most likely cause).

SPEC is a terrain spec (common.terrain.load_terrain) whose items may also be fresh boards:
`rocks:SEED[:N_ROCKS]`, `logs:SEED[:N_LOGS]`, `steps:SEED[:N_STEPS]` (common/terrain/boards.py;
a steps board followed by itself turned round, as `trajlib bench walk` lays it).
A diagnostic tool: it reads the simulator's world, which the stack never does.

The step-by-step crawl (CrawlGait) is followed plan by plan (its `_adopt` is wrapped). A
gait with its own `update` (executor/flow.py) is followed from its outputs instead: a step
begins when a leg starts to swing and its foothold is the swing's last target, so the
touchdown time is measured against the swing's end (an early contact reads as on time;
its height error still shows).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field

import numpy as np

from common.frames import quat_to_rpy
from common.model import LEGS

#: Thresholds of the verdict (metres, seconds, fractions).
LAND_XY_TOL = 0.012       # landed this far from the foothold: the foot missed it
LAND_Z_TOL = 0.010
EARLY_S = 0.06            # contact this long before the planned touchdown: early
LATE_S = 0.04             # ... after it: late
SLIP_TOL = 0.012          # a stance foot moved this far while down
KNEE_SAT = 0.97           # knee torque at this fraction of its peak: saturated
ONSET_TILT = 0.15        # body this far (rad) from its target roll/pitch: the fall has begun
ONSET_HEIGHT = 0.075     # ... or this low over the terrain (m)
SHORT = {n: "".join(w[0] for w in n.split("_")).upper() for n in LEGS}   # front_left -> FL


# ------------------------------------------------------------------ terrain specs

def resolve_terrain(spec, terrain_dir=None):
    """A HeightMap for a spec whose items may be `rocks:SEED[:N]`, `logs:SEED[:N]`,
    `steps:SEED[:N]` (fresh boards; steps up, then the same down) besides what common.terrain.load_terrain reads."""
    from common.terrain import HeightMap, load_terrain
    from common.terrain.boards import logs_board, rocks_board, steps_board
    from common.terrain.compose import compose
    if isinstance(spec, HeightMap):
        return spec
    items = [s.strip() for s in str(spec).split(",")]
    gens = {"rocks": lambda s, n: rocks_board(s, n_rocks=n or 45),
            "logs": lambda s, n: logs_board(s, n_logs=n or 5),
            "steps": lambda s, n: steps_board(s, n_steps=n)}
    if not any(i.split(":")[0] in gens for i in items):
        return load_terrain(spec, terrain_dir)
    boards = []
    for item in items:
        kind, *args = item.split(":")
        if kind in gens:
            seed = int(args[0]) if args else 0
            n = int(args[1]) if len(args) > 1 else None
            boards.append(gens[kind](seed, n))
            if kind == "steps":
                # As benchmarks/bench_walk.py lays it: the same steps down again after it.
                boards.append(boards[-1].rotated90(2))
        else:
            boards.append(load_terrain(item, terrain_dir))
    hm = compose(boards)
    hm.meta["spec"] = str(spec)
    return hm


# ------------------------------------------------------------------ records

@dataclass
class StepRecord:
    index: int
    leg: int
    t_plan: float                 # sim time the step was planned
    t_lift: float                 # sim time the swing starts
    t_down: float                 # sim time the swing trajectory reaches the foothold
    start: np.ndarray
    target: np.ndarray            # planned foothold (foot centre)
    terrain: dict                 # foothold_terms at the foothold
    body_target_rp: np.ndarray    # roll, pitch of the step's body target
    feet0: np.ndarray             # true foot positions when planned (4, 3)
    t_end: float | None = None
    t_contact: float | None = None          # first foot contact after lift-off
    landed: np.ndarray | None = None        # foot at first contact
    settled: np.ndarray | None = None       # foot at the end of the step
    lifted: bool = False
    min_margin: float = np.inf              # measured CoM in the real support triangle, swing
    max_tilt_err: float = 0.0               # |body roll/pitch - target|, whole step
    ik_failures: int = 0
    aborted: bool = False
    knee_load: float = 0.0                  # max |knee torque| / peak over the step
    knee_sat_s: float = 0.0                 # time any knee spent saturated
    other_contacts: dict = field(default_factory=dict)   # geom name -> ticks in contact
    stance_slip: dict = field(default_factory=dict)      # leg -> xy slip while down
    min_height: float = np.inf              # body over the terrain
    ik_legs: set = field(default_factory=set)            # legs whose IK failed
    first: dict = field(default_factory=dict)            # cause key -> sim time first seen

    # -- derived
    @property
    def land_err(self):
        if self.landed is None:
            return None
        return self.landed - self.target

    @property
    def touchdown_dt(self):
        return None if self.t_contact is None else self.t_contact - self.t_down

    def max_slip(self):
        if not self.stance_slip:
            return 0.0, -1
        leg = max(self.stance_slip, key=self.stance_slip.get)
        return self.stance_slip[leg], leg


@dataclass
class FallReport:
    spec: str
    fell: bool
    reason: str
    distance: float
    sim_time: float
    steps: list                   # StepRecord, all of them
    t_fall: float | None
    final_rpy: np.ndarray
    final_height: float
    verdict: str = ""
    cause: str = ""               # short key of the verdict (for tables)


# ------------------------------------------------------------------ the watcher

class _Contacts:
    """MuJoCo geom classes of the simulator world: feet, lower legs, other robot geoms."""

    def __init__(self, world):
        import mujoco
        m = world.model
        self.world = world
        self.names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, i) or f"geom{i}" for i in range(m.ngeom)]
        self.foot = np.full(m.ngeom, -1)
        self.robot = np.zeros(m.ngeom, bool)
        self.ground = np.zeros(m.ngeom, bool)
        for i, n in enumerate(self.names):
            if n == "terrain" or "_patch" in n:
                self.ground[i] = True
        for leg, n in enumerate(LEGS):
            self.foot[self.names.index(f"{n}_foot_col")] = leg
        for i in range(m.ngeom):
            if not self.ground[i] and m.geom_bodyid[i] != 0:
                self.robot[i] = True

    def read(self):
        """(feet in contact (4,) bool, names of the other robot geoms touching the ground)."""
        d = self.world.data
        feet = np.zeros(4, bool)
        other = set()
        if d.ncon:
            g = np.asarray(d.contact.geom[:d.ncon])
            for a, b in g:
                r = a if self.robot[a] else b if self.robot[b] else -1
                if r < 0:
                    continue
                if self.foot[r] >= 0:
                    feet[self.foot[r]] = True
                else:
                    other.add(self.names[r])
        return feet, other


def _generic_step(steps, o, now, feet, g, tm, model):
    """Steps from a gait's outputs alone: a step begins when a leg starts to swing; its
    foothold is the swing's last target (less the touchdown depth); it ends when the next begins."""
    from common.footholds import foothold_terms
    cur = steps[-1] if steps else None
    if o.phase == "swing" and o.swing_leg >= 0 and (cur is None or cur.leg != o.swing_leg or cur.terrain):
        if cur is not None:
            cur.t_end = now
        rp = np.asarray(quat_to_rpy(o.body.quat))[:2]
        cur = StepRecord(len(steps), int(o.swing_leg), now, now - 0.01, now, feet[o.swing_leg].copy(),
                         np.asarray(o.feet[o.swing_leg], float).copy(), {}, rp, feet.copy())
        steps.append(cur)
    if cur is None:
        return None
    if o.phase == "swing" and o.swing_leg == cur.leg:
        cur.target = np.asarray(o.feet[cur.leg], float) + [0.0, 0.0, getattr(g.cfg, "touchdown_depth", 0.0)]
        cur.t_down = now
        cur.body_target_rp = np.asarray(quat_to_rpy(o.body.quat))[:2]
    elif not cur.terrain:
        try:
            kr = g.knee_rel(cur.leg)
        except Exception:
            kr = None
        cur.terrain = {k: float(v[0]) for k, v in foothold_terms(tm, cur.target[None, :2], cur.target[:2], kr,
                                                                  model.foot_radius).items()}
    return cur


def _margin(p, pts):
    from executor.gait import stability_margin
    return float(stability_margin(p, pts))


def watch(spec, terrain_dir=None, vx=0.06, latency=None, seconds=90.0, start_y=None,
          gait=None, stand=3.0, stop_margin=0.15, harness=None) -> FallReport:
    """Walk `spec` at vx for `seconds` (after `stand` s standing) and record every step."""
    from common.footholds import foothold_terms
    from executor.core import ExecutorConfig
    from executor.gait import GaitConfig
    from tools.harness import TICK, Harness, fall_reason

    if harness is None:
        terrain = resolve_terrain(spec, terrain_dir)
        cfg = ExecutorConfig(gait=GaitConfig(**(gait or {})))
        harness = Harness(terrain, start=(0.25, start_y, 0.0), terrain_dir=terrain_dir,
                          executor=cfg, latency=latency)
    h = harness
    g = h.core.gait
    world = h.sim.world
    con = _Contacts(world)
    tm = h.terrain
    model = h.core.model
    knees = np.array([3 * i + 2 for i in range(4)])
    steps: list[StepRecord] = []

    # The crawl reports each step as it starts (CrawlGait.step_observers: planned in the tick
    # or between ticks); a gait with its own update (executor/flow.py) is followed from its
    # outputs instead (_generic_step).
    from executor.gait import CrawlGait
    generic = type(g).update is not CrawlGait.update

    def plan_step(st, t):
        off = h.sim.time - t
        cfgg = g.cfg
        t_lift = st["t0"] + st["t_shift"] * (1.0 - cfgg.lift_overlap)
        tgt = np.asarray(st["target"], float).copy()
        kr = g.knee_rel(st["leg"])
        terms = {k: float(v[0]) for k, v in foothold_terms(tm, tgt[None, :2], tgt[:2], kr, model.foot_radius).items()}
        s = world.state()
        steps.append(StepRecord(len(steps), st["leg"], h.sim.time, off + t_lift, off + t_lift + cfgg.swing_time,
                                np.asarray(st["start"], float).copy(), tgt, terms,
                                np.asarray(quat_to_rpy(st["body_to"].quat))[:2], s.foot_pos.copy()))
    g.step_observers.append(plan_step)

    ik_legs: dict = {}
    jt = g.joint_targets

    def joint_targets(out, body_cmd=None):
        n0 = g.ik_failures
        q = jt(out, body_cmd)
        if g.ik_failures > n0:
            b = body_cmd or out.body
            ik_legs["legs"] = {i for i in range(4) if not g.reachable(i, b, out.feet[i])}
        return q
    g.joint_targets = joint_targets

    last_out = {}
    upd = g.update

    def update(t):
        o = upd(t)
        last_out["o"] = o
        return o
    g.update = update

    fell, reason = False, ""
    t_fall = None
    start = world.body_pose().pos.copy()
    xmax = tm.extent[1]
    down_at: dict = {}          # leg -> foot xy when it came down (for slip)
    prev_feet = np.ones(4, bool)
    for k in range(int(round((stand + seconds) / TICK))):
        t = h.sim.time
        ik0 = g.ik_failures
        ab0 = g.aborts
        out = h.tick((vx, 0.0, 0.0) if t >= stand else (0.0, 0.0, 0.0))
        s = world.state()
        feet, other = con.read()
        rpy = quat_to_rpy(s.quat)
        hb = float(s.pos[2] - tm.height(s.pos[0], s.pos[1]))
        o = last_out.get("o")
        cur = steps[-1] if steps else None
        if generic and o is not None:
            cur = _generic_step(steps, o, h.sim.time, world.state().foot_pos, g, tm, model)
        if cur is not None and cur.t_end is None:
            if len(steps) > 1 and steps[-2].t_end is None:
                steps[-2].t_end = cur.t_plan
            cur.ik_failures += g.ik_failures - ik0
            cur.aborted |= g.aborts > ab0
            leg = cur.leg
            now = h.sim.time
            first = cur.first.setdefault
            if g.ik_failures > ik0:
                first("ik", now)
                cur.ik_legs |= ik_legs.get("legs", set())
            if g.aborts > ab0:
                first("abort", now)
            if not feet[leg] and now >= cur.t_lift - TICK:
                cur.lifted = True
            if cur.lifted and feet[leg] and cur.t_contact is None:
                cur.t_contact = now
                cur.landed = s.foot_pos[leg].copy()
                e = cur.landed - cur.target
                if e[2] > LAND_Z_TOL or now - cur.t_down < -EARLY_S:
                    first("early_touchdown", now)
                elif e[2] < -LAND_Z_TOL or now - cur.t_down > LATE_S:
                    first("late_touchdown", now)
                if np.hypot(*e[:2]) > LAND_XY_TOL:
                    first("missed_foothold", now)
            if cur.lifted and cur.t_contact is None and now > cur.t_down + LATE_S:
                first("late_touchdown", now)
            if cur.t_contact is not None and cur.landed is not None and feet[leg] and \
                    np.hypot(*(s.foot_pos[leg, :2] - cur.landed[:2])) > SLIP_TOL:
                first("swing_foot_slip", now)
            stance = [i for i in range(4) if i != leg]
            if o is not None and o.phase == "swing":
                cur.min_margin = min(cur.min_margin, _margin(s.pos[:2], s.foot_pos[stance, :2]))
                if cur.min_margin < 0:
                    first("com_outside", now)
            tilt = float(np.abs(np.asarray(rpy[:2]) - cur.body_target_rp).max())
            cur.max_tilt_err = max(cur.max_tilt_err, tilt)
            if tilt > ONSET_TILT or hb < ONSET_HEIGHT:
                first("onset", now)
            load = np.abs(s.tau[knees]) / model.effort[knees]
            cur.knee_load = max(cur.knee_load, float(load.max()))
            if load.max() >= KNEE_SAT:
                cur.knee_sat_s += TICK
                if cur.knee_sat_s >= 0.05:
                    first("knee_saturated", now)
            for n in other:
                swinging = o is not None and o.phase == "swing" and n.startswith(LEGS[leg] + "_")
                n = f"{n} ({'swing' if swinging else 'stance'})"
                cur.other_contacts[n] = cur.other_contacts.get(n, 0) + 1
                first("shin_contact" if "lower_leg" in n else "body_contact", now)
            cur.min_height = min(cur.min_height, hb)
            for i in stance:
                if feet[i] and i in down_at:
                    slip = float(np.hypot(*(s.foot_pos[i, :2] - down_at[i])))
                    cur.stance_slip[i] = max(cur.stance_slip.get(i, 0.0), slip)
                    if slip > SLIP_TOL:
                        first("stance_slip", now)
            if not generic and (o is not None and o.phase in ("idle",) or g.step is None):
                cur.t_end = now
                cur.settled = s.foot_pos[leg].copy()
        # slip reference: where each foot came down
        for i in range(4):
            if feet[i] and not prev_feet[i]:
                down_at[i] = s.foot_pos[i, :2].copy()
            elif not feet[i]:
                down_at.pop(i, None)
            elif i not in down_at:
                down_at[i] = s.foot_pos[i, :2].copy()
        prev_feet = feet
        why = fall_reason(out, rpy[0], rpy[1], hb, s.pos[0])
        if why:
            fell, t_fall, reason = True, h.sim.time, why
            break
        if xmax - s.pos[0] < stop_margin:
            reason = "reached the end of the terrain"
            break
    s = world.state()
    rep = FallReport(str(spec if isinstance(spec, str) else tm.name), fell, reason,
                     float(s.pos[0] - start[0]), h.sim.time, steps, t_fall,
                     np.asarray(quat_to_rpy(s.quat)), float(s.pos[2] - tm.height(s.pos[0], s.pos[1])))
    if fell:
        rep.cause, rep.verdict = verdict(rep)
    return rep


# ------------------------------------------------------------------ the verdict

def step_findings(st: StepRecord) -> list[tuple[str, str]]:
    """(cause key, text) of everything odd about one step."""
    f = []
    leg = SHORT[LEGS[st.leg]]
    for n, ticks in sorted(st.other_contacts.items(), key=lambda kv: -kv[1]):
        f.append(("shin_contact" if "lower_leg" in n else "body_contact",
                  f"{n} touched the terrain ({ticks * 10} ms)"))
    e = st.land_err
    if e is not None:
        if e[2] > LAND_Z_TOL or (st.touchdown_dt is not None and st.touchdown_dt < -EARLY_S):
            f.append(("early_touchdown", f"{leg} touched down {-(st.touchdown_dt or 0) * 1e3:.0f} ms early, "
                                         f"{e[2] * 100:+.1f} cm above the foothold"))
        elif e[2] < -LAND_Z_TOL or (st.touchdown_dt is not None and st.touchdown_dt > LATE_S):
            f.append(("late_touchdown", f"{leg} touched down {(st.touchdown_dt or 0) * 1e3:.0f} ms late, "
                                        f"{e[2] * 100:+.1f} cm below the foothold"))
        if np.hypot(*e[:2]) > LAND_XY_TOL:
            f.append(("missed_foothold", f"{leg} landed {np.hypot(*e[:2]) * 100:.1f} cm off the foothold"))
    elif st.lifted and st.t_end is not None:
        f.append(("no_touchdown", f"{leg} never touched down"))
    if st.settled is not None and st.landed is not None:
        d = float(np.hypot(*(st.settled[:2] - st.landed[:2])))
        if d > SLIP_TOL:
            f.append(("swing_foot_slip", f"{leg} slid {d * 100:.1f} cm after touching down"))
    slip, sl = st.max_slip()
    if slip > SLIP_TOL:
        f.append(("stance_slip", f"stance foot {SHORT[LEGS[sl]]} slipped {slip * 100:.1f} cm"))
    if st.min_margin < 0.0:
        f.append(("com_outside", f"CoM {-st.min_margin * 100:.1f} cm outside the support triangle"))
    if st.ik_failures:
        f.append(("ik", f"{st.ik_failures} IK failures"))
    if st.aborted:
        f.append(("abort", "swing aborted"))
    if st.knee_sat_s >= 0.05:
        f.append(("knee_saturated", f"knee torque saturated {st.knee_sat_s * 1e3:.0f} ms"))
    return f


ORDER = ["shin_contact", "body_contact", "early_touchdown", "late_touchdown", "missed_foothold",
         "no_touchdown", "swing_foot_slip", "stance_slip", "ik", "com_outside", "knee_saturated", "abort"]


def onset(rep: FallReport):
    """(step index, sim time) where the fall began: the first time in the run's last steps
    that the body tilted ONSET_TILT from its target or sank to ONSET_HEIGHT, from which it
    did not recover (the last such excursion that started at or after a calm step)."""
    t_on, k_on = rep.t_fall, len(rep.steps) - 1
    for k in range(len(rep.steps) - 1, -1, -1):
        st = rep.steps[k]
        if "onset" in st.first:
            t_on, k_on = st.first["onset"], k
        elif k < len(rep.steps) - 1:
            break
    return k_on, t_on


SERIOUS = {"shin_contact", "body_contact", "early_touchdown", "late_touchdown", "missed_foothold",
           "out_of_reach", "swing_foot_slip", "stance_slip", "ik"}
BIG_SLIP = 0.02          # a stance slip counts as a cause from this far


def events(rep: FallReport, t_from: float, t_to: float, steps=None) -> list:
    """(time, key, text, step) of each step's first events between t_from and t_to, in
    time order; a swing leg out of reach (IK failures of that leg) that also touched down
    late or never is one event, out_of_reach."""
    out = []
    for st in (rep.steps if steps is None else steps):
        found = dict(step_findings(st))
        first = dict(st.first)
        if st.leg in st.ik_legs and "late_touchdown" in first:
            dz = st.target[2] - st.start[2]
            first["out_of_reach"] = min(first.pop("late_touchdown"), first.get("ik", np.inf))
            found["out_of_reach"] = (f"{SHORT[LEGS[st.leg]]} could not reach its foothold "
                                     f"({dz * 100:+.1f} cm from where it lifted; IK failed, touched down late)")
        for key, t in first.items():
            if key in ORDER + ["out_of_reach"] and t_from <= t <= t_to and key in found:
                out.append((t, key, found[key], st))
    return sorted(out, key=lambda e: e[0])


def verdict(rep: FallReport, before: float = 1.5) -> tuple[str, str]:
    """The most likely cause of the fall: the earliest serious event (a lower leg on the
    terrain, a touchdown early, late or off the foothold, a leg out of reach, a slip of
    2 cm or more) within `before` s before the fall's onset (onset()); failing that the
    centre of mass outside its support or the knees at their torque limit."""
    k_on, t_on = onset(rep)
    sinking = rep.final_height < 0.065 and abs(rep.final_rpy[0]) < 0.5 and abs(rep.final_rpy[1]) < 0.5
    ev = events(rep, t_on - before, t_on + 0.02, rep.steps[max(0, k_on - 3):k_on + 1])
    extra = "; the body sank" if sinking else ""

    def serious(e):
        if e[1] not in SERIOUS:
            return False
        return e[1] != "stance_slip" or e[3].max_slip()[0] >= BIG_SLIP
    pick = next((e for e in ev if serious(e)), None)
    if pick is None:
        pick = next((e for e in ev if e[1] == "com_outside"), None) or \
            next((e for e in ev if e[1] == "knee_saturated"), None)
    if pick is None:
        if sinking:
            return "body_sank", f"body sank to {rep.final_height * 100:.1f} cm without a foot or contact event"
        return "tipped", f"tipped at {t_on:.2f} s without a foothold, contact or slip event before it"
    t, key, text, st = pick
    if key == "knee_saturated" and sinking:
        key = "body_sank"
    chain = " -> ".join(f"{k}@{tt:.2f}" for tt, k, _, _ in ev)
    return key, f"{text} (step {st.index}, {SHORT[LEGS[st.leg]]} swing, {t:.2f} s; onset {t_on:.2f} s){extra} [{chain}]"


# ------------------------------------------------------------------ text

def story(rep: FallReport, last: int = 4) -> str:
    lines = [f"{rep.spec}: {'FELL' if rep.fell else 'no fall'} after {rep.distance:.2f} m, "
             f"{len(rep.steps)} steps, {rep.sim_time:.1f} s: {rep.reason}"]
    if not rep.fell:
        return "\n".join(lines)
    for st in rep.steps[-last:]:
        leg = SHORT[LEGS[st.leg]]
        tr = st.terrain or dict(slope=np.nan, rough=np.nan, edge=np.nan, shin=np.nan)
        lines.append(f"  step {st.index} {leg}  t {st.t_plan:.2f}-{(st.t_end or rep.t_fall or 0):.2f} s  "
                     f"foothold ({st.target[0]:.3f}, {st.target[1]:.3f}, {st.target[2]:.3f})")
        lines.append(f"    terrain: slope {tr['slope']:.2f}, rough {tr['rough'] * 100:.1f} cm, "
                     f"edge {tr['edge'] * 100:.1f} cm, shin {tr['shin'] * 100:.1f} cm")
        if st.landed is not None:
            e = st.land_err
            lines.append(f"    landed ({st.landed[0]:.3f}, {st.landed[1]:.3f}, {st.landed[2]:.3f}): "
                         f"off {np.hypot(*e[:2]) * 100:.1f} cm, dz {e[2] * 100:+.1f} cm, "
                         f"contact {st.touchdown_dt * 1e3:+.0f} ms vs plan")
        else:
            lines.append(f"    no touchdown{' (still swinging)' if st.lifted else ''}")
        slip, sl = st.max_slip()
        lines.append(f"    CoM margin {st.min_margin * 100 if np.isfinite(st.min_margin) else float('nan'):.1f} cm, "
                     f"tilt err {st.max_tilt_err:.2f} rad, body {st.min_height * 100:.1f} cm over terrain, "
                     f"knee {st.knee_load:.2f} of peak ({st.knee_sat_s * 1e3:.0f} ms saturated), "
                     f"slip {slip * 100:.1f} cm ({SHORT[LEGS[sl]] if sl >= 0 else '-'}), "
                     f"IK fail {st.ik_failures}{' ' + ','.join(SHORT[LEGS[i]] for i in sorted(st.ik_legs)) if st.ik_legs else ''}, abort {'yes' if st.aborted else 'no'}")
        if st.first:
            lines.append("    events: " + ", ".join(f"{k} {t:.2f}" for k, t in sorted(st.first.items(), key=lambda kv: kv[1])))
        if st.other_contacts:
            lines.append("    touching the terrain: " + ", ".join(f"{n} {c * 10} ms" for n, c in st.other_contacts.items()))
    lines.append(f"  verdict [{rep.cause}]: {rep.verdict}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.falls", description=__doc__.splitlines()[0])
    ap.add_argument("spec")
    ap.add_argument("--terrain-dir")
    ap.add_argument("--vx", type=float, default=0.06)
    ap.add_argument("--latency", action="store_true", help="the real stack's delays (tools.harness.STACK_LATENCY)")
    ap.add_argument("--seconds", type=float, default=90.0)
    ap.add_argument("--start-y", type=float)
    ap.add_argument("--last", type=int, default=4, help="steps of the story")
    args = ap.parse_args(argv)
    import logging
    logging.getLogger("sim_bridge").setLevel(logging.WARNING)
    from tools.harness import STACK_LATENCY
    rep = watch(args.spec, args.terrain_dir, args.vx, STACK_LATENCY if args.latency else None,
                args.seconds, args.start_y)
    print(story(rep, args.last))
    return 1 if rep.fell else 0


if __name__ == "__main__":
    raise SystemExit(main())
