"""The command line: one `trajlib` with a subcommand per process and tool; `python -m` too."""

import subprocess
import sys

import pytest

from tools.cli import COMMANDS, available

PACKAGES = ["sim_bridge", "robot_driver", "mocap_bridge", "planner", "executor", "tools", "common",
            "benchmarks"]


def test_help_lists_every_subcommand():
    out = subprocess.run([sys.executable, "-m", "tools", "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    assert set(available()) == set(COMMANDS), "every listed command has its module"
    for name in COMMANDS:
        assert f"  {name} " in out.stdout


@pytest.mark.parametrize("package", PACKAGES)
def test_python_m_runs_each_package(package):
    out = subprocess.run([sys.executable, "-m", package, "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "usage" in out.stdout.lower()


def test_unknown_subcommand_is_an_error():
    out = subprocess.run([sys.executable, "-m", "tools", "fly"], capture_output=True, text=True)
    assert out.returncode == 2 and "unknown command 'fly'" in out.stderr


def test_bad_teleop_script_names_the_line(tmp_path):
    from common.errors import ConfigError
    from tools.teleop import command_at, load_script, parse_script
    s = parse_script("0 0.05 0 0\n5 0 0 0.1\n")
    assert command_at(s, 2.0).vx == 0.05 and command_at(s, 6.0).yaw_rate == 0.1
    with pytest.raises(ConfigError, match=":2: time 1.0 goes backwards"):
        parse_script("2 0 0 0\n1 0 0 0\n", "x.txt")
    with pytest.raises(ConfigError, match=":1: expected"):
        parse_script("0 0.05\n")
    with pytest.raises(ConfigError, match="beyond"):
        parse_script("0 3 0 0\n")
    with pytest.raises(ConfigError, match="not found"):
        load_script(tmp_path / "missing.txt")


def test_planner_library_takes_a_folder_or_a_glob(tmp_path):
    """One launch-file variable names the shipped set: --library accepts its folder or a glob."""
    from common.config import REPO_ROOT
    from common.library import Library
    folder = REPO_ROOT / "data" / "libraries"
    n = {str(f): len(Library.load(f)) for f in folder.glob("*.npz")}
    logs = [f for f in n if "/logs-" in f]

    def transfer(*library):
        args = [a for lib in library for a in ("--library", lib)]
        return subprocess.run([sys.executable, "-m", "planner", "transfer", *args, "--terrain", "logs2_stones",
                               "--out", str(tmp_path / "t.npz")], capture_output=True, text=True, timeout=120)

    out = transfer(str(folder))
    assert out.returncode == 0, out.stderr
    assert f"of {sum(n.values())} steps matched" in out.stdout
    out = transfer(str(folder / "logs-*.npz"))
    assert out.returncode == 0, out.stderr
    assert f"of {sum(n[f] for f in logs)} steps matched" in out.stdout
    (tmp_path / "empty").mkdir()
    out = transfer(str(tmp_path / "empty"))
    assert out.returncode == 2 and "no library (.npz) there" in out.stderr
