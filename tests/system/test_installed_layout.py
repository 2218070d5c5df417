"""The installed layout serves ``ros2 run PKG EXE``: the ament index lists each package in a
prefix of AMENT_PREFIX_PATH, and ``<prefix>/lib/<pkg>/<exe>`` is an executable file there.
``tlearn_ros.processes.executable`` resolves executables the same way."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_prefix, get_packages_with_prefixes
from ros_cli import EXECUTABLES
from tlearn_ros import processes

pytestmark = pytest.mark.timeout(30)


@pytest.mark.parametrize("package", ["tlearn_msgs", *EXECUTABLES])
def test_ament_index_marker(package):
    prefix = Path(get_package_prefix(package))
    marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / package
    assert marker.is_file(), f"no ament index marker for {package} at {marker}"
    assert package in get_packages_with_prefixes()
    assert str(prefix) in os.environ["AMENT_PREFIX_PATH"].split(os.pathsep)


@pytest.mark.parametrize("package,name", [(p, e) for p, exes in EXECUTABLES.items()
                                          for e in sorted(exes)])
def test_executable_found_like_ros2_run(package, name):
    path = processes.executable(package, name)
    assert path == Path(get_package_prefix(package)) / "lib" / package / name
    assert path.is_file() and os.access(path, os.X_OK), f"{path} is not an executable file"
    first_line = path.read_text().splitlines()[0]
    assert first_line.startswith("#!") and "python" in first_line, first_line


def test_executable_errors_name_what_is_missing():
    with pytest.raises(FileNotFoundError, match="no executable 'nope'"):
        processes.executable("tlearn_env", "nope")
    with pytest.raises(FileNotFoundError, match="not in the ament index"):
        processes.executable("tlearn_nope", "env_node")


def test_ros_args_like_the_cli():
    args = processes.ros_args("/t_learning", {"n": 4, "act": False, "model": "balance_beam"},
                              "agent")
    assert args == ["--ros-args", "-r", "__ns:=/t_learning", "-r", "__node:=agent",
                    "-p", "n:=4", "-p", "act:=false", "-p", "model:=balance_beam"]
