"""Foothold scoring (common/footholds.py): what the foot really stands on, the lower leg
against the terrain beside the foot, and the wider search when nothing near is good."""

import numpy as np

from common.footholds import FootholdWeights, foothold_costs, foothold_terms, select_foothold
from common.terrain import HeightMap

R = 0.0103                                     # foot radius
KNEE_BEHIND = np.array([-0.042, -0.015, 0.088])   # a front leg's knee minus foot (world)


def _map(fn, size=0.4, res=0.002):
    x = np.arange(0.0, size + 1e-9, res)
    y = np.arange(0.0, size + 1e-9, res)
    X, Y = np.meshgrid(x, y)
    return HeightMap(x, y, fn(X, Y), "test")


def _rest_brute(hm, x, y):
    """The sphere's resting centre height, from a dense disk of probes."""
    g = np.linspace(-R, R, 41)
    dx, dy = np.meshgrid(g, g)
    k = dx ** 2 + dy ** 2 <= R ** 2
    dx, dy = dx[k], dy[k]
    return float(np.max(hm.height(x + dx, y + dy) + np.sqrt(np.maximum(R ** 2 - dx ** 2 - dy ** 2, 0.0))))


def test_flat_ground_keeps_the_nominal_foothold():
    hm = _map(lambda X, Y: np.zeros_like(X))
    p = select_foothold(hm, (0.2, 0.2), KNEE_BEHIND, R)
    assert np.allclose(p, [0.2, 0.2, R], atol=1e-9)
    t = foothold_terms(hm, np.array([[0.2, 0.2]]), (0.2, 0.2), KNEE_BEHIND, R)
    assert t["shin"][0] == 0.0 and t["rough"][0] == 0.0


def test_foothold_height_is_where_the_sphere_rests_not_the_centre_point():
    # A 1.5 cm peg 8 mm from the candidate: the sphere lands on the peg's edge, well above
    # the terrain under its centre (the old centre-point height made the foot touch down
    # early and the body sit low).
    hm = _map(lambda X, Y: np.where(np.hypot(X - 0.208, Y - 0.2) < 0.004, 0.015, 0.0))
    cand = np.array([[0.2, 0.2], [0.19, 0.2], [0.2, 0.215]])
    _, h = foothold_costs(hm, cand, (0.2, 0.2), None, R, resting=True)
    for (x, y), hk in zip(cand, h):
        assert abs(hk + R - _rest_brute(hm, x, y)) < 1.5e-3
    assert h[0] > 0.005                      # on the peg's shoulder
    assert abs(h[1]) < 1e-9 and abs(h[2]) < 1e-9   # far enough from it: on the floor
    # select_foothold places the foot there; the point height stays what foothold_costs
    # gives by default (the footstep planner's footholds).
    assert select_foothold(hm, (0.2, 0.2), None, R, FootholdWeights(radius=0.0))[2] == \
        __import__("pytest").approx(h[0] + R)
    assert foothold_costs(hm, cand[:1], (0.2, 0.2), None, R)[1][0] == 0.0


def test_lower_leg_hits_a_ledge_on_the_knee_side_only():
    # A 2 cm ledge 1.2 cm from the foot: the lower leg's capsule (radius 1.2 cm) comes
    # within 4 mm of the ground beside the foot, so the ledge touches it when the knee
    # leans over the ledge, and not when the knee leans away.
    ledge = 0.2 - 0.012
    behind = _map(lambda X, Y: np.where(X < ledge, 0.02, 0.0))          # ledge at -x
    ahead = _map(lambda X, Y: np.where(X > 0.4 - ledge, 0.02, 0.0))     # ledge at +x
    c = np.array([[0.2, 0.2]])
    c2 = np.array([[0.4 - 0.2, 0.2]])
    assert foothold_terms(behind, c, c[0], KNEE_BEHIND, R)["shin"][0] > 0.003
    assert foothold_terms(ahead, c2, c2[0], KNEE_BEHIND, R)["shin"][0] == 0.0
    # ... and the foothold moves away from the ledge.
    p = select_foothold(behind, (0.2, 0.2), KNEE_BEHIND, R)
    assert p[0] - ledge > 0.016


def test_search_goes_further_when_nothing_near_is_good():
    # Columns of 1 cm alternating 0 and 1.5 cm within 4.5 cm of the nominal point, flat
    # beyond: nothing within the 3 cm radius is good, the flat ring outside is.
    def fn(X, Y):
        checker = ((np.floor(X / 0.01) + np.floor(Y / 0.01)) % 2) * 0.015
        return np.where(np.hypot(X - 0.2, Y - 0.2) < 0.045, checker, 0.0)
    hm = _map(fn, res=0.001)
    near_only = select_foothold(hm, (0.2, 0.2), None, R)                  # off by default
    wide = select_foothold(hm, (0.2, 0.2), None, R, FootholdWeights(far_radius=0.05))
    assert np.hypot(*(near_only[:2] - 0.2)) <= 0.03 + 1e-9
    d = np.hypot(*(wide[:2] - 0.2))
    assert 0.03 < d <= 0.05 + 1e-9
    cn, _ = foothold_costs(hm, near_only[None, :2], (0.2, 0.2), None, R)
    cw, _ = foothold_costs(hm, wide[None, :2], (0.2, 0.2), None, R)
    assert cw[0] < cn[0]


def test_good_ground_nearby_is_not_traded_for_far_ground():
    # One flat nominal spot: the wide search must not even be needed.
    hm = _map(lambda X, Y: np.where(np.hypot(X - 0.25, Y - 0.2) < 0.01, 0.02, 0.0))
    p = select_foothold(hm, (0.2, 0.2), None, R, FootholdWeights(far_radius=0.05))
    assert np.hypot(*(p[:2] - 0.2)) < 1e-9
