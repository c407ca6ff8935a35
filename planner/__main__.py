"""`trajlib planner` / `python -m planner`: transfer, search, and the planner process.

Subcommands (each is one `cmd_<name>(args)` function plus its `add_<name>(subparsers)`;
adding one is adding those two and a line in SUBCOMMANDS):

- `plan`: transfer and search in one (Algorithm 1): the final library from a start to a
  goal, its report and, with --figure, the paper's Fig. 10.
- `serve`: the planner process on LCM (GOAL in; PLAN and PLANNER_STATUS out).
- `transfer`: match the steps of one or more libraries to a terrain by local height
  features (paper, section V); writes the transferred library, a JSON report and,
  with --figure, a picture of the steps on the height map.
- `pca`: build the PCA basis of the features from boards (the shipped one is built from
  the project's own boards in data/boards; --real builds one from the real boards).
- `synthetic`: write a library of steps made from the robot model on a terrain (for
  trying transfer and search out without recorded steps; --walks: crawl walks planned by
  the footstep planner, whose steps chain as a recorded walk's do).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np

from common.atomic import write_text_atomic
from common.errors import TrajlibError
from common.library import Library
from common.terrain import load_terrain, project_board, project_board_names, real_board

from .features import DEFAULT_BASIS, PCABasis, PlannerError, build_basis
from .plan import PlanConfig as PlanConfigDefaults

log = logging.getLogger("planner")

PROG = "trajlib planner"


# ---------------------------------------------------------------- transfer


def add_transfer(sub):
    from .transfer import DEFAULT_THRESHOLD, DEFAULT_THRESHOLD_LATTICE, CandidateSpec
    spec = CandidateSpec()
    p = sub.add_parser("transfer", help="match library steps to a new terrain by local height features",
                       description="Transfer step libraries to a new terrain (paper, section V). Each step's "
                       "local height profile on the terrain it was recorded on is matched against candidate "
                       "local frames over the whole new map; the step moves to its best match unless the "
                       "distance is above --threshold. Reads libraries (.npz) and terrain specs; writes the "
                       "transferred library, a JSON report and optionally a figure.")
    p.add_argument("--library", "-l", action="append", required=True, metavar="L",
                   help="source library .npz, a folder of them or a glob (repeat for several; their steps "
                   "are transferred together)")
    p.add_argument("--terrain", "-t", required=True, metavar="T",
                   help="new terrain: a file, a board name or a course spec such as 'real:B,real:C' (docs/terrain.md)")
    p.add_argument("--source-terrain", action="append", metavar="S",
                   help="terrain each library was recorded on (default: the library's own 'terrain' field); "
                   "give once for all libraries or once per --library")
    p.add_argument("--out", "-o", required=True, metavar="O", help="transferred library .npz to write")
    p.add_argument("--report", metavar="R", help="JSON report (default: O with suffix .report.json)")
    p.add_argument("--figure", metavar="F", help="also draw the transferred steps on the height map (PNG)")
    p.add_argument("--basis", default=str(DEFAULT_BASIS), help="PCA basis .npz (default: %(default)s)")
    p.add_argument("--threshold", type=float, default=None,
                   help=f"largest accepted squared PCA distance, m^2 (default {DEFAULT_THRESHOLD}, with "
                   f"--no-refine {DEFAULT_THRESHOLD_LATTICE}; docs/transfer.md)")
    p.add_argument("--xy-step", type=float, default=spec.xy_step,
                   help="candidate spacing, m (default %(default)s)")
    p.add_argument("--yaw-step", type=float, default=round(float(np.degrees(spec.yaw_step)), 6),
                   help="candidate yaw step, degrees (default %(default)s)")
    p.add_argument("--yaw-limit", type=float, default=round(float(np.degrees(spec.yaw_limit)), 6),
                   help="candidates within this many degrees of +x (default %(default)s)")
    p.add_argument("--method", choices=("fast", "reference"), default="fast",
                   help="fast (FFT-free lattice correlation) or reference (direct sampling); same matches")
    p.add_argument("--max-matches", type=int, default=1,
                   help="place each step at up to this many separated local minima (default 1: best only)")
    p.add_argument("--min-separation", type=float, default=0.10,
                   help="with --max-matches > 1: metres between matches of one step (default %(default)s)")
    p.add_argument("--no-refine", action="store_true",
                   help="keep matches on the candidate lattice (no sub-lattice refinement)")
    p.add_argument("--terrain-dir", help="folder of the real boards (board_<NAME>.npz) for real:NAME specs")
    p.add_argument("--progress", action="store_true", help="show the progress bar even when stderr is not a TTY")
    return p


def _library_paths(values) -> list[str]:
    """--library values as files: a folder gives its *.npz, a glob pattern its matches (so
    that one launch-file variable can name the shipped set); empty values and "none" are none."""
    import glob
    out = []
    for v in values or []:
        if not v or v == "none":
            continue
        if Path(v).is_dir():
            found = sorted(str(p) for p in Path(v).glob("*.npz"))
        elif glob.has_magic(v):
            found = sorted(glob.glob(v))
        else:
            found = [v]
        if not found:
            raise PlannerError(f"--library {v}: no library (.npz) there")
        out += found
    return out


def _load_library(path) -> Library:
    path = Path(path)
    if path.suffix != ".npz":
        raise PlannerError(f"{path}: a library must be a .npz file (docs/formats.md)")
    return Library.load(path)


def cmd_transfer(args) -> int:
    from .transfer import CandidateSpec, transfer

    out = Path(args.out)
    if out.suffix != ".npz":
        raise PlannerError(f"--out {out}: a library file must end in .npz")
    args.library = _library_paths(args.library)
    if not args.library:
        raise PlannerError("--library: no library given")
    libs = [_load_library(p) for p in args.library]
    src_specs = args.source_terrain or []
    if len(src_specs) not in (0, 1, len(libs)):
        raise PlannerError(f"{len(src_specs)} --source-terrain for {len(libs)} --library; give one, or one each")
    terrain = load_terrain(args.terrain, terrain_dir=args.terrain_dir)
    basis = PCABasis.load(args.basis)
    spec = CandidateSpec(args.xy_step, float(np.radians(args.yaw_step)), float(np.radians(args.yaw_limit)))
    steps, reports = [], []
    for k, (path, lib) in enumerate(zip(args.library, libs)):
        spec_k = src_specs[k] if len(src_specs) == len(libs) else src_specs[0] if src_specs else lib.terrain
        if not spec_k:
            raise PlannerError(f"{path}: the library does not say which terrain it was recorded on; "
                               f"give --source-terrain")
        source = load_terrain(spec_k, terrain_dir=args.terrain_dir)
        res = transfer(lib, source, terrain, basis, threshold=args.threshold, spec=spec, method=args.method,
                       max_matches=args.max_matches, min_separation=args.min_separation,
                       refine_matches=not args.no_refine, progress=True if args.progress else None,
                       name=Path(path).stem)
        res.report["library_file"] = str(path)
        res.report["source_terrain_spec"] = spec_k
        steps += res.library.steps
        reports.append(res.report)
    name = "+".join(Path(p).stem for p in args.library) + f"@{terrain.name}"
    merged = Library(steps, name=name, terrain=args.terrain, source=",".join(args.library),
                     meta={"transfer": [{k: v for k, v in r.items() if k != "steps"} for r in reports]})
    merged.save(out)
    report_path = Path(args.report) if args.report else out.with_suffix(".report.json")
    report = {"terrain": args.terrain, "out": str(out), "libraries": reports}
    write_text_atomic(report_path, json.dumps(report, indent=1, default=float) + "\n")
    matched = sum(r["matched"] for r in reports)
    total = sum(r["nsteps"] for r in reports)
    print(f"{matched} of {total} steps matched ({len(steps)} placed) on {terrain.name}; "
          f"wrote {out} and {report_path}")
    if args.figure:
        from .plots import save_transfer_figure
        save_transfer_figure(args.figure, merged, terrain, title=f"{name}: {len(steps)} of {total} steps")
        print(f"figure: {args.figure}")
    return 0


# ---------------------------------------------------------------- pca


def add_pca(sub):
    p = sub.add_parser("pca", help="build the PCA basis of the height features from boards",
                       description="Build the PCA basis of the feature vectors (29 x 16 heights at 0.012 m) "
                       "from boards at one orientation each, as in the paper, and save it with its "
                       "provenance. Default: the project's own boards in data/boards.")
    p.add_argument("--out", "-o", default=str(DEFAULT_BASIS), help="basis .npz to write (default: %(default)s)")
    p.add_argument("--boards", help="comma-separated project boards (default: all in data/boards)")
    p.add_argument("--real", nargs="?", const="all", metavar="NAMES",
                   help="use real boards instead: 'all' or comma-separated names (needs --terrain-dir "
                   "or $TRAJLIB_TERRAIN_DIR)")
    p.add_argument("--terrain-dir", help="folder of the real boards")
    p.add_argument("--components", type=int, default=32, help="components to keep (default %(default)s)")
    p.add_argument("--variance", type=float, help="instead keep the fewest components explaining this fraction")
    p.add_argument("--stride", type=float, default=0.012, help="spacing of the sampled windows, m (default %(default)s)")
    return p


def cmd_pca(args) -> int:
    from common.terrain import default_terrain_dir, real_board_names
    if args.real:
        tdir = args.terrain_dir or default_terrain_dir()
        if tdir is None:
            raise PlannerError("--real needs --terrain-dir or $TRAJLIB_TERRAIN_DIR")
        names = real_board_names(tdir) if args.real == "all" else [n.strip() for n in args.real.split(",")]
        boards = [real_board(n, tdir) for n in names]
        note = f"real LittleDog boards from {tdir}"
    else:
        names = [n.strip() for n in args.boards.split(",")] if args.boards else project_board_names()
        boards = [project_board(n) for n in names]
        note = "the project's own generated boards (data/boards)"
    n_comp = None if args.variance is not None and args.components == 32 else args.components
    basis = build_basis(boards, n_components=n_comp, variance=args.variance, stride=args.stride, note=note)
    basis.save(args.out)
    print(f"PCA basis: {basis.k} components, {100 * basis.explained_fraction:.1f} % of the variance, "
          f"from {len(boards)} boards ({basis.provenance['n_features']} windows); wrote {args.out}")
    return 0


# ---------------------------------------------------------------- synthetic


def add_synthetic(sub):
    p = sub.add_parser("synthetic", help="write a library of steps made from the robot model on a terrain",
                       description="Standing stances placed on a terrain with one leg swinging (planner/synthetic.py): "
                       "random poses, or --course for walks along +x (the benchmark's 171 steps).")
    p.add_argument("--terrain", "-t", required=True)
    p.add_argument("--out", "-o", required=True)
    p.add_argument("-n", type=int, default=40, help="number of steps (default %(default)s)")
    p.add_argument("--course", action="store_true", help="walks along +x instead of random poses")
    p.add_argument("--walks", metavar="X0,Y0,YAW,X1,Y1", action="append",
                   help="a crawl walk planned by the footstep planner from the nominal stance at (X0, Y0, YAW) "
                   "to (X1, Y1), as 100 Hz steps (repeat for several walks)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--terrain-dir")
    return p


def cmd_synthetic(args) -> int:
    from . import synthetic
    terrain = load_terrain(args.terrain, terrain_dir=args.terrain_dir)
    if args.walks:
        walks = [_numbers(w, "--walks", "X0,Y0,YAW,X1,Y1", 5) for w in args.walks]
        lib = synthetic.walking_library(terrain, walks, name=Path(args.out).stem)
    elif args.course:
        lib = synthetic.course_library(terrain, n=args.n, seed=args.seed, name=Path(args.out).stem)
    else:
        lib = synthetic.standing_library(terrain, synthetic.random_poses(terrain, args.n, seed=args.seed),
                                         name=Path(args.out).stem)
    lib.terrain = args.terrain
    lib.save(args.out)
    print(f"{len(lib)} steps on {terrain.name}; wrote {args.out}")
    return 0


# ---------------------------------------------------------------- plan


def _numbers(text: str, what: str, form: str, n: int, optional: int = 0) -> list:
    """n comma-separated finite numbers (the last `optional` of them may be left out: 0)."""
    try:
        v = [float(t) for t in text.split(",")]
    except ValueError:
        v = []
    if not n - optional <= len(v) <= n or not all(np.isfinite(v)):
        raise PlannerError(f"{what} {text!r}: expected {form} (metres, radians)")
    return v + [0.0] * (n - len(v))


def _add_library_args(p):
    p.add_argument("--library", "-l", action="append", metavar="L",
                   help="source library .npz, a folder of them or a glob (repeat for several); none: the "
                   "footstep planner alone")
    p.add_argument("--source-terrain", metavar="S",
                   help="terrain the libraries were recorded on (default: each library's own)")
    p.add_argument("--transferred", action="store_true",
                   help="the libraries are already on --terrain: search them without transfer")
    p.add_argument("--basis", default=str(DEFAULT_BASIS), help="PCA basis .npz (default: %(default)s)")
    p.add_argument("--terrain-dir", help="folder of the real boards (board_<NAME>.npz) for real:NAME specs")


def _source_library(args, terrain):
    """(library, source terrain) of --library / --source-terrain; (None, None) without (an
    empty --library, as a launch file's unset variable gives, is none)."""
    paths = _library_paths(args.library)
    if not paths:
        return None, None
    args.library = paths
    libs = [_load_library(p) for p in paths]
    if args.transferred:
        steps = [s for lib in libs for s in lib.steps]
        return Library(steps, name="+".join(Path(p).stem for p in args.library), terrain=terrain.name), terrain
    from .plan import combine_libraries, has_features
    combined = combine_libraries(libs, "+".join(Path(p).stem for p in paths))
    if has_features(combined) and not args.source_terrain:
        return combined, None                   # stored features: no source terrain needed
    specs = {args.source_terrain or lib.terrain for lib in libs}
    if "" in specs or None in specs:
        raise PlannerError("a library does not say which terrain it was recorded on; give --source-terrain")
    if len(specs) > 1:
        raise PlannerError(f"libraries recorded on different terrains {sorted(specs)}: transfer them "
                           f"one by one (trajlib planner transfer), then plan with --transferred")
    source = load_terrain(specs.pop(), terrain_dir=args.terrain_dir)
    steps = [s for lib in libs for s in lib.steps]
    return Library(steps, name="+".join(Path(p).stem for p in args.library), terrain=libs[0].terrain), source


def add_plan(sub):
    p = sub.add_parser("plan", help="transfer and search: the final library (PLAN) from a start to a goal",
                       description="Algorithm 1 of the paper in one command: transfer the libraries onto --terrain "
                       "(unless --transferred), build the topological graph whose edges the footstep planner "
                       "fills, search it from --start to the goal region and write the final library: every "
                       "step on the path and every planned step between them, in order (docs/planner.md).")
    _add_library_args(p)
    p.add_argument("--terrain", "-t", required=True, metavar="T", help="terrain spec or file to plan on")
    p.add_argument("--start", required=True, metavar="X,Y,YAW", help="start: the nominal stance centred here")
    p.add_argument("--goal", required=True, metavar="X,Y", help="goal position, m")
    p.add_argument("--tolerance", type=float, default=PlanConfigDefaults.tolerance,
                   help="goal region radius, m (default %(default)s)")
    p.add_argument("--out", "-o", required=True, metavar="PLAN.npz", help="final library .npz to write")
    p.add_argument("--report", metavar="R", help="JSON report (default: PLAN with suffix .report.json)")
    p.add_argument("--figure", metavar="F", help="also draw the plan on the height map (PNG), as the paper's Fig. 10")
    p.add_argument("--progress", action="store_true", help="show the progress bar even when stderr is not a TTY")
    return p


def cmd_plan(args) -> int:
    from .plan import PlanConfig, nominal_stance, plan_from_library, plan_transferred
    out = Path(args.out)
    if out.suffix != ".npz":
        raise PlannerError(f"--out {out}: a library file must end in .npz")
    terrain = load_terrain(args.terrain, terrain_dir=args.terrain_dir)
    x, y, yaw = _numbers(args.start, "--start", "X,Y[,YAW]", 3, optional=1)
    goal = _numbers(args.goal, "--goal", "X,Y", 2)
    if not (np.isfinite(args.tolerance) and args.tolerance > 0):
        raise PlannerError(f"--tolerance {args.tolerance}: must be a finite number > 0")
    if not bool(terrain.contains(x, y)):
        raise PlannerError(f"--start {args.start}: off the map {terrain.name} (extent {terrain.extent})")
    library, source = _source_library(args, terrain)
    config = PlanConfig(tolerance=args.tolerance)
    start = nominal_stance(terrain, x, y, yaw, config.footsteps)
    bar = _ProgressBar("graph", args.progress)
    if library is None:
        res = plan_transferred(Library([], name="no library", terrain=terrain.name), terrain, start, goal, config,
                               progress=bar)
    elif args.transferred:
        res = plan_transferred(library, terrain, start, goal, config, progress=bar)
    else:
        res = plan_from_library(library, source, terrain, start, goal, config, PCABasis.load(args.basis),
                                progress=bar)
    bar.close()
    res.library.save(out)
    report_path = Path(args.report) if args.report else out.with_suffix(".report.json")
    report = {"terrain": args.terrain, "start": [x, y, yaw], "libraries": args.library or [],
              "out": str(out), **res.report}
    write_text_atomic(report_path, json.dumps(report, indent=1, default=float) + "\n")
    r = res.report
    t = r["timings_s"]
    print(f"plan {r['plan_id']}: {r['steps']} steps ({r['library_steps']} from the library, {r['planned_steps']} "
          f"planned) to ({goal[0]:.2f}, {goal[1]:.2f}); graph {r['graph']['nodes']} nodes, "
          f"{r['graph']['edges']} edges; " + ", ".join(f"{k} {v:.2f} s" for k, v in t.items()))
    print(f"wrote {out} and {report_path}")
    if args.figure:
        from .plots import save_plan_figure
        save_plan_figure(args.figure, res.library, terrain)
        print(f"figure: {args.figure}")
    return 0


class _ProgressBar:
    """A one-line progress bar on stderr when it is a terminal (or when forced)."""

    def __init__(self, what: str, force: bool = False):
        self.what, self.on, self.shown = what, force or sys.stderr.isatty(), False

    def __call__(self, done: int, total: int):
        if self.on and (done == total or done % 5 == 0):
            n = int(30 * done / max(total, 1))
            sys.stderr.write(f"\r{self.what} [{'#' * n}{'.' * (30 - n)}] {done}/{total}")
            sys.stderr.flush()
            self.shown = True

    def close(self):
        if self.shown:
            sys.stderr.write("\n")


# ---------------------------------------------------------------- serve


def add_serve(sub):
    p = sub.add_parser("serve", help="the planner process: GOAL in, PLAN and PLANNER_STATUS out, on LCM",
                       description="The planner as one of the stack's processes (docs/planner.md): subscribes "
                       "GOAL, JOINT_STATE, BODY_POSE and EXECUTOR_STATUS; on a goal, plans from the robot's "
                       "current stance and publishes PLAN (again every 0.5 s until EXECUTOR_STATUS reports "
                       "its id) and PLANNER_STATUS (2 Hz). A new goal cancels the search under way. LCM URL "
                       "from LCM_DEFAULT_URL.")
    _add_library_args(p)
    p.add_argument("--terrain", "-t", required=True, metavar="T", help="terrain spec or file the robot is on")
    p.add_argument("--duration", type=float, default=None, help="exit after this many seconds")
    return p


def _stop_while_loading(signum, _frame):
    """SIGINT or SIGTERM before the process serves (loading, the first transfer, seconds on
    a loaded machine): stop now, as a launcher's stop asks, rather than at the end of it.
    Nothing is open or half-written yet; an exit that unwinds would wait for the transfer's
    worker threads to finish their blocks."""
    log.info("stopped by %s while loading", signal.Signals(signum).name)
    logging.shutdown()
    os._exit(0)


def cmd_serve(args) -> int:
    from .serve import serve
    from .service import PlannerService
    for sig in (signal.SIGINT, signal.SIGTERM):  # also where the parent left SIGINT ignored
        signal.signal(sig, _stop_while_loading)
    terrain = load_terrain(args.terrain, terrain_dir=args.terrain_dir)
    library, source = _source_library(args, terrain)
    service = PlannerService(terrain, library, None if args.transferred else source,
                             basis=PCABasis.load(args.basis))
    if library is not None:
        t0 = time.perf_counter()
        log.info("transferring %d steps onto %s", len(library), terrain.name)
        lib = service.transferred()              # before the first goal, not after it
        log.info("library on %s: %d of %d steps in %.2f s", terrain.name, len(lib), len(library),
                 time.perf_counter() - t0)
    return serve(service, args.duration)


# name -> (add parser, run)
SUBCOMMANDS = {
    "plan": (add_plan, cmd_plan),
    "serve": (add_serve, cmd_serve),
    "transfer": (add_transfer, cmd_transfer),
    "pca": (add_pca, cmd_pca),
    "synthetic": (add_synthetic, cmd_synthetic),
}


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=PROG, description="The planner: transfer step libraries to a new terrain by "
                                 "local height features, search the topological graph to a goal (offline with "
                                 "'plan', or as the stack's process with 'serve').")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    for name, (add, run) in SUBCOMMANDS.items():
        add(sub).set_defaults(run=run)
    return ap


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "run", None):
        ap.print_help()
        return 2
    try:
        return int(args.run(args) or 0)
    except TrajlibError as e:
        print(f"{PROG} {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.INFO, format="%(levelname).1s %(name)s: %(message)s")
    raise SystemExit(main())
