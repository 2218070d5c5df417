"""The layout shows the architecture: the pure package (tlearn_core) names no ROS at all,
the node packages import nothing of each other, and the benchmark is not installed."""

from __future__ import annotations

import ast
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "ros_ws" / "src"
CORE_SRC = SRC / "tlearn_core"
CORE_DIRS = [CORE_SRC / "tlearn_core"]
ROS_PREFIXES = ("rclpy", "rosidl", "std_msgs", "tlearn_msgs", "builtin_interfaces", "rcl_")


def is_ros_module(name: str) -> bool:
    top = name.split(".")[0]
    return top.startswith(ROS_PREFIXES) or top.endswith("_msgs") or top.endswith("_srvs")


def test_importing_models_and_core_loads_no_ros_module():
    code = ("import sys, json\n"
            "import tlearn_core.models, tlearn_core\n"
            "print(json.dumps(sorted(sys.modules)))\n")
    env = dict(os.environ)
    env["PYTHONPATH"] = str(CORE_SRC)  # the pure package alone, as pip would install it
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=120, check=True)
    modules = json.loads(out.stdout.strip().splitlines()[-1])
    assert "tlearn_core.kernels" in modules and "tlearn_core.models.mdp" in modules
    ros = [m for m in modules if is_ros_module(m)]
    assert ros == [], f"ROS modules imported by the core: {ros}"


def core_files():
    files = sorted(p for d in CORE_DIRS for p in d.rglob("*.py"))
    assert len(files) >= 15  # models, draws, lockstep, kernels, learners, trial, experiment, ...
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


def test_no_file_of_the_pure_package_names_rclpy():
    """``grep -r rclpy`` over the pure package finds nothing: not even a comment."""
    hits = [f"{p.relative_to(REPO)}:{n}" for p in sorted(CORE_SRC.rglob("*"))
            if p.is_file() and p.suffix in (".py", ".xml", ".cfg", ".txt", ".md")
            for n, line in enumerate(p.read_text().splitlines(), 1) if "rclpy" in line]
    assert hits == []


def imported_modules(path: Path) -> list[str]:
    names = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.append(node.module)
    return names


#: The one module of tlearn_agent that builds env nodes: the composed executable, which runs
#: an env and its learners in one process (tlearn_agent's package.xml depends on tlearn_env
#: for it). No other learner module may reach the env's package.
COMPOSERS = {"tlearn_agent": {"composed.py"}}


@pytest.mark.parametrize("package,forbidden", [
    ("tlearn_agent", ("tlearn_env", "bench")),
    ("tlearn_env", ("tlearn_agent", "bench")),
    ("tlearn_ros", ("tlearn_env", "tlearn_agent", "bench")),
    ("tlearn_core", ("tlearn_env", "tlearn_ros", "tlearn_agent", "bench")),
])
def test_packages_import_only_the_layers_below(package, forbidden):
    bad = [f"{p.relative_to(REPO)}: {m}" for p in sorted((SRC / package).rglob("*.py"))
           for m in imported_modules(p) if m.split(".")[0] in forbidden
           and not (p.name in COMPOSERS.get(package, ()) and m.split(".")[0] == "tlearn_env")]
    assert bad == []



#: The command-line tools of tlearn_agent that start envs themselves (and so may build the
#: model the envs will run): not learners, which know no model.
AGENT_TOOLS = {"side_by_side.py", "reproduce.py", "over_ros.py"}
#: The report's MDP builders and solvers, wherever they are imported from.
MODEL_NAMES = {"balance_beam", "two_path", "make", "make_model", "solve", "reference", "MODELS",
               "TabularMDP", "models"}


def model_imports(path: Path) -> list[str]:
    """The imports of ``path`` that reach the env's models: ``tlearn_core.models`` (or a
    module of it), and the report's builders and solvers by name from ``tlearn_core``."""
    bad = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            bad += [a.name for a in node.names if a.name.startswith("tlearn_core.models")]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            if node.module.startswith("tlearn_core.models"):
                bad.append(node.module)
            elif node.module.startswith("tlearn_core"):
                bad += [f"{node.module}.{a.name}" for a in node.names if a.name in MODEL_NAMES]
    return bad


def test_the_learners_import_no_model():
    """The agent package judges convergence by the env's convergence_reference: no learner
    module imports the env's models (nor the report's MDP builders) to rebuild them."""
    files = [p for p in sorted((SRC / "tlearn_agent").rglob("*.py")) if p.name not in AGENT_TOOLS]
    assert any(p.name == "learner_base.py" for p in files)
    bad = [f"{p.relative_to(REPO)}: {m}" for p in files for m in model_imports(p)]
    assert bad == []


def test_the_model_import_rule_sees_each_form(tmp_path):
    """The rule above finds each way of importing a model (a rule that cannot fail tests
    nothing)."""
    forms = ["import tlearn_core.models", "from tlearn_core.models import make",
             "from tlearn_core.models.report_mdps import balance_beam",
             "from tlearn_core import models", "import numpy\ndef f():\n"
             "    from tlearn_core.models import solve"]
    for i, form in enumerate(forms):
        path = tmp_path / f"m{i}.py"
        path.write_text(form + "\n")
        assert model_imports(path), form
    clean = tmp_path / "clean.py"
    clean.write_text("from tlearn_core import sizes, AgentLoop\nimport tlearn_msgs.msg\n")
    assert model_imports(clean) == []


def test_the_bench_is_not_installed():
    """The benchmark lives in bench/ at the top, outside every package."""
    assert (REPO / "bench" / "bench.py").is_file()
    assert not [p for p in SRC.rglob("*bench*.py")]
    for setup in SRC.glob("*/setup.py"):
        assert "bench" not in setup.read_text(), setup


MIRRORS = {"tlearn_core": SRC / "tlearn_core" / "tlearn_core",
           "tlearn_ros": SRC / "tlearn_ros" / "tlearn_ros",
           "tlearn_env": SRC / "tlearn_env" / "tlearn_env",
           "tlearn_agent": SRC / "tlearn_agent" / "tlearn_agent",
           "bench": REPO / "bench"}


@pytest.mark.parametrize("folder", sorted(MIRRORS))
def test_the_tests_mirror_the_source_tree(folder):
    """tests/<package>/[sub/]test_<module>.py tests <package>/[sub/]<module>.py: the test of a
    module is found by its name (the system tests live in tests/system)."""
    tests = REPO / "tests" / folder
    orphans = [str(t.relative_to(REPO)) for t in sorted(tests.rglob("test_*.py"))
               if not (MIRRORS[folder] / t.relative_to(tests).parent
                       / f"{t.stem.removeprefix('test_')}.py").is_file()]
    assert orphans == [], "test modules without a source module of that name"
