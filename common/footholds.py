"""Foothold choice on the terrain map: the best nearby cell around a nominal foothold.

Scores every cell within a radius of the nominal foothold by slope, roughness, nearness to
an edge, distance from the nominal point and a check that the lower leg clears the
terrain, and returns the cheapest. All of it is vectorised queries of the HeightMap.
The crawl (executor) chooses its footholds with it and the footstep planner (planner) scores
its candidate footholds with it, so both judge the ground alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FootholdWeights:
    radius: float = 0.03        # search radius around the nominal foothold, m
    step: float = 0.005         # grid of candidates, m
    slope: float = 0.08         # cost per unit gradient (m/m)
    roughness: float = 4.0      # cost per metre of height spread within 1.5 cm
    edge: float = 3.0           # cost per metre of the largest drop within 2.5 cm
    distance: float = 0.6       # cost per metre away from the nominal point
    shin: float = 10.0          # cost per metre the terrain rises into the lower leg
    height: float = 0.0         # cost per metre above or below the other feet (ref_z); off:
                                # against out-of-reach holes it made the crawl fall sooner


def _ring(r, n):
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=-1)


_NEAR = np.concatenate([_ring(0.008, 6), _ring(0.015, 8)])
_EDGE = np.concatenate([_ring(0.02, 10), _ring(0.025, 12)])


def terrain_height(terrain, x, y):
    if terrain is None:
        return np.zeros(np.broadcast(np.asarray(x), np.asarray(y)).shape)
    return terrain.height(x, y)


def foothold_costs(terrain, cand_xy, nominal_xy, knee_rel=None, foot_radius=0.0103,
                   w: FootholdWeights = FootholdWeights(), ref_z=None):
    """Cost of each candidate (N, 2). knee_rel: knee minus foot (3,), for the shin check."""
    c = np.asarray(cand_xy, float)
    x, y = c[:, 0], c[:, 1]
    n = len(c)
    d = 0.005
    # Every probe of every candidate in one height query (one query costs about as much as
    # a thousand points): centre, the four gradient probes, the near and the edge rings,
    # the points along the lower leg.
    offs = np.concatenate([[[0.0, 0.0], [d, 0.0], [-d, 0.0], [0.0, d], [0.0, -d]], _NEAR, _EDGE])
    s = np.linspace(0.25, 1.0, 4)
    if knee_rel is not None:
        offs = np.concatenate([offs, s[:, None] * np.asarray(knee_rel, float)[:2]])
    H = terrain_height(terrain, x[:, None] + offs[:, 0], y[:, None] + offs[:, 1]).reshape(n, len(offs))
    h = H[:, 0]
    slope = np.hypot(H[:, 1] - H[:, 2], H[:, 3] - H[:, 4]) / (2 * d)
    i0, i1 = 5, 5 + len(_NEAR)
    near = H[:, i0:i1]
    # The simulator's foot stands on 1 cm terrain columns: a spread of heights under the
    # sphere is a column edge it can roll or slip off.
    rough = np.maximum(near.max(axis=1), h) - np.minimum(near.min(axis=1), h)
    edge_h = H[:, i1:i1 + len(_EDGE)]
    edge = np.max(np.abs(edge_h - h[:, None]), axis=1)
    dist = np.hypot(x - nominal_xy[0], y - nominal_xy[1])
    cost = w.slope * slope + w.roughness * rough + w.edge * edge + w.distance * dist
    if ref_z is not None:
        cost = cost + w.height * np.abs(h + foot_radius - ref_z)
    if knee_rel is not None:
        # Points along the lower leg from the foot to the knee: terrain above them (less the
        # capsule radius) is a collision.
        pz = (h + foot_radius)[:, None] + s * knee_rel[2]
        pen = H[:, i1 + len(_EDGE):] - (pz - 0.012)
        cost = cost + w.shin * np.clip(pen, 0.0, None).max(axis=1)
    return cost, h


def select_foothold(terrain, nominal_xy, knee_rel=None, foot_radius=0.0103,
                    w: FootholdWeights = FootholdWeights(), ref_z=None) -> np.ndarray:
    """The best foothold (x, y, z of the foot centre) within w.radius of nominal_xy;
    ref_z: height of the foot centres of the stance (for the height cost)."""
    nominal_xy = np.asarray(nominal_xy, float)[:2]
    if terrain is None:
        return np.array([nominal_xy[0], nominal_xy[1], foot_radius])
    g = np.arange(-w.radius, w.radius + 1e-9, w.step)
    gx, gy = np.meshgrid(g, g)
    keep = gx ** 2 + gy ** 2 <= w.radius ** 2 + 1e-12
    cand = np.stack([gx[keep], gy[keep]], axis=-1) + nominal_xy
    inside = terrain.contains(cand[:, 0], cand[:, 1])
    if inside.any():
        cand = cand[inside]
    cost, h = foothold_costs(terrain, cand, nominal_xy, knee_rel, foot_radius, w, ref_z)
    k = int(np.argmin(cost))
    return np.array([cand[k, 0], cand[k, 1], h[k] + foot_radius])
