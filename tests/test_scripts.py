"""scripts/setup and the scripts that call it: one line a stage on the terminal, the build
skipped when nothing under ros_ws/src changed (numba's cache wiped when it did), and
``--help`` without any setup."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
STUB_COLCON = """#!/usr/bin/env bash
echo "colcon $*" >> "$STUB_CALLS"
mkdir -p install && touch install/local_setup.bash
"""


def make_checkout(tmp_path: Path) -> Path:
    """A checkout with this one's setup, requirements and .venv (a link: already set up) and
    a small ros_ws/src, built by a stand-in colcon that records its calls."""
    root = tmp_path / "checkout"
    (root / "scripts").mkdir(parents=True)
    for name in ("setup", "distro.sh"):
        shutil.copy2(REPO / "scripts" / name, root / "scripts" / name)
    shutil.copytree(REPO / "requirements", root / "requirements")
    (root / ".venv").symlink_to(REPO / ".venv")
    pkg = root / "ros_ws" / "src" / "pkg" / "pkg"
    (pkg / "__pycache__").mkdir(parents=True)
    (pkg / "kernels.py").write_text("x = 1\n")
    stub = tmp_path / "colcon"
    stub.write_text(STUB_COLCON)
    stub.chmod(0o755)
    return root


def setup(root: Path, tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items()
           if k not in ("TLEARN_ROS", "ROS_DISTRO", "TLEARN_ROS_DISTRO", "TLEARN_ROS_TOOLS")}
    env.update(TLEARN_COLCON=str(tmp_path / "colcon"), STUB_CALLS=str(tmp_path / "calls"))
    return subprocess.run([str(root / "scripts" / "setup"), *args], env=env,
                          capture_output=True, text=True, timeout=120)


def builds(tmp_path: Path) -> int:
    calls = tmp_path / "calls"
    return len(calls.read_text().splitlines()) if calls.exists() else 0


def test_setup_builds_once_then_skips_until_a_source_changes(tmp_path):
    root = make_checkout(tmp_path)
    cache = root / "ros_ws" / "src" / "pkg" / "pkg" / "__pycache__"
    first = setup(root, tmp_path)
    assert first.returncode == 0, first.stdout + first.stderr
    assert builds(tmp_path) == 1
    assert "[setup] 4/5 colcon build ros_ws: building" in first.stdout

    (cache / "kernels.learn-10.py311.nbi").write_text("numba index")  # what a run leaves
    (cache / "kernels.learn-10.py311.1.nbc").write_text("numba code")
    again = setup(root, tmp_path)
    assert again.returncode == 0, again.stdout + again.stderr
    assert builds(tmp_path) == 1, "an unchanged tree was built again"
    assert "[setup] 4/5 colcon build ros_ws: sources unchanged since the last build, " \
           "skipped" in again.stdout
    assert sorted(p.name for p in cache.iterdir()) == [
        "kernels.learn-10.py311.1.nbc", "kernels.learn-10.py311.nbi"]

    (root / "ros_ws" / "src" / "pkg" / "pkg" / "draws.py").write_text("y = 2\n")  # a change
    changed = setup(root, tmp_path)
    assert changed.returncode == 0, changed.stdout + changed.stderr
    assert builds(tmp_path) == 2
    assert list(cache.iterdir()) == [], "numba's cache of the old sources survived"
    assert setup(root, tmp_path).returncode == 0 and builds(tmp_path) == 2

    (root / "ros_ws" / "src" / "pkg" / "pkg" / "draws.py").write_text("y = 3\n")  # content
    assert setup(root, tmp_path).returncode == 0 and builds(tmp_path) == 3


def test_setup_with_a_log_says_one_line_a_stage_on_the_terminal(tmp_path):
    root = make_checkout(tmp_path)
    log = tmp_path / "setup.log"
    done = setup(root, tmp_path, "--log", str(log))
    assert done.returncode == 0, done.stdout + done.stderr
    stages = done.stderr.splitlines()
    assert [line.split(":")[0] for line in stages] == [
        "[setup] ROS 2", "[setup] 1/5 virtual environment .venv", "[setup] 2/5 pip install",
        "[setup] 3/5 fix build-machine paths in .venv/share",
        "[setup] 4/5 colcon build ros_ws", "[setup] 5/5 ros2 CLI and launch", "[setup] ready"]
    assert done.stdout == ""
    text = log.read_text()
    assert all(line in text for line in stages)
    assert "[setup]   removed 0 numba cache files" in text  # the details: in the log only


def test_setup_rejects_an_unknown_argument(tmp_path):
    done = setup(make_checkout(tmp_path), tmp_path, "--fast")
    assert done.returncode == 2 and "unknown argument '--fast'" in done.stderr


def test_setup_rejects_an_unknown_distribution_or_tools_folder(tmp_path):
    root = make_checkout(tmp_path)
    done = setup(root, tmp_path, "--distro", "rolling")
    assert done.returncode == 2, done.stdout + done.stderr
    assert "TLEARN_ROS_DISTRO must be one of: kilted jazzy (not 'rolling')" in done.stderr
    done = setup(root, tmp_path, "--ros-tools", str(tmp_path / "nowhere"))
    assert done.returncode == 2, done.stdout + done.stderr
    assert "--ros-tools (TLEARN_ROS_TOOLS) must be a folder or 'fetch'" in done.stderr
    assert builds(tmp_path) == 0


def test_setup_refuses_a_tools_folder_without_the_sources_layout(tmp_path):
    root = make_checkout(tmp_path)
    (tmp_path / "tools" / "ros2cli").mkdir(parents=True)
    done = setup(root, tmp_path, "--ros-tools", str(tmp_path / "tools"))
    assert done.returncode == 1, done.stdout + done.stderr
    assert "no rosidl_runtime_py/package.xml there" in done.stdout


def script(name: str, *args: str, log: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, TLEARN_SETUP_LOG=str(log))
    return subprocess.run([str(REPO / "scripts" / name), *args], env=env, capture_output=True,
                          text=True, timeout=300)


def test_help_runs_no_setup(tmp_path):
    for name in ("run", "reproduce", "bench", "check-mdp"):
        log = tmp_path / f"{name}.log"
        done = script(name, "--help", log=log)
        assert done.returncode == 0, done.stderr
        assert "usage:" in done.stdout
        assert not log.exists() and "[setup]" not in done.stderr, f"{name} --help set up"


def test_a_script_shows_the_setup_stages_and_logs_the_details(tmp_path):
    log = tmp_path / "setup.log"
    done = script("check-mdp", "balance_beam", "--model-kwargs", '{"n": 2}', log=log)
    assert done.returncode == 0, done.stderr
    assert "[setup] 4/5 colcon build ros_ws: " in done.stderr
    assert "[setup] ready: use it with:  source scripts/env.sh" in done.stderr
    assert "[setup] 2/5 pip install: " in log.read_text()
