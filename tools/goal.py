"""`trajlib goal X Y [--tolerance M]`: send one GOAL to the planner process.

With --wait it then follows PLANNER_STATUS until the plan of this goal is done or failed
and prints the outcome (exit 0 when done, 1 when failed or nothing answered in time).
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from common.bus import Bus, now_utime
from common.validate import validate_goal
from lcmtypes import goal_t, planner_status_t

DEFAULT_TOLERANCE = 0.05


def goal_message(x: float, y: float, tolerance: float = DEFAULT_TOLERANCE, yaw: float = 0.0) -> goal_t:
    m = goal_t()
    m.utime = now_utime()
    m.pos = [float(x), float(y), 0.0]
    m.yaw = float(yaw)
    m.tolerance = float(tolerance)
    return m


def is_about(status, goal: goal_t) -> bool:
    """PLANNER_STATUS `status` was sent after `goal` and is about it."""
    return (status.utime >= goal.utime and abs(status.goal[0] - goal.pos[0]) < 1e-9
            and abs(status.goal[1] - goal.pos[1]) < 1e-9)


def answers(status, goal: goal_t) -> bool:
    """`status` is the planner's final word (done or failed) on `goal`."""
    return is_about(status, goal) and status.state in (planner_status_t.STATE_DONE, planner_status_t.STATE_FAILED)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="trajlib goal", description="Send a GOAL (world frame) to the planner "
                                 "process (trajlib planner serve). LCM URL from LCM_DEFAULT_URL.")
    ap.add_argument("x", type=float)
    ap.add_argument("y", type=float)
    ap.add_argument("--tolerance", type=float, default=DEFAULT_TOLERANCE, help="goal radius, m (default %(default)s)")
    ap.add_argument("--wait", type=float, default=0.0, metavar="S",
                    help="follow PLANNER_STATUS for up to S seconds and print the outcome")
    args = ap.parse_args(argv)
    msg = goal_message(args.x, args.y, args.tolerance)
    why = validate_goal(msg)
    if why is not None or not math.isfinite(args.wait) or args.wait < 0:
        print(f"trajlib goal: {why or f'--wait {args.wait}: must be a number >= 0'}", file=sys.stderr)
        return 2
    bus = Bus()
    seen = []
    if args.wait:
        bus.subscribe("PLANNER_STATUS", planner_status_t, lambda m, _c: seen.append(m))
        bus.start()
    bus.publish("GOAL", msg)
    print(f"GOAL ({args.x:.3f}, {args.y:.3f}) within {args.tolerance:.3f} m sent")
    if not args.wait:
        bus.close()
        return 0
    end = time.monotonic() + args.wait
    sent = time.monotonic()
    try:
        while time.monotonic() < end:
            time.sleep(0.05)
            fresh = [m for m in seen if is_about(m, msg)]
            last = fresh[-1] if fresh else None
            if last is not None and answers(last, msg):
                print(f"planner: {last.state_name}: {last.reason} (plan {last.plan_id}, {last.steps} steps, "
                      f"{last.library_steps} from the library, {last.planned_steps} planned; "
                      f"{time.monotonic() - sent:.1f} s)")
                return 0 if last.state == planner_status_t.STATE_DONE else 1
        print(f"trajlib goal: no outcome from the planner within {args.wait:g} s", file=sys.stderr)
        return 1
    finally:
        bus.close()


if __name__ == "__main__":
    raise SystemExit(main())
