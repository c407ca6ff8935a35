"""`trajlib launch FILE`: start a set of processes from a TOML launch file, prefix and collect
their output, restart or stop them by policy, and stop them all cleanly.

This is the command (argv and the launcher's own signals). The launch-file parser is
tools/launchfile.py, the supervisor that runs the processes tools/supervisor.py; their
public names are re-exported here. The file format and the behaviour are in docs/launch.md.
"""

from __future__ import annotations

import argparse
import logging
import math
import shlex
import signal
import sys
from pathlib import Path
from typing import Sequence

from common.errors import ConfigError

from .launchfile import LaunchSpec, ProcessSpec, check_launch, load_launch_file, parse_launch
from .supervisor import Launcher

__all__ = ["LaunchSpec", "ProcessSpec", "Launcher", "build_parser", "check_launch", "load_launch_file",
           "main", "parse_launch"]

log = logging.getLogger("tools.launch")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="trajlib launch",
        description=(
            "Start the processes of a launch file (TOML, see docs/launch.md), print their "
            "output as '[name] line', restart or stop them by policy, and stop them all "
            "cleanly on Ctrl-C, SIGTERM, when a required process exits or after --duration. "
            "Exit status: 0 stopped on request with no failure, 1 a process failed, "
            "2 configuration error."
        ),
    )
    parser.add_argument("file", type=Path, help="launch file, e.g. config/example_launch.toml")
    parser.add_argument("--env", action="append", default=[], metavar="KEY=VALUE",
                        help="add to every process's environment (wins over the file); repeatable")
    parser.add_argument("--only", action="append", default=[], metavar="NAME",
                        help="start only this process; repeatable")
    parser.add_argument("--duration", type=float, metavar="SECONDS",
                        help="stop everything cleanly after this long")
    parser.add_argument("--check", action="store_true",
                        help="validate the file, print what would start, and exit")
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="launcher's own messages: warnings and errors only")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, or a usage error argparse already printed
        return e.code if isinstance(e.code, int) else 2
    if not logging.getLogger().handlers:  # `trajlib` sets logging up; `python -m` does not
        logging.basicConfig(level=logging.INFO, format="[launch] %(message)s", stream=sys.stderr)
    if args.quiet:
        log.setLevel(logging.WARNING)
    try:
        extra_env = {}
        for item in args.env:
            key, sep, value = item.partition("=")
            if not sep or not key:
                raise ConfigError(f"--env {item!r}: write KEY=VALUE")
            extra_env[key] = value
        if args.duration is not None and not (math.isfinite(args.duration) and args.duration >= 0):
            raise ConfigError(f"--duration {args.duration}: must be a number of seconds >= 0")
        spec = load_launch_file(args.file, extra_env=extra_env)
        if args.only:
            spec = spec.only(args.only)
        check_launch(spec)
        if args.check:
            for proc in spec.processes:
                flags = "required" if proc.required else "optional"
                print(f"{proc.name} ({flags}, restart {proc.restart}, in {proc.cwd}): "
                      f"{shlex.join(proc.command)}")
            return 0
        launcher = Launcher(spec)

        def on_signal(signum, _frame):
            launcher.stop(f"received {signal.Signals(signum).name}")

        handled = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
        previous = {sig: signal.signal(sig, on_signal) for sig in handled}
        try:
            return launcher.run(duration=args.duration)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    except ConfigError as e:
        print(f"trajlib launch: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
