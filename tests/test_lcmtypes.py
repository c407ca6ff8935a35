"""The LCM contract: committed Python matches the .lcm sources; core fields as DESIGN.md."""

import filecmp
from pathlib import Path

import pytest

import lcmtypes
from tools.lcmgen import generate

SRC = Path(lcmtypes.__file__).parent


def test_generated_python_is_fresh(tmp_path):
    files = generate(SRC, tmp_path)
    assert files, "lcm-gen produced nothing"
    committed = sorted(p.name for p in SRC.glob("*.py"))
    fresh = sorted(p.name for p in (tmp_path / "lcmtypes").glob("*.py"))
    assert committed == fresh, "generated files differ from the committed set; run `make lcmtypes`"
    for name in fresh:
        assert filecmp.cmp(SRC / name, tmp_path / "lcmtypes" / name, shallow=False), \
            f"lcmtypes/{name} is stale; run `make lcmtypes`"


# DESIGN.md, "The core LCM messages": (type, fields with their LCM types and dimensions).
CORE = {
    "joint_command_t": {"utime": "int64_t", "seq": "int64_t", "mode": "int8_t",
                        **{f: ("double", [12]) for f in ("q_des", "qd_des", "kp", "kd", "tau_ff")}},
    "joint_state_t": {"utime": "int64_t", "q": ("double", [12]), "qd": ("double", [12]),
                      "tau": ("double", [12]), "fault": ("int32_t", [12])},
    "body_pose_t": {"utime": "int64_t", "frame_utime": "int64_t", "pos": ("double", [3]),
                    "quat": ("double", [4]), "vel": ("double", [3]), "omega": ("double", [3]),
                    "valid": "boolean", "age_frames": "int32_t"},
    "sim_state_t": {"utime": "int64_t", "sim_time": "double", "pos": ("double", [3]),
                    "quat": ("double", [4]), "vel": ("double", [3]), "omega": ("double", [3]),
                    "q": ("double", [12]), "qd": ("double", [12]), "tau": ("double", [12]),
                    "foot_pos": ("double", [4, 3]), "foot_force": ("double", [4, 3]),
                    "contact": ("boolean", [4])},
    "teleop_t": {"utime": "int64_t", "vx": "double", "vy": "double", "yaw_rate": "double"},
    "estop_t": {"utime": "int64_t", "stop": "boolean", "reason": "string"},
}


@pytest.mark.parametrize("type_name", sorted(CORE))
def test_core_message_fields(type_name):
    cls = getattr(lcmtypes, type_name)
    fields = dict(zip(cls.__slots__, zip(cls.__typenames__, cls.__dimensions__)))
    for name, spec in CORE[type_name].items():
        typ, dims = (spec, None) if isinstance(spec, str) else spec
        assert name in fields, f"{type_name} lacks field {name}"
        assert fields[name][0] == typ, f"{type_name}.{name} is {fields[name][0]}, DESIGN.md says {typ}"
        assert fields[name][1] == dims, f"{type_name}.{name} has dims {fields[name][1]}, expected {dims}"


def test_status_and_plan_types_exist():
    for t in ("executor_status_t", "driver_status_t", "mocap_status_t", "library_t", "step_t", "goal_t"):
        cls = getattr(lcmtypes, t)
        assert cls.decode(cls().encode()).encode() == cls().encode()


def test_roundtrip_joint_command():
    m = lcmtypes.joint_command_t()
    m.utime, m.seq, m.mode = 123, 7, 1
    m.q_des = [0.1 * i for i in range(12)]
    m2 = lcmtypes.joint_command_t.decode(m.encode())
    assert (m2.utime, m2.seq, m2.mode) == (123, 7, 1)
    assert m2.q_des == pytest.approx(m.q_des)
    with pytest.raises(ValueError):
        lcmtypes.joint_command_t.decode(lcmtypes.joint_state_t().encode())
