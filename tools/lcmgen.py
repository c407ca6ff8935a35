"""Regenerate the Python of lcmtypes/*.lcm with lcm-gen (`make lcmtypes`).

`generate(src_dir, out_dir)` writes the package `lcmtypes` under out_dir; the freshness test
generates into a temporary folder and compares with what is committed.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path


def lcm_gen_executable() -> str:
    exe = Path(sys.executable).with_name("lcm-gen")
    if exe.exists():
        return str(exe)
    found = shutil.which("lcm-gen")
    if not found:
        raise SystemExit("lcm-gen not found: it comes with the lcm package (make venv)")
    return found


def generate(src_dir: Path, out_dir: Path) -> list[Path]:
    """Run lcm-gen --python on every .lcm in src_dir, output package under out_dir."""
    src_dir, out_dir = Path(src_dir), Path(out_dir)
    pkg = out_dir / "lcmtypes"
    pkg.mkdir(parents=True, exist_ok=True)
    # lcm-gen appends to __init__.py; start it empty so the result depends only on the sources.
    for old in list(pkg.glob("*_t.py")) + [pkg / "__init__.py"]:
        old.unlink(missing_ok=True)
    sources = sorted(src_dir.glob("*.lcm"))
    subprocess.run([lcm_gen_executable(), "--python", "--ppath", str(out_dir), *map(str, sources)],
                   check=True)
    return sorted(pkg.glob("*.py"))


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    src = Path(argv[0]) if argv else Path(__file__).resolve().parents[1] / "lcmtypes"
    files = generate(src, src.parent)
    print(f"generated {len(files)} files in {src}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
