"""`trajlib bench [NAME ...]` / `python -m benchmarks`: run the benchmarks and print their tables.

Each benchmarks/bench_<name>.py has `main(argv) -> int` and prints its own table. Timing
lives here, not in tests: the machines are shared and noisy.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent


def names() -> list[str]:
    return sorted(m.name[len("bench_"):] for m in pkgutil.iter_modules([str(PACKAGE_DIR)])
                  if m.name.startswith("bench_"))


def main(argv=None) -> int:
    available = names()
    ap = argparse.ArgumentParser(prog="trajlib bench", description="Run benchmarks and print tables. "
                                 f"Available: {', '.join(available) or 'none'}.")
    ap.add_argument("names", nargs="*", help="which benchmarks (default: all)")
    ap.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    args, rest = ap.parse_known_args(argv)
    if args.list:
        print("\n".join(available))
        return 0
    unknown = [n for n in args.names if n not in available]
    if unknown:
        print(f"trajlib bench: no benchmark {unknown[0]!r}; available: {available}", file=sys.stderr)
        return 2
    status = 0
    for name in args.names or available:
        print(f"\n== {name} ==", flush=True)
        mod = importlib.import_module(f"benchmarks.bench_{name}")
        status |= int(mod.main(rest) or 0)
    return status


if __name__ == "__main__":
    raise SystemExit(main())
