"""The models and the learning core import no ROS: they run in plain Python."""

from __future__ import annotations

import ast
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
ENV_SRC = REPO / "ros_ws" / "src" / "tlearn_env"
AGENT_SRC = REPO / "ros_ws" / "src" / "tlearn_agent"
CORE_DIRS = [ENV_SRC / "tlearn_env" / "models", AGENT_SRC / "tlearn_agent" / "core"]
ROS_PREFIXES = ("rclpy", "rosidl", "std_msgs", "tlearn_msgs", "builtin_interfaces", "rcl_")


def is_ros_module(name: str) -> bool:
    top = name.split(".")[0]
    return top.startswith(ROS_PREFIXES) or top.endswith("_msgs") or top.endswith("_srvs")


def test_importing_models_and_core_loads_no_ros_module():
    code = ("import sys, json\n"
            "import tlearn_env.models, tlearn_agent.core\n"
            "print(json.dumps(sorted(sys.modules)))\n")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ENV_SRC), str(AGENT_SRC)])
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=120, check=True)
    modules = json.loads(out.stdout.strip().splitlines()[-1])
    assert "tlearn_agent.core.kernels" in modules and "tlearn_env.models.mdp" in modules
    ros = [m for m in modules if is_ros_module(m)]
    assert ros == [], f"ROS modules imported by the core: {ros}"


def core_files():
    files = sorted(p for d in CORE_DIRS for p in d.rglob("*.py"))
    assert len(files) >= 8  # mdp, skill_envs, solver, kernels, config, learners, trial, ...
    return files


@pytest.mark.parametrize("path", core_files(), ids=lambda p: f"{p.parent.name}/{p.name}")
def test_core_source_has_no_ros_import(path):
    text = path.read_text()
    # every import statement, wherever it is (also inside functions or try blocks)
    names = []
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.append(node.module)
    assert not [n for n in names if is_ros_module(n)], f"{path}: imports {names}"
    # and no dynamic import of rclpy / a message package by name
    assert not re.search(r"^\s*(import|from)\s+(rclpy|\w*_msgs)\b", text, re.M)
    assert not re.search(r"import_module\(\s*['\"](rclpy|\w*_msgs)", text)
