"""A demonstrator that looks ahead: it stands in for the person with the joystick.

On a real robot an operator places the feet on hard terrain, which is what makes the
paper's recorded steps worth more than the footstep planner's risky ones. In simulation the
`Demonstrator` does it with the in-process harness (tools/harness.py), which it can save and
restore whole: before each footstep it takes a snapshot, tries the crawl's own step, judges
the result, and when the robot is not stable with margin afterwards it rolls back and tries
variations of the step, through the crawl's public knobs only:

- timing, clearance and body placement: a `GaitConfig` with other `shift_time`,
  `swing_time`, `clearance` or `margin`, set on `core.gait.cfg` for that one step;
- other footholds within reach: the crawl's own foothold, moved a few centimetres and put
  on the best nearby cell (common.footholds.select_foothold), queued with
  `CrawlGait.add_footholds`.

A try is kept when, through the step and at its end (all four feet down): roll and pitch stay
within `max_tilt`, the body stays `min_height` above the terrain, the crawl did not cut the
swing short (its tipping guard), every measured foot (forward kinematics of the measured
joints at the estimated body pose) is within `foot_error` of its foothold, and the centre of
mass is `com_margin` inside the four feet's support polygon. The first try that passes is
kept (the crawl's own step first, so an easy stretch costs one try a step); when none does,
the best one that did not fall is kept if it meets the looser `fallback_*` bounds, otherwise
the demonstrator backs up one step and takes that step's next passing variation. The
kept run's per-tick samples (the harness's `record=True`) are the demonstration, which
planner.segment cuts into a library. docs/demonstrations.md has the measured tries a step.
"""

from __future__ import annotations

import copy
import logging
from dataclasses import dataclass, field, replace

import numpy as np

from common.footholds import FootholdWeights, select_foothold
from common.frames import quat_to_rpy
from common.kinematics import feet_world
from executor.gait import ccw, stability_margin
from lcmtypes import executor_status_t

from .harness import TICK, Harness

log = logging.getLogger(__name__)
M = executor_status_t


@dataclass(frozen=True)
class Variation:
    """One way to make a footstep: changes to the crawl's GaitConfig and, optionally, the
    crawl's foothold moved by `offset` (x, y, metres, world frame)."""
    name: str
    gait: dict = field(default_factory=dict)
    offset: tuple | None = None


def default_variations() -> tuple[Variation, ...]:
    """The crawl's step first, then timing, clearance, body placement and other footholds."""
    out = [Variation("crawl"),
           Variation("high", {"clearance": 0.055}),
           Variation("slow", {"shift_time": 0.5, "swing_time": 0.45}),
           Variation("inside", {"margin": 0.045})]
    for d in (0.025, 0.045):
        for dx, dy, tag in ((-d, 0, "back"), (0, d, "left"), (0, -d, "right"), (d, 0, "ahead")):
            out.append(Variation(f"{tag}{round(d * 100)}", {}, (dx, dy)))
    out += [Variation("slow-high-inside", {"shift_time": 0.5, "swing_time": 0.45, "clearance": 0.055,
                                            "margin": 0.045}),
            Variation("short-slow", {"shift_time": 0.5, "swing_time": 0.45}, (-0.035, 0.0))]
    return tuple(out)


@dataclass(frozen=True)
class DemonstratorConfig:
    max_tilt: float = 0.20          # rad, roll and pitch through the step
    min_height: float = 0.085       # m, body origin above the terrain under it
    foot_error: float = 0.015       # m, measured foot from its foothold after the step
    com_margin: float = 0.015       # m, centre of mass inside the four feet after the step
    fallback_tilt: float = 0.30     # looser bounds for the best try when none passes
    fallback_foot_error: float = 0.03
    step_timeout: float = 3.0       # s of simulated time a step may take
    max_backups: int = 40           # steps undone over a whole demonstration
    variations: tuple = field(default_factory=default_variations)


@dataclass
class Try:
    variation: str
    ok: bool
    fell: bool
    score: float                    # smaller is better: the worst bound used, as a fraction
    max_tilt: float
    min_height: float
    foot_error: float
    com_margin: float
    aborted: bool
    why: str = ""


@dataclass
class StepRecord:
    index: int                      # footstep number (the crawl's steps_done before it)
    leg: int
    tries: list                     # Try per attempt, in order
    kept: str                       # the variation kept ("" when none would do)


@dataclass
class Demonstration:
    terrain: str
    start: tuple
    command: tuple
    steps: list                     # StepRecord per kept footstep
    reached: bool
    reason: str
    sim_time: float
    backups: int
    samples: list = field(repr=False, default_factory=list)

    @property
    def tries(self) -> np.ndarray:
        """Tries each kept step took (after a back-up, those of its last visit)."""
        return np.array([len(s.tries) for s in self.steps])


class Demonstrator:
    """Drives a Harness across a terrain one looked-ahead footstep at a time."""

    def __init__(self, harness: Harness, config: DemonstratorConfig = DemonstratorConfig()):
        if not harness.record:
            raise ValueError("the demonstrator needs a Harness(record=True): the kept run's samples "
                             "are the demonstration")
        self.h = harness
        self.cfg = config
        self.base_gait = harness.core.gait.cfg

    # -------------------------------------------------------- one try

    def _predict(self):
        """(leg, foothold, reference stance) of the crawl's own next step: a copy of the crawl
        plans it and finishes it at once (the copy is thrown away)."""
        h = self.h
        g = copy.deepcopy(h.core.gait, {id(h.terrain): h.terrain, id(h.core.model): h.core.model})
        before = g.footholds.copy()
        t = h.core.gait_clock + TICK
        g.update(t)
        g.update(t + 100.0)
        moved = np.linalg.norm(g.footholds - before, axis=1)
        leg = int(np.argmax(moved))
        return leg, g.footholds[leg].copy(), g.ref.copy()

    def _try(self, var: Variation, command, predicted) -> Try:
        h, c = self.h, self.cfg
        gait = h.core.gait
        gait.cfg = replace(self.base_gait, **var.gait)
        if var.offset is not None:
            leg, target, ref = predicted
            nominal = target[:2] + np.asarray(var.offset, float)
            foothold = select_foothold(h.terrain, nominal, None, gait.model.foot_radius,
                                       FootholdWeights(radius=0.012))
            gait.add_footholds([(leg, foothold)])
            gait.ref[:] = ref            # where the crawl's own step would have moved it
        done0, aborts0 = gait.steps_done, gait.aborts
        w = h.sim.world
        tilt, hmin, fell, why = 0.0, np.inf, False, ""
        for _ in range(int(round(c.step_timeout / TICK))):
            out = h.tick(command)
            s = w.state()
            roll, pitch, _ = quat_to_rpy(s.quat)
            tilt = max(tilt, abs(roll), abs(pitch))
            hmin = min(hmin, s.pos[2] - float(h.terrain.height(s.pos[0], s.pos[1])))
            if out.mode != M.MODE_WALK or tilt > 0.5 or hmin < 0.06:
                fell, why = True, f"fell: tilt {tilt:.2f} rad, height {hmin:.3f} m, mode {out.reason!r}"
                break
            if h.core.gait.steps_done > done0 and h.core.gait.idle:
                break
        else:
            fell, why = True, "the step did not finish in time"
        gait = h.core.gait
        gait.cfg = self.base_gait
        aborted = gait.aborts > aborts0
        inp = h.last_input
        if fell or inp is None or inp.body is None:
            return Try(var.name, False, True, np.inf, tilt, hmin, np.inf, -np.inf, aborted, why)
        feet = feet_world(inp.q, inp.body, gait.model)
        err = float(np.linalg.norm(feet - gait.footholds, axis=1).max())
        com = inp.body.pos[:2] + inp.body.R[:2, :2] @ np.asarray(self.base_gait.com_offset)
        margin = float(stability_margin(com, ccw(_hull(feet[:, :2]))))
        score = max(tilt / c.max_tilt, c.min_height / max(hmin, 1e-6), err / c.foot_error,
                    c.com_margin / max(margin, 1e-6) if margin > 0 else np.inf, 2.0 if aborted else 0.0)
        ok = score <= 1.0
        if not ok:
            why = (f"tilt {tilt:.2f} rad, height {hmin:.3f} m, foot {err * 100:.1f} cm off, "
                   f"centre of mass {margin * 100:.1f} cm inside{', swing aborted' if aborted else ''}")
        return Try(var.name, ok, False, score, tilt, hmin, err, margin, aborted, why)

    def _acceptable_fallback(self, t: Try) -> bool:
        c = self.cfg
        return (not t.fell and not t.aborted and t.max_tilt <= c.fallback_tilt and t.min_height >= c.min_height
                and t.foot_error <= c.fallback_foot_error and t.com_margin > 0)

    # -------------------------------------------------------- one step, with its choices

    def _step(self, command, skip=()):
        """Try the variations from the current (between-steps) state; leaves the harness after
        the kept one. Returns (StepRecord or None when nothing will do, snapshot, the names
        of the variations that passed and were not kept)."""
        h = self.h
        snap = h.snapshot()
        predicted = self._predict()
        index = h.core.gait.steps_done
        tries, best, best_snap = [], None, None
        for var in self.cfg.variations:
            if var.name in skip:
                continue
            h.restore(snap)
            t = self._try(var, command, predicted)
            tries.append(t)
            if t.ok:
                return StepRecord(index, predicted[0], tries, var.name), snap
            if self._acceptable_fallback(t) and (best is None or t.score < best.score):
                best, best_snap = t, h.snapshot()
        if best is not None:
            h.restore(best_snap)
            return StepRecord(index, predicted[0], tries, best.variation), snap
        h.restore(snap)
        return StepRecord(index, predicted[0], tries, ""), snap

    # -------------------------------------------------------- a whole demonstration

    def demonstrate(self, command=(0.06, 0.0, 0.0), duration: float = 60.0, stand: float = 2.0,
                    stop_margin: float = 0.15, max_steps: int | None = None) -> Demonstration:
        """Stand for `stand` s, then walk with the teleop `command` (vx, vy, yaw rate, body
        frame) one looked-ahead step at a time, until the body is `stop_margin` from the far
        end of the terrain along its heading, `max_steps` footsteps are kept, `duration` of
        simulated time, or no step works."""
        h = self.h
        start_pose = h.sim.world.body_pose()
        h.stand(stand)
        # Walk until the crawl is between its first two steps: the state every try starts from.
        t_end = h.sim.time + duration
        while h.core.mode != M.MODE_WALK or not h.core.gait.idle:
            h.tick(command)
            if h.sim.time > t_end or h.core.mode in (M.MODE_DAMP, M.MODE_ESTOP):
                raise RuntimeError(f"the crawl did not start walking: {h.core.reason}")
        history, backups, reason, reached = [], 0, "", False
        skip: dict[int, set] = {}
        while True:
            if self._at_end(stop_margin):
                reached, reason = True, "reached the end of the terrain"
                break
            if max_steps is not None and len(history) >= max_steps:
                reached, reason = True, f"{max_steps} steps"
                break
            if h.sim.time >= t_end:
                reason = f"{duration} s of simulated time"
                break
            rec, snap = self._step(command, skip.get(len(history), set()))
            if rec.kept:
                history.append((rec, snap))
                continue
            # Nothing will do from here: undo the step before and take its next choice.
            if not history or backups >= self.cfg.max_backups:
                reason = f"no variation of step {rec.index} keeps the robot stable ({rec.tries[-1].why})"
                h.restore(snap)
                break
            backups += 1
            skip.pop(len(history), None)
            prev, prev_snap = history.pop()
            # Its earlier tries failed and its kept one leads nowhere: the next one after them.
            skip.setdefault(len(history), set()).update(t.variation for t in prev.tries)
            log.info("step %d: nothing works; backing up to step %d (%s dropped)", rec.index, prev.index, prev.kept)
            h.restore(prev_snap)
        steps = [rec for rec, _ in history]
        return Demonstration(h.terrain.meta.get("spec", h.terrain.name),
                             (float(start_pose.pos[0]), float(start_pose.pos[1]),
                              float(quat_to_rpy(start_pose.quat)[2])),
                             tuple(float(v) for v in command), steps, reached, reason, h.sim.time,
                             backups, list(h.samples))

    def _at_end(self, margin: float) -> bool:
        """Whether the stance is within `margin` of the terrain's edge, looking along the heading."""
        pose = self.h.sim.world.body_pose()
        yaw = quat_to_rpy(pose.quat)[2]
        ahead = pose.pos[:2] + margin * np.array([np.cos(yaw), np.sin(yaw)])
        xmin, xmax, ymin, ymax = self.h.terrain.extent
        return not (xmin <= ahead[0] <= xmax and ymin + 0.05 <= ahead[1] <= ymax - 0.05)


def _hull(points) -> np.ndarray:
    """Convex hull (counter-clockwise) of a few 2-D points (the four feet)."""
    pts = sorted(map(tuple, np.asarray(points, float)))
    if len(pts) <= 2:
        return np.array(pts)

    def half(seq):
        out = []
        for p in seq:
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (p[1] - out[-2][1])
                                     - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0])) <= 0:
                out.pop()
            out.append(p)
        return out
    lower, upper = half(pts), half(reversed(pts))
    return np.array(lower[:-1] + upper[:-1])


# ---------------------------------------------------------------- the shipped demonstrations


@dataclass(frozen=True)
class DemonstrationSpec:
    """One demonstration of the shipped library: a course, a lane (start x, y and heading in
    degrees from +x) and the footsteps to keep."""
    name: str
    terrain: str
    start: tuple
    steps: int
    command: tuple = (0.06, 0.0, 0.0)


ROCKS_COURSE = "rocks3_dense,rocks4_dense"
LOGS_COURSE = "logs2_stones,logs3_stones"
#: The paper's experiment (section VI): seven demonstrations on two terrains, one crossed in
#: four directions and the other in three, about 171 steps together.
SHIPPED_DEMONSTRATIONS = (
    DemonstrationSpec("rocks-lane30-0deg", ROCKS_COURSE, (0.22, 0.30, 0.0), 24),
    DemonstrationSpec("rocks-lane20-15deg", ROCKS_COURSE, (0.22, 0.20, 15.0), 24),
    DemonstrationSpec("rocks-lane42-m15deg", ROCKS_COURSE, (0.22, 0.42, -15.0), 24),
    DemonstrationSpec("rocks-lane26-8deg", ROCKS_COURSE, (0.22, 0.26, 8.0), 24),
    DemonstrationSpec("logs-lane30-0deg", LOGS_COURSE, (0.22, 0.30, 0.0), 25),
    DemonstrationSpec("logs-lane20-12deg", LOGS_COURSE, (0.22, 0.20, 12.0), 25),
    DemonstrationSpec("logs-lane42-m12deg", LOGS_COURSE, (0.22, 0.42, -12.0), 25),
)
LIBRARY_DIR = "data/libraries"


def record_demonstration(spec: DemonstrationSpec, out_dir=None, config: DemonstratorConfig = DemonstratorConfig()):
    """Run one demonstration with the look-ahead demonstrator and cut it into a library with
    its features and provenance; written to `out_dir/<name>.npz` when given.
    Returns (Library, SegmentReport, Demonstration)."""
    import datetime
    from pathlib import Path

    from common.terrain import load_terrain
    from planner.demonstrate import library_from_samples

    terrain = load_terrain(spec.terrain)
    x, y, deg = spec.start
    h = Harness(terrain, start=(x, y, float(np.radians(deg))), record=True)
    demo = Demonstrator(h, config).demonstrate(spec.command, max_steps=spec.steps)
    tries = demo.tries
    prov = {"terrain_spec": spec.terrain, "script": f"look-ahead demonstrator, lane {spec.name}",
            "start": {"x": x, "y": y, "yaw_deg": deg}, "teleop": list(spec.command),
            "command": "make libraries (python -m tools.demonstrator build data/libraries)",
            "created": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "demonstrator": {"ended": demo.reason, "backups": demo.backups, "tries": tries.tolist(),
                             "kept": [s.kept for s in demo.steps], "sim_time_s": round(demo.sim_time, 2)}}
    out = None if out_dir is None else Path(out_dir) / f"{spec.name}.npz"
    lib, report = library_from_samples(demo.samples, terrain, spec.terrain, out, name=spec.name,
                                       source=f"look-ahead demonstration {spec.name}", provenance=prov)
    for st in lib.steps:
        st.source_library = spec.name
    if out is not None:
        lib.save(out)
    return lib, report, demo


def main(argv=None) -> int:
    import argparse
    import time
    p = argparse.ArgumentParser(prog="python -m tools.demonstrator", description=(
        "Record the shipped demonstrations with the look-ahead demonstrator (in-process, simulated "
        "time) and write one library per demonstration, with features and provenance."))
    p.add_argument("command", choices=["build"], help="build: record every shipped demonstration")
    p.add_argument("out_dir", nargs="?", default=LIBRARY_DIR, help=f"where the libraries go (default {LIBRARY_DIR})")
    p.add_argument("--only", action="append", default=[], help="just this demonstration (repeatable)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    from pathlib import Path
    Path(args.out_dir).mkdir(parents=True, exist_ok=True)
    total = 0
    for spec in SHIPPED_DEMONSTRATIONS:
        if args.only and spec.name not in args.only:
            continue
        t0 = time.perf_counter()
        lib, report, demo = record_demonstration(spec, args.out_dir)
        total += len(lib)
        print(f"{spec.name:22s} {len(lib):3d} steps  tries/step mean {demo.tries.mean():.2f} max {demo.tries.max()}  "
              f"backups {demo.backups}  {demo.reason}  ({time.perf_counter() - t0:.0f} s)", flush=True)
    print(f"{total} steps in {args.out_dir}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["Demonstrator", "DemonstratorConfig", "Demonstration", "Variation", "default_variations",
           "StepRecord", "Try", "DemonstrationSpec", "SHIPPED_DEMONSTRATIONS", "record_demonstration"]
