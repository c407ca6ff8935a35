"""The actuator table: the shipped one loads, bad ones get errors naming what is wrong."""

import pytest

from common.config import DEFAULT_ACTUATORS, load_actuators
from common.errors import ConfigError
from common.model import JOINT_NAMES


def test_shipped_table():
    t = load_actuators()
    assert [a.name for a in t.actuators] == list(JOINT_NAMES)
    assert [a.can_id for a in t.actuators] == list(range(1, 13))   # DESIGN.md: joint index + 1
    assert t.timeout_ms == 50.0
    knee = t.actuators[2]
    assert knee.ranges.t[1] >= 1.022                                # peak knee torque fits
    assert all(a.ranges.t[1] >= 1.703 for a in t.actuators if not a.name.endswith("knee"))


def edit(tmp_path, old, new):
    text = DEFAULT_ACTUATORS.read_text()
    assert old in text
    p = tmp_path / "actuators.toml"
    p.write_text(text.replace(old, new, 1))
    return p


@pytest.mark.parametrize("old,new,match", [
    ("zero_offset = 0.0", "zero_ofset = 0.0", "zero_ofset"),
    ("can_id = 2\n", "can_id = 1\n", "share CAN id 1"),
    ('name = "front_left_knee"', 'name = "front_left_elbow"', "front_left_elbow"),
    ("direction = 1", "direction = 2", "direction"),
    ("t_range = [-1.2, 1.2]", "t_range = [1.2, -1.2]", "t_range"),
    ('channel = "239.74.163.2"', 'channel = "239.74.163.2"\nspeed = 3', "speed"),
])
def test_bad_tables(tmp_path, old, new, match):
    with pytest.raises(ConfigError, match=match):
        load_actuators(edit(tmp_path, old, new))


def test_missing_file_names_it(tmp_path):
    with pytest.raises(ConfigError, match="nope.toml"):
        load_actuators(tmp_path / "nope.toml")


def test_motor_mapping():
    from dataclasses import replace
    a = replace(load_actuators().actuators[0], direction=-1, zero_offset=0.3)
    assert a.from_motor(a.to_motor(0.7)) == pytest.approx(0.7)
    assert a.to_motor(0.3) == 0.0
