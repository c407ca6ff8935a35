"""Benchmark of library transfer: the reference and the fast matcher side by side in one run.

A 171-step library (standing stances walking along a course, planner/synthetic.py) is
matched onto a four-board course (about 2.44 m x 0.61 m: the real boards B, C, D, W when
they are there, else the project's own rocks1, logs1, rocks2, steps1) with the transfer's
default candidates (1.2 cm and 5 degrees). Prints wall time (best of --repeat for the fast matcher), CPU time,
peak traced memory (tracemalloc, a separate run) and the ratio, and checks that both give
identical matches; then `fast_best_matches` (what transfer uses: the float32 screen, on a
new terrain and with its screen kept). `trajlib bench transfer` or
`python -m benchmarks.bench_transfer`.
"""

from __future__ import annotations

import argparse
import time
import tracemalloc

import numpy as np

from common.terrain import find_shared_terrain, load_terrain


def _course(args):
    tdir = args.terrain_dir or find_shared_terrain()
    if args.terrain:
        return load_terrain(args.terrain, terrain_dir=tdir)
    if tdir is not None:
        return load_terrain("real:B,real:C,real:D,real:W", terrain_dir=tdir)
    return load_terrain("rocks1,logs1,rocks2,steps1")


def _run(feats, hm, basis, spec, method, workers):
    from planner.transfer import CANDIDATE_METHODS, best_matches
    kwargs = {"workers": workers} if method == "fast" else {}
    return best_matches(feats, CANDIDATE_METHODS[method](hm, basis, spec, **kwargs))


def _timed(fn, repeat):
    best_wall, best_cpu, out = np.inf, np.inf, None
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        best_wall = min(best_wall, time.perf_counter() - w0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best_wall, best_cpu, out


def _peak(fn):
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="trajlib bench transfer", description=__doc__.split("\n\n")[0])
    ap.add_argument("--terrain", help="course spec (default: real B,C,D,W if present, else project boards)")
    ap.add_argument("--terrain-dir")
    ap.add_argument("--steps", type=int, default=171)
    ap.add_argument("--repeat", type=int, default=3, help="runs of the fast matcher, best kept (default 3)")
    ap.add_argument("--workers", type=int, default=None, help="threads of the fast matcher (default: cores)")
    ap.add_argument("--no-reference", action="store_true", help="skip the (slow) reference matcher")
    args = ap.parse_args(argv)

    from planner import synthetic
    from planner.features import PCABasis
    from planner.transfer import (CandidateSpec, Match, clear_screen_cache, count_candidates, fast_best_matches,
                                  refine, step_features)

    hm = _course(args)
    basis = PCABasis.load()
    spec = CandidateSpec()                  # the transfer's defaults
    t0 = time.perf_counter()
    lib = synthetic.course_library(hm, n=args.steps)
    t_lib = time.perf_counter() - t0
    feats = [f for f in step_features(lib.steps, hm, basis) if not isinstance(f, str)]
    n_cand = count_candidates(hm, spec)
    xmin, xmax, ymin, ymax = hm.extent
    print(f"course {hm.name}: {xmax - xmin:.2f} m x {ymax - ymin:.2f} m, {hm.shape[1]} x {hm.shape[0]} samples; "
          f"library {len(lib)} steps (made in {t_lib:.1f} s); {n_cand} candidates "
          f"({len(spec.yaws())} yaws, {spec.xy_step * 100:g} cm, {np.degrees(spec.yaw_step):g} deg); basis {basis.k} components")

    rows = []
    fast = _timed(lambda: _run(feats, hm, basis, spec, "fast", args.workers), args.repeat)
    fast_mem = _peak(lambda: _run(feats, hm, basis, spec, "fast", args.workers))
    rows.append(("fast", fast[0], fast[1], fast_mem))
    if not args.no_reference:
        ref = _timed(lambda: _run(feats, hm, basis, spec, "reference", None), 1)
        ref_mem = _peak(lambda: _run(feats, hm, basis, spec, "reference", None))
        rows.append(("reference", ref[0], ref[1], ref_mem))
    fast1 = _timed(lambda: _run(feats, hm, basis, spec, "fast", 1), 1)
    rows.append(("fast, 1 thread", fast1[0], fast1[1], None))
    # What transfer uses: the float32 screen, made anew (a new terrain) and then kept.
    def screened():
        return fast_best_matches(feats, hm, basis, spec, workers=args.workers)
    screen_new = _timed(lambda: (clear_screen_cache(), screened())[1], args.repeat)
    rows.append(("screen, new terrain", screen_new[0], screen_new[1], None))
    screen_kept = _timed(screened, args.repeat)
    rows.append(("screen, kept", screen_kept[0], screen_kept[1], None))
    best = fast[2][0]
    matches = [(i, Match(*best[i])) for i in range(len(feats))]
    t_ref = _timed(lambda: refine(matches, feats, hm, basis, spec), 1)
    rows.append(("refinement (after either)", t_ref[0], t_ref[1], None))

    print(f"\n{'matcher':<27}{'wall s':>9}{'cpu s':>9}{'peak MB':>9}{'vs fast':>9}")
    for name, wall, cpu, mem in rows:
        mem_s = f"{mem / 2**20:9.1f}" if mem is not None else f"{'':>9}"
        print(f"{name:<27}{wall:9.3f}{cpu:9.3f}{mem_s}{wall / fast[0]:9.1f}")
    if not args.no_reference:
        a, b = fast[2][0], ref[2][0]
        same = np.array_equal(a[:, :3], b[:, :3])
        rel = np.max(np.abs(a[:, 3] - b[:, 3]) / np.maximum(np.abs(b[:, 3]), 1e-12))
        print(f"\nidentical matches: {'yes' if same else 'NO'} ({len(a)} steps; largest relative score "
              f"difference {rel:.1e}); speed-up {ref[0] / fast[0]:.1f}x")
    screen_same = all(np.array_equal(r[2][0][:, :4], fast[2][0][:, :4]) for r in (screen_new, screen_kept))
    print(f"screen gives the fast matcher's winners and scores bit for bit: {'yes' if screen_same else 'NO'}")
    if not args.no_reference:
        return 0 if same and screen_same else 1
    return 0 if screen_same else 1


if __name__ == "__main__":
    raise SystemExit(main())
