"""`trajlib terrain`: generate, inspect, compose and plot terrain height maps.

Terrain specs are those of `common.terrain.load_terrain` (see docs/terrain.md): a file,
a project board name (`rocks1`), `real:<NAME>` (a real LittleDog board from
--terrain-dir or $TRAJLIB_TERRAIN_DIR), or a comma-separated course such as
`flat,rocks1,real:C@90`.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

from common import terrain
from common.atomic import atomic_path
from common.errors import TrajlibError

log = logging.getLogger(__name__)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="trajlib terrain",
        description=__doc__.split("\n\n", 1)[1] if "\n\n" in __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--terrain-dir", type=Path, default=None,
                   help="directory of real boards board_<NAME>.npz (default $TRAJLIB_TERRAIN_DIR)")
    p.add_argument("-v", "--verbose", action="store_true", help="log progress")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    g = sub.add_parser("generate", help="write the project's generated boards (data/boards)")
    g.add_argument("outdir", type=Path, help="output directory, e.g. data/boards")
    g.add_argument("--resolution", type=float, default=terrain.DEFAULT_RESOLUTION,
                   help="grid spacing in metres (default %(default)s)")

    i = sub.add_parser("info", help="print extent, resolution and height statistics")
    i.add_argument("spec", help="terrain spec")

    c = sub.add_parser("compose", help="resolve a spec (usually a course) and save it as .npz")
    c.add_argument("spec", help="terrain spec, e.g. flat,rocks1,real:B@90")
    c.add_argument("--out", type=Path, required=True, help="output .npz file")
    c.add_argument("--resolution", type=float, default=None,
                   help="grid spacing in metres (default: the finest board's)")
    c.add_argument("--gap", type=float, default=0.0, help="floor between boards, metres (default %(default)s)")
    c.add_argument("--float32", action="store_true", help="store float32 (half the size)")

    pl = sub.add_parser("plot", help="draw a shaded height map with a colour bar to an image")
    pl.add_argument("spec", help="terrain spec")
    pl.add_argument("--out", type=Path, required=True, help="output image, e.g. terrain.png")
    pl.add_argument("--dpi", type=int, default=120, help="image resolution (default %(default)s)")
    return p


def _info_lines(hm: terrain.HeightMap) -> list[str]:
    xmin, xmax, ymin, ymax = hm.extent
    dx, dy = hm.resolution
    z = hm.z
    lines = [
        f"name:        {hm.name}",
        f"grid:        {hm.shape[1]} x {hm.shape[0]} (nx x ny)",
        f"x:           {xmin:.4f} .. {xmax:.4f} m ({xmax - xmin:.4f} m)",
        f"y:           {ymin:.4f} .. {ymax:.4f} m ({ymax - ymin:.4f} m)",
        f"resolution:  {dx * 1000:.3f} x {dy * 1000:.3f} mm",
        f"z:           {z.min():.4f} .. {z.max():.4f} m, mean {z.mean():.4f} m, std {z.std():.4f} m",
    ]
    for part in hm.meta.get("parts", []):
        lines.append(f"part:        {part['name']:<12} rotation {part['rotation']:>4g} deg, "
                     f"x {part['x0']:.4f} .. {part['x1']:.4f} m")
    return lines


def _plot(hm: terrain.HeightMap, out: Path, dpi: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from common.plots import plot_heightmap

    xmin, xmax, ymin, ymax = hm.extent
    aspect = (xmax - xmin) / (ymax - ymin)
    fig, ax = plt.subplots(figsize=(min(2.0 + 3.5 * aspect, 18.0), 4.0), layout="constrained")
    try:
        plot_heightmap(ax, hm)
        with atomic_path(out) as tmp:
            fig.savefig(tmp, dpi=dpi)
    finally:
        plt.close(fig)


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        if args.command == "generate":
            for path in terrain.generate_shipped_boards(args.outdir, resolution=args.resolution):
                print(path)
        elif args.command == "info":
            hm = terrain.load_terrain(args.spec, terrain_dir=args.terrain_dir)
            print("\n".join(_info_lines(hm)))
        elif args.command == "compose":
            hm = terrain.load_terrain(args.spec, terrain_dir=args.terrain_dir,
                                      resolution=args.resolution, gap=args.gap)
            hm.save(args.out, dtype=np.float32 if args.float32 else np.float64)
            print(f"{args.out}: {hm.shape[1]} x {hm.shape[0]}, extent {hm.extent}")
        elif args.command == "plot":
            hm = terrain.load_terrain(args.spec, terrain_dir=args.terrain_dir)
            _plot(hm, args.out, args.dpi)
            print(args.out)
    except TrajlibError as e:
        print(f"trajlib terrain: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
