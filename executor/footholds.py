"""Foothold choice on the terrain map: the best nearby cell around a nominal foothold.

Scores every cell within a radius of the nominal foothold by slope, roughness, nearness to
an edge, distance from the nominal point and a check that the lower leg clears the
terrain, and returns the cheapest. All of it is vectorised queries of the HeightMap.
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
                   w: FootholdWeights = FootholdWeights()):
    """Cost of each candidate (N, 2). knee_rel: knee minus foot (3,), for the shin check."""
    c = np.asarray(cand_xy, float)
    x, y = c[:, 0], c[:, 1]
    h = terrain_height(terrain, x, y)
    d = 0.005
    gx = (terrain_height(terrain, x + d, y) - terrain_height(terrain, x - d, y)) / (2 * d)
    gy = (terrain_height(terrain, x, y + d) - terrain_height(terrain, x, y - d)) / (2 * d)
    slope = np.hypot(gx, gy)
    near = terrain_height(terrain, x[:, None] + _NEAR[:, 0], y[:, None] + _NEAR[:, 1])
    rough = near.max(axis=1) - near.min(axis=1)
    edge_h = terrain_height(terrain, x[:, None] + _EDGE[:, 0], y[:, None] + _EDGE[:, 1])
    edge = np.max(np.abs(edge_h - h[:, None]), axis=1)
    dist = np.hypot(x - nominal_xy[0], y - nominal_xy[1])
    cost = w.slope * slope + w.roughness * rough + w.edge * edge + w.distance * dist
    if knee_rel is not None:
        # Points along the lower leg from the foot to the knee: terrain above them (less the
        # capsule radius) is a collision.
        s = np.linspace(0.25, 1.0, 4)
        px = x[:, None] + s * knee_rel[0]
        py = y[:, None] + s * knee_rel[1]
        pz = (h + foot_radius)[:, None] + s * knee_rel[2]
        pen = terrain_height(terrain, px, py) - (pz - 0.012)
        cost = cost + w.shin * np.clip(pen, 0.0, None).max(axis=1)
    return cost, h


def select_foothold(terrain, nominal_xy, knee_rel=None, foot_radius=0.0103,
                    w: FootholdWeights = FootholdWeights()) -> np.ndarray:
    """The best foothold (x, y, z of the foot centre) within w.radius of nominal_xy."""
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
    cost, h = foothold_costs(terrain, cand, nominal_xy, knee_rel, foot_radius, w)
    k = int(np.argmin(cost))
    return np.array([cand[k, 0], cand[k, 1], h[k] + foot_radius])
