"""`trajlib`: one console script, a subcommand per process and tool.

Each subcommand is a module with `main(argv) -> int`, imported only when it runs, so that
`trajlib --help` is instant and one broken tool does not take the others down.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys

# name -> (module, one-line help). Listed in --help only when the module is present.
COMMANDS = {
    "sim": ("sim_bridge.__main__", "MuJoCo simulator bridge: robot over CAN, mocap over MAVLink"),
    "driver": ("robot_driver.__main__", "robot driver: JOINT_COMMAND -> MIT-mode CAN actuators"),
    "can": ("robot_driver.can_tools", "CAN tools: monitor a bus live, decode log files"),
    "mocap": ("mocap_bridge.__main__", "motion-capture bridge: poses -> BODY_POSE (and calibrate)"),
    "executor": ("executor.__main__", "100 Hz executor: stand up, crawl under teleoperation, safety stops"),
    "planner": ("planner.__main__", "planner: transfer libraries, search to a goal (plan), the LCM process (serve)"),
    "goal": ("tools.goal", "send a GOAL to the planner process"),
    "teleop": ("tools.teleop", "teleoperation: joystick or scripted TELEOP messages"),
    "launch": ("tools.launch", "start, watch and stop a set of processes from a launch file"),
    "record": ("tools.record", "record LCM traffic with lcm-logger"),
    "library": ("tools.library_tool", "step libraries: segment recordings, demonstrate, info, plot"),
    "terrain": ("tools.terrain_tool", "terrain boards: generate, inspect, compose, plot"),
    "model": ("common.__main__", "the robot model: masses, limits, standing pose, foot positions"),
    "faults": ("tools.faults", "fault injection into the running stack on the simulator: the fault table"),
    "eval": ("tools.eval", "evaluate policies (library, footsteps, teleop, global) on courses: the table"),
    "replay": ("tools.replay", "replay a recorded run through the executor core: the same commands?"),
    "demo": ("tools.demo", "the main job: run the story on the simulator, write log and figures"),
    "bench": ("benchmarks.__main__", "benchmarks that print tables (speed, latency, timing)"),
}


def available() -> dict:
    out = {}
    for name, (mod, text) in COMMANDS.items():
        try:
            if importlib.util.find_spec(mod) is not None:
                out[name] = (mod, text)
        except ModuleNotFoundError:
            pass
    return out


def usage(cmds: dict) -> str:
    width = max(len(n) for n in cmds)
    lines = ["usage: trajlib <command> [options]   (trajlib <command> --help for more)", "",
             "trajlib: LittleDog trajectory-library stack (LCM processes, MuJoCo simulator).", "",
             "commands:"]
    lines += [f"  {n:<{width}}  {t}" for n, (_, t) in cmds.items()]
    from common.bus import DEFAULT_URL
    from common.terrain.registry import TERRAIN_DIR_ENV
    lines += ["", f"environment: LCM_DEFAULT_URL (default {DEFAULT_URL}), "
              f"{TERRAIN_DIR_ENV} (real LittleDog boards)"]
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    cmds = available()
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage(cmds))
        return 0
    name, rest = argv[0], argv[1:]
    if name not in cmds:
        print(f"trajlib: unknown command {name!r}\n\n{usage(cmds)}", file=sys.stderr)
        return 2
    from common.logs import setup_logging
    setup_logging()
    module = importlib.import_module(cmds[name][0])
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
