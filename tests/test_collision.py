import math

import numpy as np
import pytest

from hctrl_sumo.sim.collision import overlaps, time_to_collision

EGO = np.array([0.0, 0.0, 0.0, 4.5, 1.8])


@pytest.mark.parametrize(
    ("other", "expected"),
    [
        ((4.0, 0.0, 0.0, 4.0, 2.0), True),  # nose to tail, 0.25 m overlap
        ((4.4, 0.0, 0.0, 4.0, 2.0), False),  # 0.15 m gap
        ((0.0, 2.0, 0.0, 4.0, 2.0), False),  # side by side, 0.1 m gap
        ((0.0, 1.8, 0.0, 4.0, 2.0), True),  # side by side, 0.1 m overlap
        ((3.0, 0.0, math.pi / 2, 4.0, 2.0), True),  # crossing the nose: its near side at x = 2.0
        ((4.0, 0.0, math.pi / 4, 4.0, 0.5), False),  # diagonal bar, within reach, separated by its normal
    ],
)
def test_boxes_overlap_as_geometry_says(other, expected):
    assert bool(overlaps(EGO, np.array([other]))[0]) is expected


def test_time_to_collision_constant_velocity():
    lead = np.array([[20.0, 0.0, 0.0, 4.0, 2.0]])
    # gap between bumpers: 20 - 2.25 - 2.0 = 15.75 m, closing at 5 m/s -> 3.15 s, resolved to 0.1 s
    ttc = time_to_collision(EGO, np.array([5.0, 0.0]), lead, np.zeros((1, 2)))
    assert ttc == pytest.approx(3.2)
    assert time_to_collision(EGO, np.array([5.0, 0.0]), lead, np.array([[5.0, 0.0]])) == math.inf
    assert time_to_collision(EGO, np.zeros(2), np.empty((0, 5)), np.empty((0, 2))) == math.inf


def test_ego_contact_is_overlap_and_time_to_collision_in_one_call():
    from hctrl_sumo.sim.collision import ego_contact

    rng = np.random.default_rng(3)
    for _ in range(200):
        m = int(rng.integers(0, 10))
        vehicles = np.column_stack([rng.uniform(-15, 15, (m, 2)), rng.uniform(0, 10, m), rng.uniform(-4, 4, m),
                                    rng.uniform(3, 6, m), rng.uniform(1.5, 2.2, m)])
        box = np.array([0.0, 0.0, rng.uniform(-4, 4), 4.5, 1.8])
        speed = rng.uniform(0, 10)
        boxes = np.ascontiguousarray(vehicles[:, [0, 1, 3, 4, 5]])
        vel = np.column_stack([vehicles[:, 2] * np.cos(vehicles[:, 3]), vehicles[:, 2] * np.sin(vehicles[:, 3])])
        hit, ttc = ego_contact(box, speed, vehicles)
        assert hit == bool(overlaps(box, boxes).any())
        assert ttc == time_to_collision(box, np.array([speed * math.cos(box[2]), speed * math.sin(box[2])]), boxes,
                                        vel)
