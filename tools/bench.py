"""`trajlib bench [NAME ...]`: run the benchmarks in benchmarks/ and print their tables.

Each benchmarks/bench_<name>.py has `main(argv) -> int` and prints its own table. Timing
lives here, not in tests: the machines are shared and noisy.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

import benchmarks


def names() -> list[str]:
    return sorted(m.name[len("bench_"):] for m in pkgutil.iter_modules(benchmarks.__path__)
                  if m.name.startswith("bench_"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="trajlib bench", description="Run benchmarks and print tables. "
                                 f"Available: {', '.join(names()) or 'none'}.")
    ap.add_argument("names", nargs="*", help="which benchmarks (default: all)")
    ap.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    args, rest = ap.parse_known_args(argv)
    if args.list:
        print("\n".join(names()))
        return 0
    status = 0
    for name in args.names or names():
        if name not in names():
            print(f"trajlib bench: no benchmark {name!r}; available: {names()}", file=sys.stderr)
            return 2
        print(f"\n== {name} ==", flush=True)
        mod = importlib.import_module(f"benchmarks.bench_{name}")
        status |= int(mod.main(rest) or 0)
    return status


if __name__ == "__main__":
    raise SystemExit(main())
