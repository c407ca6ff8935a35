"""Planner benchmark: transfer, graph, search, and the footstep planner alone, on a four-board
course whose last board was replaced by rocks (the paper's Figs. 9 and 10).

    trajlib bench plan [--steps 171] [--course SPEC --modified SPEC] [--repeat N]

The library: synthetic crawl walks (planner.synthetic.walking_library: seven walks in
different lanes and headings whose steps chain, as recorded walks do), cut to --steps
steps, on the source course; it is transferred onto the modified course (the fast matcher
and, in the same run, the reference matcher), the graph is built with the footstep planner
filling its edges, and searched from the start to the goal at the far end. When the shipped
library (data/libraries: 171 steps in seven files, recorded on the project's logs and rocks
courses, with their stored height features) is there, it is also transferred onto the
modified course by both matchers in the same run (its own rows: it was not recorded on these
boards, so few of its steps match and it cannot feed the graph, which needs the walks). For comparison
the footstep planner alone plans from the start to the goal. The fast matcher is timed on a
new terrain (its terrain screen, the float32 projections of every candidate window, which do
not depend on the library, made anew in each run) and with that screen kept from an earlier
transfer onto the same terrain, as in the planner process. Each phase's wall time is the
median of --repeat runs; the machine is shared, so only large differences mean anything.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import numpy as np

SHARED = Path(__file__).resolve().parents[2] / "shared" / "terrain" / "littledog"
OWN = ("flat,rocks1,logs1,flat", "flat,rocks1,logs1,rocks2")
REAL = ("real:A,real:B,real:C,real:E", "real:A,real:B,real:C,rocks2")
SHIPPED = Path(__file__).resolve().parents[1] / "data" / "libraries"


def shipped_library():
    """The shipped library's seven files as one Library (None when data/libraries is absent)."""
    from common.library import Library
    files = sorted(SHIPPED.glob("*.npz")) if SHIPPED.is_dir() else []
    if not files:
        return None
    libs = [Library.load(f) for f in files]
    return Library([st for lib in libs for st in lib.steps], name="shipped", feature_info=libs[0].feature_info)


def same_placements(a, b) -> bool:
    """Both transferred libraries place the same source steps at the same places."""
    return [s.source_step for s in a.steps] == [s.source_step for s in b.steps] and all(
        np.allclose(x.start_feet, y.start_feet, rtol=0, atol=1e-9) for x, y in zip(a.steps, b.steps))


def walks_for(terrain, steps: int):
    """Seven walks of about steps / 7 steps each, spread over the course's lanes and length."""
    xmin, xmax, ymin, ymax = terrain.extent
    span = (xmax - xmin) - 0.5
    length = min(span, 4 * 0.027 * steps / 7 + 0.1)          # a crawl step moves about 2.7 cm
    out = []
    for k in range(7):
        y = ymin + 0.15 + (ymax - ymin - 0.3) * k / 6
        yaw = (-0.15, 0.0, 0.15)[k % 3]
        x0 = xmin + 0.25 + (span - length) * (k % 4) / 3
        y1 = float(np.clip(y + np.tan(yaw) * length, ymin + 0.15, ymax - 0.15))
        out.append((x0, y, yaw, x0 + length, y1))
    return out


def timed(fn, repeat, stats=None):
    """Median wall time of `repeat` runs and the last result; `stats` (a dict) also gets
    the best wall time and the median CPU time (all threads of the process)."""
    times, cpus, out = [], [], None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        times.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    if stats is not None:
        stats.update(best=min(times), cpu=statistics.median(cpus))
    return statistics.median(times), out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="trajlib bench plan", description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=171, help="library size (default %(default)s, the paper's)")
    ap.add_argument("--course", help="source course (default: four real boards if present, else the project's)")
    ap.add_argument("--modified", help="the course with its last board replaced")
    ap.add_argument("--repeat", type=int, default=1, help="runs per phase; the median is printed")
    args = ap.parse_args(argv)

    from common.library import Library
    from common.terrain import load_terrain
    from planner.plan import PlanConfig, nominal_stance, plan_transferred
    from planner.footsteps import FootstepPlanner, FootstepPlanError
    from planner.synthetic import walking_library
    from planner.transfer import clear_screen_cache, transfer_library

    real = SHARED.is_dir() and args.course is None
    src_spec, new_spec = (args.course, args.modified) if args.course else (REAL if real else OWN)
    if new_spec is None:
        raise SystemExit("trajlib bench plan: --course needs --modified")
    tdir = str(SHARED) if SHARED.is_dir() else None
    source, modified = load_terrain(src_spec, tdir), load_terrain(new_spec, tdir)
    t0 = time.perf_counter()
    lib = walking_library(source, walks_for(source, args.steps), name="walks", skip_failed=True)
    lib = Library(lib.steps[:args.steps], name=lib.name, terrain=src_spec)
    build = time.perf_counter() - t0
    xmin, xmax, ymin, ymax = modified.extent
    y = 0.5 * (ymin + ymax)
    start = nominal_stance(modified, xmin + 0.25, y, 0.0)
    goal = (xmax - 0.25, y)
    print(f"source {src_spec}, modified {new_spec}; library {len(lib)} steps (built in {build:.1f} s); "
          f"start ({xmin + 0.25:.2f}, {y:.2f}), goal ({goal[0]:.2f}, {goal[1]:.2f}); "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")

    fast_st, cold_st, ref_st = {}, {}, {}
    # Cold: the fast matcher's terrain screen made anew each run (a terrain never seen);
    # then kept, as in the planner process, which transfers onto the same terrain again.
    t_cold, _ = timed(lambda: (clear_screen_cache(), transfer_library(lib, source, modified))[1], args.repeat,
                      cold_st)
    t_fast, (transferred, rep) = timed(lambda: transfer_library(lib, source, modified), args.repeat, fast_st)
    t_ref, (ref_lib, _) = timed(lambda: transfer_library(lib, source, modified, method="reference"),
                                args.repeat, ref_st)
    shipped, ship_rows = shipped_library(), []
    if shipped is not None:
        sf_st, sr_st = {}, {}
        t_sf, (s_fast, _) = timed(lambda: transfer_library(shipped, None, modified), args.repeat, sf_st)
        t_sr, (s_ref, _) = timed(lambda: transfer_library(shipped, None, modified, method="reference"),
                                 args.repeat, sr_st)
        ship_rows = [
            ("transfer, shipped library, fast", f"{t_sf:8.3f}",
             f"{len(s_fast)} of {len(shipped)} steps matched; best {sf_st['best']:.3f} s, CPU {sf_st['cpu']:.3f} s"),
            ("transfer, shipped library, reference", f"{t_sr:8.3f}",
             f"{len(s_ref)} matched; fast is {t_sr / max(t_sf, 1e-9):.1f} x faster; CPU {sr_st['cpu']:.3f} s; "
             f"same placements: {'yes' if same_placements(s_fast, s_ref) else 'NO'}"),
        ]
    config = PlanConfig()
    # The search also matches the library's steps where it stands, as the planner does.
    from planner.graph import anchors_from_library
    t_anchor, anchors = timed(lambda: anchors_from_library(lib, source), args.repeat)
    t_plan, res = timed(lambda: plan_transferred(transferred, modified, start, goal, config, anchors=anchors),
                        args.repeat)
    r = res.report
    planner = FootstepPlanner(modified)
    try:
        t_fs, alone = timed(lambda: planner.plan(start, goal=goal, tolerance=config.tolerance), args.repeat)
        fs = (f"{t_fs:8.3f}", f"{len(alone.steps)} planned steps, {alone.expansions} expansions")
    except FootstepPlanError as e:
        fs = ("  failed", str(e))

    rows = [
        ("transfer, fast matcher", f"{t_fast:8.3f}", f"{len(transferred)} of {len(lib)} steps matched; best "
         f"{fast_st['best']:.3f} s, CPU {fast_st['cpu']:.3f} s (terrain screen kept)"),
        ("transfer, fast matcher, new terrain", f"{t_cold:8.3f}",
         f"screen made each run; best {cold_st['best']:.3f} s, CPU {cold_st['cpu']:.3f} s"),
        ("transfer, reference matcher", f"{t_ref:8.3f}",
         (f"{len(ref_lib)} matched; fast is {t_ref / max(t_fast, 1e-9):.1f} x faster "
          f"({t_ref / max(t_cold, 1e-9):.1f} x on a new terrain); CPU {ref_st['cpu']:.3f} s")),
        *ship_rows,
        ("search-time matching: the library's features", f"{t_anchor:8.3f}", f"{len(anchors.steps)} steps"),
        ("graph (edges by the footstep planner)", f"{r['timings_s']['graph']:8.3f}",
         f"{r['graph']['nodes']} nodes, {r['graph']['edges']} edges, {r['graph']['plans_tried']} plans "
         f"tried ({r['graph']['plans_failed']} failed); {r['graph']['anchored']} steps matched by the search, "
         f"{r['graph']['anchored_on_path']} on the plan"),
        ("search", f"{r['timings_s']['search']:8.3f}", f"{r['search_expansions']} expansions"),
        ("graph + search", f"{r['timings_s']['graph'] + r['timings_s']['search']:8.3f}",
         f"plan: {r['library_steps']} library steps, {r['planned_steps']} planned"),
        ("footstep planner alone, start to goal", *fs),
    ]
    w = max(len(a) for a, _, _ in rows)
    print(f"\n{'phase':<{w}}  {'wall s':>8}  result")
    print("-" * (w + 40))
    for a, b, c in rows:
        print(f"{a:<{w}}  {b}  {c}")
    same = same_placements(transferred, ref_lib)
    print(f"\nfast and reference matchers place the same steps at the same places: {'yes' if same else 'NO'}; "
          f"load average {os.getloadavg()[0]:.1f}")
    print(f"goals: transfer under 0.25 s and 10 x the reference matcher; graph + search under 2 s "
          f"(t_plan as a whole {t_plan:.3f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
