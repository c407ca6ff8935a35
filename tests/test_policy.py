"""The nearest-step policy (executor/policy.py): the paper's summed foot distance, no repeats."""

import numpy as np

from executor.policy import NearestStepPolicy

RNG = np.random.default_rng(3)


def _walk(n=12, stride=0.03):
    """Start feet of a straight walk: each step starts a stride further along x."""
    base = np.array([[0.08, 0.085, 0.0], [0.08, -0.085, 0.0], [-0.08, 0.085, 0.0], [-0.08, -0.085, 0.0]])
    return np.array([base + [k * stride, 0.0, 0.0] for k in range(n)])


def test_distance_is_the_sum_of_the_four_feet_euclidean_distances():
    table = RNG.normal(size=(20, 4, 3))
    feet = RNG.normal(size=(4, 3))
    d = NearestStepPolicy(table).distances(feet)
    expect = [sum(np.linalg.norm(table[s, f] - feet[f]) for f in range(4)) for s in range(20)]
    assert np.allclose(d, expect)


def test_picks_the_step_whose_start_feet_are_nearest():
    table = _walk()
    policy = NearestStepPolicy(table)
    feet = table[5] + [0.004, -0.003, 0.001]          # a little off step 5's start
    c = policy.choose(feet)
    assert c.index == 5
    assert np.isclose(c.distance, 4 * np.linalg.norm([0.004, -0.003, 0.001]))


def test_sum_not_max_decides():
    # Step 0: one foot 4 cm off, the others exact (sum 0.04); step 1: all four 1.5 cm off
    # (sum 0.06, but no foot further than 1.5 cm). The paper's sum picks step 0.
    feet = _walk(1)[0]
    a, b = feet.copy(), feet + [0.015, 0.0, 0.0]
    a[0, 0] += 0.04
    assert NearestStepPolicy(np.array([a, b])).choose(feet).index == 0


def test_steps_taken_are_not_chosen_again():
    table = _walk()
    policy = NearestStepPolicy(table)
    order = []
    feet = table[0]
    for _ in range(len(table)):
        c = policy.choose(feet)
        policy.mark_done(c.index)
        order.append(c.index)
        # A step ends where the next starts: by distance alone the step just done would be
        # as near as the next one, and the robot would walk in place.
        feet = table[min(c.index + 1, len(table) - 1)]
    assert order == list(range(len(table)))
    assert policy.remaining == 0
    c = policy.choose(feet)
    assert c.index == -1 and np.isinf(c.distance)


def test_an_empty_library_offers_nothing():
    c = NearestStepPolicy(np.zeros((0, 4, 3))).choose(np.zeros((4, 3)))
    assert c.index == -1
