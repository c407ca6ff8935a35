"""Figures that several packages draw: terrain height maps and traces over them.

Functions draw on a matplotlib Axes given to them and never pick a backend or show a
window, so the same code serves the command line (Agg, PNG files) and notebooks.
matplotlib is imported inside the functions, so importing this module stays cheap.
"""

from __future__ import annotations

import numpy as np

#: Leg colours of the paper's figures (Figs. 7 to 9), in leg order: red left, green right;
#: bright front, dark back.
LEG_COLOURS = ("#ff2020", "#20e020", "#8b0000", "#006400")


def plot_heightmap(ax, hm, cmap="terrain", colorbar=True):
    """Draw `hm` (a HeightMap) on `ax` as a hill-shaded image coloured by height.

    Shading brings out rock edges that colour alone hides. Returns the ScalarMappable
    that carries the colour scale (height in metres), with a colorbar beside `ax`
    unless `colorbar=False`.
    """
    import matplotlib
    from matplotlib import cm, colors

    z = hm.z
    lo, hi = float(z.min()), float(z.max())
    if hi - lo < 1e-6:  # a flat board: keep a visible scale instead of a zero-width one
        lo, hi = lo - 0.005, hi + 0.005
    norm = colors.Normalize(vmin=lo, vmax=hi)
    cmap = matplotlib.colormaps[cmap] if isinstance(cmap, str) else cmap
    dx, dy = hm.resolution
    light = colors.LightSource(azdeg=315, altdeg=45)
    # vert_exag > 1 because board relief (centimetres) is small against its size.
    rgb = light.shade(z, cmap=cmap, norm=norm, blend_mode="soft", vert_exag=3.0, dx=dx, dy=dy)
    xmin, xmax, ymin, ymax = hm.extent
    ax.imshow(rgb, origin="lower", extent=(xmin, xmax, ymin, ymax), interpolation="nearest")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal")
    if hm.name:
        ax.set_title(hm.name)
    mappable = cm.ScalarMappable(norm=norm, cmap=cmap)
    mappable.set_array(np.asarray([lo, hi]))
    if colorbar:
        ax.figure.colorbar(mappable, ax=ax, label="height [m]", shrink=0.8)
    return mappable


def plot_walk(ax, hm, body, feet, step_feet=None, title=None):
    """Body trace (black) and foot traces (per leg) over the height map, crosses where all
    four feet were down at the start of a step, as in the paper's Fig. 7."""
    plot_heightmap(ax, hm)
    if feet is not None and len(feet):
        for leg in range(4):
            ax.plot(feet[:, leg, 0], feet[:, leg, 1], "-", color=LEG_COLOURS[leg], lw=0.8)
    if step_feet is not None and len(step_feet):
        for leg in range(4):
            ax.plot(step_feet[:, leg, 0], step_feet[:, leg, 1], "x", color=LEG_COLOURS[leg], ms=4)
    if body is not None and len(body):
        ax.plot(body[:, 0], body[:, 1], "k-", lw=1.5)
    if title:
        ax.set_title(title)
