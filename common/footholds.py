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
    far_radius: float = 0.0     # when the best within `radius` costs more than far_cost, the
    far_cost: float = 0.06      # search goes on out to far_radius (0: off). Off: at 5 cm the
    far_step: float = 0.01      # crawl fell sooner, legs out of reach (AC 0.82 -> 0.54 m)


def _ring(r, n):
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=-1)


_NEAR = np.concatenate([_ring(0.008, 6), _ring(0.015, 8)])
_EDGE = np.concatenate([_ring(0.02, 10), _ring(0.025, 12)])
# The foot's contact patch: the sphere rests on the highest point of the ground under it.
_PATCH = np.concatenate([_ring(0.004, 6), _ring(0.0075, 8), _ring(0.0103, 10)])
# The lower leg: a capsule of radius 1.2 cm on the foot-knee line from 6 % to 94 % of the
# way up (common/littledog.urdf: the lower_leg_col cylinder, a capsule in the simulator):
# its bottom is only 4 mm above the ground beside the foot, so a rock within a centimetre
# or two of the foot, on the knee's side, touches it.
SHIN_RADIUS = 0.012
_SHIN_S = np.array([0.06, 0.15, 0.3, 0.5, 0.75])
_SHIN_RING = np.concatenate([[[0.0, 0.0]], _ring(0.006, 6), _ring(0.011, 8)])


def terrain_height(terrain, x, y):
    if terrain is None:
        return np.zeros(np.broadcast(np.asarray(x), np.asarray(y)).shape)
    return terrain.height(x, y)


def foothold_terms(terrain, cand_xy, nominal_xy, knee_rel=None, foot_radius=0.0103) -> dict:
    """The terms foothold_costs weighs, per candidate (N, 2): slope (m/m), rough (m),
    edge (m), dist (m), shin (m of terrain into the lower leg, 0 without knee_rel), h (the
    ground the foot stands on: its resting centre less foot_radius) and h0 (the terrain
    height at the candidate point)."""
    c = np.asarray(cand_xy, float)
    x, y = c[:, 0], c[:, 1]
    n = len(c)
    d = 0.005
    # Every probe of every candidate in one height query (one query costs about as much as
    # a thousand points): centre, the four gradient probes, the near and the edge rings,
    # the contact patch, the points around the lower leg.
    offs = [np.array([[0.0, 0.0], [d, 0.0], [-d, 0.0], [0.0, d], [0.0, -d]]), _NEAR, _EDGE, _PATCH]
    if knee_rel is not None:
        kr = np.asarray(knee_rel, float)
        axis = _SHIN_S[:, None, None] * kr[:2] + _SHIN_RING[None]
        offs.append(axis.reshape(-1, 2))
    idx = np.cumsum([0] + [len(o) for o in offs])
    offs = np.concatenate(offs)
    H = terrain_height(terrain, x[:, None] + offs[:, 0], y[:, None] + offs[:, 1]).reshape(n, len(offs))
    h0 = H[:, 0]
    # Resting height of the foot sphere's centre over its patch (centre and three rings).
    patch = np.concatenate([H[:, :1], H[:, idx[3]:idx[4]]], axis=1)
    pd = np.concatenate([[0.0], np.hypot(*_PATCH.T)])
    rest = np.max(patch + np.sqrt(np.maximum(foot_radius ** 2 - pd ** 2, 0.0)), axis=1)
    h = rest - foot_radius
    slope = np.hypot(H[:, 1] - H[:, 2], H[:, 3] - H[:, 4]) / (2 * d)
    near = H[:, idx[1]:idx[2]]
    # The simulator's foot stands on 1 cm terrain columns: a spread of heights under the
    # sphere is a column edge it can roll or slip off.
    rough = np.maximum(near.max(axis=1), h0) - np.minimum(near.min(axis=1), h0)
    edge_h = H[:, idx[2]:idx[3]]
    edge = np.max(np.abs(edge_h - h[:, None]), axis=1)
    dist = np.hypot(x - nominal_xy[0], y - nominal_xy[1])
    shin = np.zeros(n)
    if knee_rel is not None:
        # The capsule's underside above each probe: terrain above it is a collision.
        ring_d = np.hypot(*_SHIN_RING.T)
        under = np.sqrt(np.maximum(SHIN_RADIUS ** 2 - ring_d ** 2, 0.0))
        pz = rest[:, None, None] + _SHIN_S[None, :, None] * kr[2] - under[None, None, :]
        pen = H[:, idx[4]:].reshape(n, len(_SHIN_S), len(_SHIN_RING)) - pz
        shin = np.clip(pen, 0.0, None).reshape(n, -1).max(axis=1)
    return dict(slope=slope, rough=rough, edge=edge, dist=dist, shin=shin, h=h, h0=h0)


def _costs(terrain, cand_xy, nominal_xy, knee_rel, foot_radius, w, ref_z):
    t = foothold_terms(terrain, cand_xy, nominal_xy, knee_rel, foot_radius)
    cost = w.slope * t["slope"] + w.roughness * t["rough"] + w.edge * t["edge"] + w.distance * t["dist"]
    if ref_z is not None:
        cost = cost + w.height * np.abs(t["h"] + foot_radius - ref_z)
    if knee_rel is not None:
        cost = cost + w.shin * t["shin"]
    return cost, t


def foothold_costs(terrain, cand_xy, nominal_xy, knee_rel=None, foot_radius=0.0103,
                   w: FootholdWeights = FootholdWeights(), ref_z=None, resting=False):
    """(cost of each candidate (N, 2), terrain height h there). knee_rel: knee minus foot
    (3,), for the lower-leg check. resting: h is the ground the foot sphere rests on (its
    centre at h + foot_radius, as select_foothold places it) instead of the height at the
    point (the footstep planner's footholds still use the point)."""
    cost, t = _costs(terrain, cand_xy, nominal_xy, knee_rel, foot_radius, w, ref_z)
    return cost, (t["h"] if resting else t["h0"])


def _disk(radius, step, inner=0.0):
    g = np.arange(-radius, radius + 1e-9, step)
    gx, gy = np.meshgrid(g, g)
    r2 = gx ** 2 + gy ** 2
    keep = (r2 <= radius ** 2 + 1e-12) & (r2 > inner ** 2 + 1e-12 if inner > 0 else True)
    return np.stack([gx[keep], gy[keep]], axis=-1)


def select_foothold(terrain, nominal_xy, knee_rel=None, foot_radius=0.0103,
                    w: FootholdWeights = FootholdWeights(), ref_z=None) -> np.ndarray:
    """The best foothold (x, y, z of the foot centre resting there) within w.radius of
    nominal_xy, or, when nothing there costs less than w.far_cost, within w.far_radius;
    ref_z: height of the foot centres of the stance (for the height cost)."""
    nominal_xy = np.asarray(nominal_xy, float)[:2]
    if terrain is None:
        return np.array([nominal_xy[0], nominal_xy[1], foot_radius])

    def best(offsets):
        cand = offsets + nominal_xy
        inside = terrain.contains(cand[:, 0], cand[:, 1])
        if inside.any():
            cand = cand[inside]
        cost, h = foothold_costs(terrain, cand, nominal_xy, knee_rel, foot_radius, w, ref_z, resting=True)
        k = int(np.argmin(cost))
        return float(cost[k]), np.array([cand[k, 0], cand[k, 1], h[k] + foot_radius])

    c, xyz = best(_disk(w.radius, w.step))
    if w.far_radius > w.radius and w.far_cost > 0 and c > w.far_cost:
        c2, xyz2 = best(_disk(w.far_radius, w.far_step, inner=w.radius))
        if c2 < c:
            xyz = xyz2
    return xyz
