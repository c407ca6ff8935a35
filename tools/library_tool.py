"""`trajlib library`: step libraries from demonstrations, and a look at any library.

  segment LOG --terrain T --out L.npz   cut a recording (lcm-logger file) into footsteps
  demonstrate --terrain T --script S --out L.npz
                                        run the process stack on the simulator (or the
                                        robot's launch file), drive it with a teleop script,
                                        record, segment, write the library and keep the log
  info L.npz                            steps, origins, swing legs, durations, terrain, features
  plot L.npz --out F.png                the paper's Fig. 7 on the hill-shaded terrain

Segmentation reads only JOINT_STATE, BODY_POSE, JOINT_COMMAND and EXECUTOR_TICK (never
SIM_STATE), so a recording made on the robot segments the same way (docs/formats.md).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from common.errors import TrajlibError

LEG_NAMES = ("front_left", "front_right", "back_left", "back_right")


def _parser() -> argparse.ArgumentParser:
    from planner.segment import MAX_GAP, SETTLE
    p = argparse.ArgumentParser(prog="trajlib library", description=__doc__.split("\n\n", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--terrain-dir", default=None, help="folder of the real boards (default $TRAJLIB_TERRAIN_DIR)")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("segment", help="cut a recording into the steps of a library")
    s.add_argument("log", type=Path, help="LCM log of the stack (trajlib record)")
    s.add_argument("--terrain", "-t", required=True, help="terrain spec the walk was recorded on")
    s.add_argument("--out", "-o", type=Path, required=True, help="library to write (.npz)")
    s.add_argument("--name", default=None, help="library name (default: the log's name)")
    s.add_argument("--max-gap-ms", type=float, default=MAX_GAP * 1e3,
                   help="drop a step with a silence in BODY_POSE or JOINT_STATE longer than this "
                        "(default %(default)g)")
    s.add_argument("--settle-ms", type=float, default=SETTLE * 1e3,
                   help="the action goes on this long after four feet are down (default %(default)g)")
    s.add_argument("--report", type=Path, default=None, help="write the segmentation report (JSON) here")

    d = sub.add_parser("demonstrate", help="record a scripted demonstration on the stack and segment it")
    d.add_argument("--terrain", "-t", required=True, help="terrain spec (the course the simulator builds)")
    d.add_argument("--script", "-s", type=Path, required=True, help="teleop script (t vx vy yaw_rate per line)")
    d.add_argument("--out", "-o", type=Path, required=True, help="library to write (.npz)")
    d.add_argument("--log", type=Path, default=None, help="where the recording goes (default: OUT with .lcmlog)")
    d.add_argument("--launch", type=Path, default=None,
                   help="launch file of the stack (default config/sim.toml; the robot PC's own file on a robot)")
    d.add_argument("--stand-timeout", type=float, default=60.0, help="s to wait for the robot to stand")

    i = sub.add_parser("info", help="print what a library holds")
    i.add_argument("library", type=Path)
    i.add_argument("--json", action="store_true", help="print as JSON")

    pl = sub.add_parser("plot", help="draw a library on its terrain (the paper's Fig. 7)")
    pl.add_argument("library", type=Path)
    pl.add_argument("--out", "-o", type=Path, required=True, help="image to write (PNG, PDF, ...)")
    pl.add_argument("--terrain", "-t", default=None, help="terrain spec (default: the library's own)")
    return p


# ---------------------------------------------------------------- info


def library_info(lib) -> dict:
    """What `trajlib library info` prints: counts, origins, legs, durations, terrain, features."""
    durations = np.array([s.duration for s in lib.steps]) if len(lib) else np.zeros(0)
    legs = Counter(LEG_NAMES[leg] for s in lib.steps for leg in s.swing_legs())
    rec = lib.meta.get("recording", {})
    return {
        "name": lib.name, "terrain": lib.terrain, "source": lib.source, "steps": len(lib),
        "origins": dict(Counter(s.origin for s in lib.steps)),
        "swing_legs": {n: legs.get(n, 0) for n in LEG_NAMES},
        "samples": int(sum(s.n for s in lib.steps)),
        "duration_s": {"mean": float(durations.mean()) if len(durations) else 0.0,
                       "min": float(durations.min()) if len(durations) else 0.0,
                       "max": float(durations.max()) if len(durations) else 0.0},
        "features": {"stored": sum(s.feature is not None for s in lib.steps),
                     "grid": (lib.feature_info or {}).get("grid"),
                     "basis": ((lib.feature_info or {}).get("basis") or {}).get("path")},
        "recording": {k: rec[k] for k in ("log", "t_first", "t_last", "truncated") if k in rec},
        "provenance": lib.meta.get("provenance", {}),
    }


def _print_info(info: dict, path: Path) -> None:
    print(f"{path}: library '{info['name']}', {info['steps']} steps ({info['samples']} samples at 100 Hz)")
    print(f"  terrain      {info['terrain'] or '(not recorded)'}")
    print(f"  source       {info['source'] or '-'}")
    print("  origins      " + (", ".join(f"{k} {v}" for k, v in info["origins"].items()) or "-"))
    print("  swing legs   " + ", ".join(f"{k} {v}" for k, v in info["swing_legs"].items()))
    d = info["duration_s"]
    print(f"  duration     mean {d['mean']:.2f} s, min {d['min']:.2f} s, max {d['max']:.2f} s")
    f = info["features"]
    grid = f["grid"]
    print(f"  features     {f['stored']} of {info['steps']} steps"
          + (f" ({grid['nx']} x {grid['ny']} at {grid['spacing']} m, basis {f['basis']})" if grid else ""))
    if info["recording"]:
        r = info["recording"]
        span = f"{r['t_last'] - r['t_first']:.1f} s" if "t_first" in r else "?"
        print(f"  recording    {r.get('log', '?')} ({span})" + (f"; truncated: {r['truncated']}" if r.get("truncated") else ""))
    for k, v in info["provenance"].items():
        print(f"  {k:<12} {v}")


# ---------------------------------------------------------------- plot


def plot_library(lib, terrain, out: Path, title: str | None = None) -> Path:
    """The paper's Fig. 7: body (black), feet (red left, green right; bright front, dark
    back), crosses at the feet at the start of every step, over the hill-shaded terrain."""
    from planner.plots import save_transfer_figure
    return save_transfer_figure(out, lib, terrain, title=title or f"{lib.name}: {len(lib)} steps on {terrain.name}")


# ---------------------------------------------------------------- demonstrate


def record_demonstration(terrain_spec: str, script, log_path: Path, launch_file: Path | None = None,
                         terrain_dir=None, stand_timeout: float = 60.0):
    """Run the stack of `launch_file` with lcm-logger on `terrain_spec`, drive it with the
    teleop `script` (list of TeleopCommand) and stop; returns the StackRun."""
    from .stack import SIM_LAUNCH, Stack
    stack = Stack(terrain_spec, log_path, terrain_dir=terrain_dir, launch_file=launch_file or SIM_LAUNCH)
    run = stack.run(script, stand_timeout=stand_timeout)
    if run.stood_after is None:
        from .runlog import read_log, summarise
        modes = []
        if Path(log_path).is_file():
            modes = summarise(read_log(log_path, ["EXECUTOR_STATUS"])).transitions[:6]
        raise TrajlibError(f"the robot did not stand within {stand_timeout:g} s; the executor's modes: "
                           + ("; ".join(f"{t} s {m}: {r}" for t, m, r in modes) or "none recorded")
                           + f"; the log is {log_path}")
    return run


# ---------------------------------------------------------------- main


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        return _run(args)
    except TrajlibError as e:
        print(f"trajlib library: {e}", file=sys.stderr)
        return 2


def _run(args) -> int:
    from common.library import Library
    from common.terrain import load_terrain
    if args.command == "info":
        lib = Library.load(args.library)
        info = library_info(lib)
        print(json.dumps(info, indent=2)) if args.json else _print_info(info, args.library)
        return 0
    if args.command == "plot":
        lib = Library.load(args.library)
        spec = args.terrain or lib.terrain
        if not spec:
            raise TrajlibError(f"{args.library}: the library does not say its terrain; give --terrain")
        plot_library(lib, load_terrain(spec, args.terrain_dir), args.out)
        print(f"wrote {args.out}")
        return 0
    from planner.demonstrate import library_from_recording
    terrain = load_terrain(args.terrain, args.terrain_dir)
    if args.command == "segment":
        lib, report = library_from_recording(args.log, terrain, args.terrain, args.out, name=args.name,
                                             max_gap=args.max_gap_ms / 1e3, settle=args.settle_ms / 1e3,
                                             provenance={"command": "trajlib library segment"})
    else:
        from .teleop import load_script
        script = load_script(args.script)
        log_path = args.log or args.out.with_suffix(".lcmlog")
        print(f"recording a demonstration on {args.terrain} ({script[-1].t:g} s of script) into {log_path}")
        record_demonstration(args.terrain, script, log_path, args.launch, args.terrain_dir, args.stand_timeout)
        lib, report = library_from_recording(
            log_path, terrain, args.terrain, args.out, name=args.out.stem,
            provenance={"command": "trajlib library demonstrate", "script": str(args.script),
                        "launch": str(args.launch or "config/sim.toml")})
        print(f"log: {log_path}")
    print(report.summary())
    if getattr(args, "report", None):
        from common.atomic import atomic_path
        with atomic_path(args.report) as tmp:
            Path(tmp).write_text(json.dumps(report.as_dict(), indent=2))
    print(f"wrote {args.out}: {len(lib)} steps")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
