"""The flowing crawl: the body never stops, and a leg swings while the body moves.

The crawl (executor/gait.py) moves the body into the next support triangle, stops it, and
only then lifts a leg. Here the legs keep the crawl's order and footholds, but the body
follows a centre-of-mass trajectory planned over the next steps so that the zero-moment
point (ZMP) stays inside each support polygon by a margin, through the four-foot phases
and the swings alike:

  reference   for each planned step one ZMP place inside its support triangle (the crawl's
              body placement: within reach of all four feet, lightest on the knees); during
              the four-foot phase before the swing the reference moves from the previous
              place to this one, during the swing it stays there;
  body        the cart-table model at the body's height tracks that reference with a
              preview controller (Kajita et al. 2003): the COM starts moving before the
              reference does, so it flows through the triangles instead of stopping in each;
  timing      the step time follows the commanded speed (a longer stride before a shorter
              step), and grows with the roughness of the ground under the step: the gait is
              slower where the terrain is hard.

Planning off the tick: the steps (footholds, ZMP places, timing) are planned ahead, up to
`lookahead` seconds beyond the preview horizon, by `plan_ahead()`; the tick (`update`) only
advances the preview controller and samples the plan. The executor process runs
`plan_ahead` in a worker thread; the in-process harness calls it between ticks. Without
either, `update` plans itself when nothing is planned (`background = False`, the default).

At each lift-off the stance footholds are taken from the measured feet; a stance foot that
slipped further than `slip_tol` makes the steps after this one be planned again from the
measured stance, and a swing cut short (the measured centre of mass near the triangle's
edge) does the same.
"""

from __future__ import annotations

import threading
from collections import deque
from functools import lru_cache

import numpy as np

from common.footholds import terrain_height
from common.frames import Pose, quat_from_rpy, quat_to_rpy

from .gait import (ABORT_DOWN, CRAWL_SEQUENCE, CrawlGait, GaitConfig, GaitOutput, _min_jerk, ccw, inset_polygon,
                   project_to_polygon, stability_margin, wrap_angle)

G = 9.81
DT = 0.01                       # the preview controller's step: the executor's tick


@lru_cache(maxsize=8)
def preview_gains(height: float, horizon: float, r: float, dt: float = DT):
    """Cart-table preview controller gains: state (position, velocity, acceleration) of the
    COM along one axis, input its jerk, output the ZMP p = c - h / g * c''. Minimises the
    sum of (p - p_ref)^2 + r * jerk^2; the plant's integrators track a constant reference
    without an integral term. Returns A, B, C, K (1, 3), f (N,): jerk = -K x + f . p_ref[1..N]."""
    from scipy.linalg import solve_discrete_are
    A = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    B = np.array([[dt ** 3 / 6], [dt * dt / 2], [dt]])
    C = np.array([[1.0, 0.0, -height / G]])
    Q = C.T @ C
    P = solve_discrete_are(A, B, Q, np.array([[r]]))
    S = (r + B.T @ P @ B).item()
    K = (B.T @ P @ A) / S
    Ac = A - B @ K
    n = max(1, int(round(horizon / dt)))
    f = np.empty(n)
    v = C.T.copy()
    for j in range(n):
        f[j] = (B.T @ v).item() / S
        v = Ac.T @ v
    return A, B, C, K, f


_g = np.linspace(-0.06, 0.06, 7)
_ROUGH_GRID = tuple(a.ravel() for a in np.meshgrid(_g, _g))
_M = np.column_stack([np.ones(_g.size ** 2), *_ROUGH_GRID])
_ROUGH_FIT = _M @ np.linalg.pinv(_M)          # projection onto planes over that grid


_REF_FIELDS = ("t0", "t_ds", "t_ds_planned", "t_end", "zmp_from", "zmp_in", "zmp")


def _ref_key(plans, rest_zmp) -> tuple:
    """Everything the ZMP reference timeline is made of (FlowGait.zmp_ref)."""
    return (tuple((p["t0"], p["t_ds"], p["t_ds_planned"], p["t_end"], *p["zmp_from"], *p["zmp_in"], *p["zmp"])
                  for p in plans), tuple(rest_zmp))


def _gate_key(tri, zin, zmp) -> tuple:
    """What the lift gate's places depend on, exactly (the margin aside, a constant)."""
    return (np.asarray(tri, float).tobytes(), np.asarray(zin, float).tobytes(), np.asarray(zmp, float).tobytes())


class FlowGait(CrawlGait):
    def __init__(self, config: GaitConfig = GaitConfig(), terrain=None, model=None):
        super().__init__(config, terrain, model)
        self._gains = preview_gains(float(config.body_height), float(config.preview_horizon),
                                    float(config.preview_r))
        self.background = False          # True: somebody else calls plan_ahead between ticks
        self.prepare_ahead = True        # background: also compute the tick's lift gate and ZMP reference
        self._lock = threading.Lock()
        self.plans: deque = deque()
        self._gen = 0                    # bumped whenever the plans ahead are dropped
        self.preview = np.zeros((3, 2))       # preview state: COM position, velocity, acceleration
        self.preview_t = 0.0
        self.replans = 0                 # plans dropped because the stance was not as predicted
        self._t_in, self.gait_time = None, 0.0
        self._pred = None                # the state after the last planned step (None: not started)
        self._ref_cache = None           # (plans' key, t at index 0, ZMP reference timeline)
        self._ref_ahead = {}             # key -> (t at index 0, timeline): sampled by plan_ahead
        self._stalled = 0.0
        self.stalls = 0                  # times the plan waited lag_timeout for the body

    def __getstate__(self):             # copies (the harness's snapshots) get their own lock
        state = dict(self.__dict__)
        del state["_lock"]
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._lock = threading.Lock()

    # -------------------------------------------------------- inputs

    def start(self, feet_world, body: Pose, t: float):
        super().start(feet_world, body, t)
        self._t_in, self.gait_time = t, t
        com = self._com_of(body)
        with self._lock:
            self._gen += 1
            self.plans.clear()
            self.preview = np.zeros((3, 2))
            self.preview[0] = com
            self.preview_t = t
            rpy = quat_to_rpy(self.body.quat)
            self.rest = dict(zmp=com, z=float(self.body.pos[2]), pitch=float(rpy[1]), yaw=float(rpy[2]))
            self._pred = self._state_now(t)
        self._planned_v = self.velocity.copy()

    def _com_of(self, body: Pose) -> np.ndarray:
        return np.asarray(body.pos[:2], float) + body.R[:2, :2] @ np.asarray(self.cfg.com_offset, float)

    def _state_now(self, t: float) -> dict:
        """What the next step is planned from when nothing is planned: the stance as it is."""
        return dict(feet=self.footholds.copy(), ref=self.ref.copy(), seq=self._seq_pos, moving=self._moving_steps,
                    t_end=t, queued=0, **self.rest)

    @property
    def planned(self) -> int:
        return len(self.plans)

    @property
    def idle(self) -> bool:
        if self.plans:
            return False
        # Nothing planned: idle once the body has come to rest over its last place.
        return bool(np.all(np.abs(self.preview[1]) < 2e-3) and np.hypot(*(self.preview[0] - self.rest["zmp"])) < 3e-3)

    # -------------------------------------------------------- planning ahead

    def plan_ahead(self, now: float | None = None, max_steps: int = 8) -> int:
        """Plan steps until the plan reaches `lookahead` beyond the preview horizon (or nothing
        wants to move). Safe to call from another thread than `update`. Returns how many
        steps it added. Called between ticks (background), it also does ahead what the
        next tick would compute itself (the lift gate, the ZMP reference timeline)."""
        if not self.background:
            return self._plan_steps(now, max_steps)
        if not self.prepare_ahead:
            return self._plan_steps(now, max_steps)
        self._prepare_gate()
        added = self._plan_steps(now, max_steps)
        self._prepare_ref()
        return added

    def _plan_steps(self, now: float | None, max_steps: int) -> int:
        added = 0
        while added < max_steps:
            with self._lock:
                if self._pred is None:
                    return added
                now_t = self.preview_t if now is None else now
                pred, gen = dict(self._pred), self._gen
                horizon = now_t + self.cfg.preview_horizon + self.cfg.lookahead
                if pred["t_end"] >= horizon or not self._wants_more(pred):
                    return added
                first = not self.plans
            self.yield_point()
            plan, nxt = self.plan_next(pred, now_t, first)
            with self._lock:
                if gen != self._gen:                  # dropped meanwhile: start again
                    continue
                late = self._pred["t_end"] - plan["t0"]  # the step before it waited meanwhile
                if late > 0:
                    plan["t0"] += late
                    plan["t_end"] += late
                    nxt["t_end"] += late
                self.plans.append(plan)
                self._pred = nxt
                added += 1
        return added

    def _wants_more(self, pred) -> bool:
        return len(self.queue) > pred["queued"] or bool(np.any(np.abs(self.velocity) > 1e-4))

    def wants_to_move(self) -> bool:
        return bool(self.queue) or bool(np.any(np.abs(self.velocity) > 1e-4))

    def _roughness(self, xy) -> float:
        """Height spread (m) of the ground in a 12 cm square around xy about its best plane
        (a slope is not rough)."""
        X, Y = _ROUGH_GRID
        h = terrain_height(self.terrain, xy[0] + X, xy[1] + Y)
        res = h - _ROUGH_FIT @ h
        return float(np.percentile(res, 90) - np.percentile(res, 10))

    def plan_next(self, pred: dict, now: float, first: bool):
        """One step planned from the predicted state `pred`: the plan and the state after it."""
        cfg = self.cfg
        feet = pred["feet"]
        queued = pred["queued"]
        if len(self.queue) > queued:
            leg, target = self.queue[queued]
            target = np.asarray(target, float)
            queued += 1
            ref = pred["ref"]
            v = 0.0
        else:
            seq = CRAWL_SEQUENCE if self.velocity[0] >= 0 else CRAWL_SEQUENCE[::-1]
            leg = seq[pred["seq"] % 4]
            v = float(np.hypot(self.velocity[0], self.velocity[1]) + 0.1 * abs(self.velocity[2]))
            target = None
        # Step time: the commanded speed at the longest stride, no faster than the ground allows.
        rough = self._roughness(feet[leg, :2] if target is None else 0.5 * (feet[leg, :2] + target[:2]))
        t_min = cfg.step_min + cfg.rough_slowdown * rough
        stride = cfg.max_stride / (1.0 + rough / cfg.rough_stride)      # shorter strides on rough ground
        # How careful this step is, 0 on flat ground to 1 where the height spread reaches
        # rough_full: the body no longer moves on while the leg swings, and the leg lifts only
        # once the centre of mass is nearly as deep in the triangle as planned.
        care = float(np.clip(rough / cfg.rough_full, 0.0, 1.0))
        t_step = float(np.clip(stride / (4.0 * v) if v > 1e-6 else cfg.step_max, t_min, cfg.step_max))
        self.yield_point()
        restride = None
        if target is None:
            target, ref = self._stride_target(leg, feet, pred["ref"], pred["moving"], t_step, stride)
            self.yield_point()
            restride = (lambda kr: self._stride_target(leg, feet, pred["ref"], pred["moving"], t_step, stride,
                                                       knee_rel=kr)[0])
        start = feet[leg].copy()
        stance = [i for i in range(4) if i != leg]
        here = Pose(np.array([pred["zmp"][0], pred["zmp"][1], pred["z"]]), quat_from_rpy(0.0, pred["pitch"], pred["yaw"]))

        def place(target):
            after = feet.copy()
            after[leg] = target
            z_clear = self._clearance_height(start, target)
            self.yield_point()
            apex = [(start[0], start[1], z_clear), (target[0], target[1], z_clear)]
            return z_clear, self._body_target(stance, after, apex, footholds=feet, body_now=here, ref_yaw=ref[2])
        z_clear, body_to = place(target)
        if cfg.leg_check:
            target, z_clear, body_to = self.check_leg(leg, start, target, z_clear, body_to, place, restride)
        after = feet.copy()
        after[leg] = target
        zmp = self._com_of(body_to)
        t_sw = float(np.clip(cfg.swing_frac * t_step, cfg.swing_min, cfg.swing_time))
        # During the swing the reference moves on along the heading, within the triangle, by
        # four times the body's mean speed over the swing (at most swing_travel, less on rough
        # ground): the body keeps going while the leg is in the air, and makes up there for
        # the four-foot phases in which it mostly moves sideways.
        region = inset_polygon(ccw(feet[stance, :2]), cfg.margin)
        zin, zout = zmp.copy(), zmp.copy()
        if region is not None:
            travel = 0.5 * t_sw * np.hypot(*(after[:, :2].mean(axis=0) - feet[:, :2].mean(axis=0))) / t_step * 4.0
            u = np.array([np.cos(ref[2]), np.sin(ref[2])]) * min(travel, 0.5 * cfg.swing_travel * (1.0 - care))
            zin, zout = project_to_polygon(zmp - u, region), project_to_polygon(zmp + u, region)
        t_ds = max(t_step - t_sw, cfg.ds_min)
        # The reference's move in the four-foot phase, at most ref_speed.
        t_ds = max(t_ds, float(np.hypot(*(zin - pred["zmp"]))) / cfg.ref_speed)
        t0 = max(pred["t_end"], now)
        if first:
            t_ds = max(t_ds, cfg.first_shift)
        rpy = quat_to_rpy(body_to.quat)
        lift = cfg.lift_margin + care * (cfg.margin - cfg.lift_slack - cfg.lift_margin)
        lift_measured = cfg.lift_margin_measured + care * (cfg.margin - 2 * cfg.lift_slack - cfg.lift_margin_measured)
        plan = dict(leg=leg, t0=t0, t_ds=t_ds, t_ds_planned=t_ds, t_sw=t_sw, care=care, lift_margin=lift,
                    lift_margin_measured=lift_measured, t_end=t0 + t_ds + t_sw, start=start, target=target,
                    z_clear=z_clear, stance=stance, body_to=body_to, zmp=zout, zmp_in=zin,
                    zmp_from=np.asarray(pred["zmp"]),
                    z=float(body_to.pos[2]), pitch=float(rpy[1]), yaw=float(rpy[2]),
                    z_from=pred["z"], pitch_from=pred["pitch"], yaw_from=pred["yaw"],
                    queued=queued > pred["queued"], lifted=False, state_before=pred, ref_after=ref)
        nxt = dict(feet=after, ref=ref, seq=pred["seq"] + (0 if plan["queued"] else 1),
                   moving=pred["moving"] + 1, t_end=plan["t_end"], queued=queued, zmp=zout, z=plan["z"],
                   pitch=plan["pitch"], yaw=plan["yaw"])
        return plan, nxt

    def _drop_after(self, k: int):
        """Forget the plans after the k-th (0: the step under way, -1: all) and plan again
        from the stance as it is then. Lock held."""
        while len(self.plans) > k + 1:
            self.plans.pop()
        self._gen += 1
        if not self.plans:
            self._pred = self._state_now(self.preview_t)
            return
        p = self.plans[-1]
        before = p["state_before"]
        after = self.footholds.copy()
        after[p["leg"]] = p["target"]
        self._pred = dict(feet=after, ref=p["ref_after"].copy(), seq=before["seq"] + (0 if p["queued"] else 1),
                          moving=before["moving"] + 1, t_end=p["t_end"], queued=sum(q["queued"] for q in self.plans),
                          zmp=p["zmp"], z=p["z"], pitch=p["pitch"], yaw=p["yaw"])

    # -------------------------------------------------------- the tick

    def zmp_ref(self, times: np.ndarray, plans=None, rest_zmp=None) -> np.ndarray:
        """The ZMP reference at `times` (ascending) from the plans (lock held), or from
        `plans` and `rest_zmp` (copies of what they would be)."""
        plans = self.plans if plans is None else plans
        rest_zmp = self.rest["zmp"] if rest_zmp is None else rest_zmp
        out = np.empty((len(times), 2))
        out[:] = rest_zmp if not plans else plans[-1]["zmp"]
        # Each phase takes the times before its end not taken by an earlier one: with the
        # times in order, a slice [done, end) (what boolean masks gave, at a fraction of
        # their cost: the same elements, the same arithmetic).
        done = 0
        first = True
        for p in plans:
            if first:
                end = max(done, int(np.searchsorted(times, p["t0"])))
                out[done:end] = p["zmp_from"]
                done, first = end, False
            end = max(done, int(np.searchsorted(times, p["t0"] + p["t_ds"])))   # four feet: to the swing's entry
            s = np.clip((times[done:end] - p["t0"]) / p["t_ds_planned"], 0.0, 1.0)    # (a wait holds the end)
            s = s * s * (3.0 - 2.0 * s)
            out[done:end] = p["zmp_from"] + s[:, None] * (p["zmp_in"] - p["zmp_from"])
            done = end
            end = max(done, int(np.searchsorted(times, p["t_end"])))           # swing: on through the triangle
            s = np.clip((times[done:end] - p["t0"] - p["t_ds"]) / max(p["t_end"] - p["t0"] - p["t_ds"], 1e-6), 0.0, 1.0)
            out[done:end] = p["zmp_in"] + s[:, None] * (p["zmp"] - p["zmp_in"])
            done = end
        return out

    def _ref_window(self, n: int) -> np.ndarray:
        """The ZMP reference at the next n ticks, from a timeline sampled once for as long as
        the plans stay as they are (lock held). A new one is mostly sampled ahead already,
        by plan_ahead (_prepare_ref)."""
        key = _ref_key(self.plans, self.rest["zmp"])
        c = self._ref_cache
        k = 0 if c is None else int(round((self.preview_t - c[1]) / DT))
        if c is None or c[0] != key or k < 0 or k + n + 1 > len(c[2]):
            ahead = self._ref_ahead.get(key)
            if ahead is not None and ahead[0] == self.preview_t and len(ahead[1]) == 3 * n + 1:
                c = self._ref_cache = (key, self.preview_t, ahead[1])
            else:
                c = self._ref_cache = (key, self.preview_t, self.zmp_ref(self.preview_t + DT * np.arange(0, 3 * n + 1)))
            k = 0
        return c[2][k + 1:k + n + 1]

    def _prepare_ref(self):
        """Sample, outside the tick, the reference timelines the next tick would sample
        itself: for the plans as they are, when the tick's timeline no longer fits them (a
        step planned, a place moved, a wait), and for the plans less the step under way when
        that step may end in the next tick. Each is sampled at the times the tick would use
        (from the preview's time now), so it is the tick's own result; the tick takes it
        only when its key and time are still those."""
        n = len(self._gains[4])
        with self._lock:
            if self._pred is None:               # not started
                return
            t, c, ahead = self.preview_t, self._ref_cache, self._ref_ahead
            key = _ref_key(self.plans, self.rest["zmp"])
            k = 0 if c is None else round((t - c[1]) / DT)
            now = c is None or c[0] != key or k < 0 or k + n + 1 > len(c[2])
            # _finish: the step goes, its place becomes the rest.
            end = len(self.plans) >= 2 and self.plans[0]["t_end"] <= self.gait_time + 2 * DT
            end_key = _ref_key(list(self.plans)[1:], self.plans[0]["zmp"]) if end else None
            if all(kk is None or (ahead.get(kk) or (None,))[0] == t for kk in (key if now else None, end_key)):
                return                           # nothing to do, or done already for this t
            plans = [{f: (np.array(p[f], float) if f.startswith("zmp") else p[f]) for f in _REF_FIELDS}
                     for p in self.plans]
            rest = np.array(self.rest["zmp"], float)
        wanted = []
        if now:
            wanted.append((key, plans, rest))
        if end:
            wanted.append((end_key, plans[1:], plans[0]["zmp"]))
        times = t + DT * np.arange(0, 3 * n + 1)
        ready = {kk: (t, self.zmp_ref(times, ps, r)) for kk, ps, r in wanted}
        with self._lock:
            self._ref_ahead = ready

    def _advance_preview(self, t: float):
        A, B, C, K, f = self._gains
        n = int(round((t - self.preview_t) / DT))
        if n <= 0:
            return
        if n > 20:                        # a long gap (a hold): jump, do not integrate it all
            self.preview_t = t - 20 * DT
            n = 20
        for _ in range(n):
            ref = self._ref_window(len(f))
            # Relative to the COM: the truncated preview's gains do not sum to the feedback
            # gain exactly, and in absolute coordinates that would leave an offset that grows
            # with the distance from the origin.
            x = self.preview.copy()
            c = x[0].copy()
            x[0] = 0.0
            u = -(K @ x)[0] + f @ (ref - c)
            self.preview = A @ self.preview + B * u[None, :]
            self.preview_t += DT

    def update(self, t_in: float) -> GaitOutput:
        cfg = self.cfg
        t = self._clock(t_in)
        if self._velocity_changed():
            with self._lock:
                self._drop_after(0 if self.plans and self.plans[0]["t0"] <= t else -1)
            self._planned_v = self.velocity.copy()
        if not self.background and (not self.plans or self._pred["t_end"] < t + cfg.preview_horizon):
            self.plan_ahead(t)
        with self._lock:
            # Steps that ended: their foothold is the foot's.
            while self.plans and self.plans[0]["t_end"] <= t:
                self._finish(self.plans.popleft())
            self._advance_preview(t)
            st = self.plans[0] if self.plans and self.plans[0]["t0"] <= t else None
            feet = self.footholds.copy()
            stance = np.ones(4, bool)
            phase, leg = "idle", -1
            if st is not None:
                tau = t - st["t0"]
                leg = st["leg"]
                if tau >= st["t_ds"] and not st["lifted"] and not self.ready_to_lift(st):
                    self.delay(tau - st["t_ds"])       # four feet a little longer
                    tau = st["t_ds"] - 1e-9
                if tau < st["t_ds"]:
                    phase = "shift"
                else:
                    if not st["lifted"]:
                        self._lift_off(st)
                    phase = "swing"
                    feet[leg], stance[leg] = self._swing_foot(st, tau - st["t_ds"])
            body = self._body_at(t, st)
        self.body = body
        return GaitOutput(feet, body, stance, self.steps_done, phase, leg if phase == "swing" else -1)

    def _clock(self, t_in: float) -> float:
        """The gait's own time: it runs at the caller's pace while the measured body follows its
        target, slows as the body falls behind, and stops while it is lagging by `lag_stop`
        (a foot caught on a rock, a leg at the end of its reach): the plan waits for the
        robot instead of running away from it."""
        dt = max(0.0, t_in - self._t_in) if self._t_in is not None else 0.0
        self._t_in = t_in
        mb = getattr(self, "_measured_body", None)
        rate = 1.0
        if mb is not None and self.body is not None and self.plans:
            (mx, my), (bx, by) = mb.pos[:2].tolist(), self.body.pos[:2].tolist()
            lag = float(np.hypot(mx - bx, my - by))
            rate = (self.cfg.lag_stop - lag) / (self.cfg.lag_stop - self.cfg.lag_slow)
            rate = min(max(rate, 0.0), 1.0)        # np.clip's value, on a float
        self._stalled = self._stalled + dt if rate < 0.05 else 0.0
        if self._stalled > self.cfg.lag_timeout:
            # Stopped too long: the body cannot get where the plan wants it. Plan on from where
            # it is: the preview's centre of mass becomes the measured one.
            with self._lock:
                self.preview = np.zeros((3, 2))
                self.preview[0] = self._com_of(mb)
            self._stalled = 0.0
            self.stalls += 1
            rate = 1.0
        self.gait_time += rate * dt
        return self.gait_time

    def _velocity_changed(self) -> bool:
        (vx, vy, w), (px, py, pw) = self.velocity.tolist(), self._planned_v.tolist()
        return abs(vx - px) > 0.01 or abs(vy - py) > 0.01 or abs(w - pw) > 0.05

    def ready_to_lift(self, st) -> bool:
        """The swing may begin: the planned centre of mass, and the measured one, are inside
        the triangle of the three feet that stay down (a fast shift leaves the body short of
        its place, as the ZMP has to lead the COM to stop it). Waits at most `lift_wait`."""
        cfg = self.cfg
        waited = st["t_ds"] - st["t_ds_planned"]
        if waited >= cfg.lift_wait:
            return True
        tri = self.footholds[st["stance"], :2]
        if not st.get("checked"):
            # The feet are not quite where the plan had them: the places it planned for the
            # COM move into the real triangle (its centroid, if the margin leaves nothing).
            # plan_ahead has mostly done that already (_prepare_gate): taken when it was done
            # for this very triangle and these places.
            st["checked"] = True
            zin, zmp = st["zmp_in"], st["zmp"]
            ahead = st.get("gate")
            if ahead is not None and ahead[0] == _gate_key(tri, zin, zmp):
                st["zmp_in"], st["zmp"] = ahead[1]
            else:
                st["zmp_in"], st["zmp"] = self._gate_places(tri, zin, zmp)
        if stability_margin(self.preview[0], tri) < st["lift_margin"]:
            return False
        mb = getattr(self, "_measured_body", None)
        return mb is None or stability_margin(self._com_of(mb), tri) >= st["lift_margin_measured"]

    def _gate_places(self, tri, zin, zmp) -> tuple:
        """The ZMP places zin and zmp moved into the triangle tri inset by the margin."""
        region = inset_polygon(ccw(tri), self.cfg.margin)
        return tuple(tri.mean(axis=0) if region is None else project_to_polygon(z, region) for z in (zin, zmp))

    def _prepare_gate(self):
        """The lift gate's first look at the step under way (ready_to_lift), ahead of the
        tick that needs it: the inset triangle costs a tenth of a millisecond. The stance
        does not change between the step's start and that tick, so the tick mostly finds it
        done for its triangle and takes it; otherwise it computes it itself."""
        with self._lock:
            st = self.plans[0] if self.plans else None
            if st is None or st.get("checked") or "gate" in st:    # (done once: the tick checks it)
                return
            tri = self.footholds[st["stance"], :2]          # (copies: computed on outside the lock)
            zin, zmp = np.array(st["zmp_in"], float), np.array(st["zmp"], float)
        gate = (_gate_key(tri, zin, zmp), self._gate_places(tri, zin, zmp))
        with self._lock:
            st["gate"] = gate

    def delay(self, d: float):
        """The step under way waits d longer on four feet; everything after it moves on by d."""
        if d <= 0:
            return
        first = True
        for p in self.plans:
            if first:
                p["t_ds"] += d
                first = False
            else:
                p["t0"] += d
            p["t_end"] += d
        self._pred["t_end"] += d

    def _lift_off(self, st):
        """The swing begins: stance footholds from the measured feet; a slip re-plans."""
        st["lifted"] = True
        m = getattr(self, "_measured", None)
        if m is None:
            return
        d = np.linalg.norm(m - self.footholds, axis=1)
        d[st["leg"]] = 0.0
        close = d < 0.03
        self.footholds[close] = m[close]
        if np.any(d[st["stance"]] > self.cfg.slip_tol):
            self.replans += 1
            self._drop_after(0)

    def _swing_foot(self, st, tau: float):
        cfg = self.cfg
        if "t_abort" in st:
            return self._lowering(st, tau)
        s = min(tau / st["t_sw"], 1.0)
        p = self.swing_point(st, s)
        if s < 1.0 and self._tipping(st):
            # Down straight below, the step finished from four feet, what follows planned again.
            self._abort_swing(st, p, tau)
            st["t_end"] = st["t0"] + st["t_ds"] + tau + ABORT_DOWN + cfg.settle_time
            st["t_sw"] = tau + ABORT_DOWN + cfg.settle_time
            self._drop_after(0)
            return p, False
        return p, s >= 1.0

    def _finish(self, st):
        self.footholds[st["leg"]] = st["target"]
        self.steps_done += 1
        self._moving_steps += 1
        if st["queued"]:
            self.queue.popleft()
            self._pred["queued"] -= 1
            self._gen += 1               # a plan under way counted the queue from its old head
        else:
            self._seq_pos += 1
        self.ref = st["ref_after"].copy()
        self.rest = dict(zmp=st["zmp"], z=st["z"], pitch=st["pitch"], yaw=st["yaw"])
        if not self.plans:
            self.rest["zmp"] = self._rest_place()
            self._pred = self._state_now(st["t_end"])

    def _rest_place(self) -> np.ndarray:
        """Where the body settles when no step follows: inside the four feet, by the margin."""
        quad = inset_polygon(ccw(self.footholds[[0, 1, 3, 2], :2]), self.cfg.margin)
        return self.footholds[:, :2].mean(axis=0) if quad is None else quad.mean(axis=0)

    def _body_at(self, t: float, st) -> Pose:
        r = self.rest if st is None else None
        if st is None:
            z, pitch, yaw = r["z"], r["pitch"], r["yaw"]
        else:
            s = _min_jerk((t - st["t0"]) / max(st["t_end"] - st["t0"], 1e-6))
            z = st["z_from"] + s * (st["z"] - st["z_from"])
            pitch = st["pitch_from"] + s * (st["pitch"] - st["pitch_from"])
            yaw = st["yaw_from"] + s * wrap_angle(st["yaw"] - st["yaw_from"])
        quat = quat_from_rpy(0.0, pitch, yaw)
        c, s_ = float(np.cos(yaw)), float(np.sin(yaw))     # (NumPy's, as before: the same bits)
        o0, o1 = (float(v) for v in self.cfg.com_offset)
        x, y = self.preview[0].tolist()
        return Pose(np.array([x - (c * o0 - s_ * o1), y - (s_ * o0 + c * o1), z]), quat)


#: The walking controllers, by name (GaitConfig.style).
GAITS = {"crawl": CrawlGait, "flow": FlowGait}


def make_gait(config: GaitConfig, terrain=None, model=None) -> CrawlGait:
    try:
        cls = GAITS[config.style]
    except KeyError:
        raise ValueError(f"unknown gait style {config.style!r}; known: {', '.join(GAITS)}") from None
    return cls(config, terrain, model)
