"""`trajlib record`: record LCM traffic with lcm-logger (the LCM project's own recorder).

This replaces itself with lcm-logger (exec), so that a launcher's or a terminal's signals
reach the recorder directly and it closes its file cleanly on SIGINT. Replay with
`lcm-logplayer FILE` (same LCM URL), or read the file with `lcm.EventLog`.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path

from common.bus import lcm_url
from common.rate import add_rt_priority_option, set_realtime


def lcm_tool(name: str) -> str:
    """The LCM program `name` (lcm-logger, lcm-logplayer) itself: the binary the lcm wheel
    ships (lcm.LCM_BIN_DIR), not the pip script of the same name beside sys.executable,
    which runs it as a child and so stands between the program and the signals sent to it
    (a SIGINT the script ignored left the logger recording, orphaned); else on PATH."""
    import lcm
    exe = Path(getattr(lcm, "LCM_BIN_DIR", "")) / name
    if exe.is_file() and os.access(exe, os.X_OK):
        return str(exe.resolve())
    return shutil.which(name) or name


def logger_executable() -> str:
    return lcm_tool("lcm-logger")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="trajlib record", description=
                                 "Record every LCM channel (or those matching --channels) to an "
                                 "LCM log file with lcm-logger. Stop with Ctrl-C (SIGINT).")
    ap.add_argument("out", help="log file to write (its folder is created)")
    ap.add_argument("--channels", default=None, help="regular expression of channels to record")
    ap.add_argument("--force", action="store_true", help="overwrite an existing file")
    add_rt_priority_option(ap, "starve the recorder while it drains the bus (lcm-logger keeps "
                               "30 messages per subscription; a longer stall loses the rest)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    if out.exists() and not args.force:
        print(f"trajlib record: {out} exists (use --force to overwrite)", file=sys.stderr)
        return 2
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [logger_executable(), "--quiet"]
    if args.force:
        cmd.append("--force")
    if args.channels:
        cmd += ["--channel", args.channels]
    cmd += ["--lcm-url", lcm_url()]          # the same URL (and receive buffer) as every Bus
    cmd.append(str(out))
    set_realtime(args.rt_priority)           # kept across exec: lcm-logger runs under it
    os.execv(cmd[0], cmd)


if __name__ == "__main__":
    raise SystemExit(main())
