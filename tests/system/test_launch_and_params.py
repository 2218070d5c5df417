"""The launch files and parameter files, used as a ROS 2 user uses them: ``ros2 launch`` of
every launch file (the nodes come up, learn, converge, and stop cleanly on Ctrl-C), and each
node started with its installed parameter file (``--ros-args --params-file``) holding the
values of the file, which are the report's settings. A YAML integer for a float parameter
(``alpha: 1``) becomes 1.0, as ``ros2 param set alpha 1`` does. Skipped without a ``ros2``
command (see tests/support/ros_cli.py)."""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import psutil
import pytest
import yaml
from ament_index_python.packages import get_package_share_directory
from ros_cli import no_daemon, param_dump, ros2, ros2_command, start  # noqa: F401
from ros_helpers import (MIDDLEWARE_HUNG, STUCK_NODE, assert_clean_exit, collect,
                         launched_middleware_hangs)
from tlearn_core.config import QConfig, SkillConfig, TConfig
from tlearn_msgs.msg import EpisodeStats
from tlearn_ros import parameters, processes

pytestmark = [pytest.mark.timeout(240), pytest.mark.usefixtures("no_daemon")]

#: Each node's parameter file, and the config class whose defaults (the report's) it holds
PARAMETER_FILES = [
    ("tlearn_env", "env_node", None), ("tlearn_env", "batch_env", None),
    ("tlearn_agent", "t_learner", TConfig), ("tlearn_agent", "q_learner", QConfig),
    ("tlearn_agent", "skill_controller", SkillConfig), ("tlearn_agent", "batch_learner", TConfig),
]
LAUNCH_FILES = ("side_by_side.launch.py", "skills.launch.py")


def parameter_file(package: str, executable: str) -> Path:
    return Path(get_package_share_directory(package)) / "config" / f"{executable}.yaml"


def file_values(path: Path) -> dict:
    return yaml.safe_load(path.read_text())["/**"]["ros__parameters"]


def stop_cleanly(proc) -> None:
    assert_clean_exit(proc, processes.stop(proc.popen, timeout=15.0, group=True))


def stop_launch_cleanly(launch, nodes: int) -> None:
    """Ctrl-C to the launch; each of its ``nodes`` processes finishes cleanly, or is an
    expected failure if the middleware hung in its teardown (``launched_middleware_hangs``)."""
    stop_cleanly(launch)
    log = launch.log()
    hung = launched_middleware_hangs(log)
    assert log.count("process has finished cleanly") + len(hung) == nodes, log
    if hung:
        pytest.xfail(f"{', '.join(hung)}: {MIDDLEWARE_HUNG}")


def test_every_launch_file_is_installed():
    share = Path(get_package_share_directory("tlearn_agent")) / "launch"
    assert sorted(p.name for p in share.glob("*.launch.py")) == sorted(LAUNCH_FILES)


@pytest.mark.parametrize("package,executable,config", PARAMETER_FILES)
def test_parameter_files_hold_the_report_settings(package, executable, config):
    values = file_values(parameter_file(package, executable))
    if config is not None:
        report = config()
        for name in (n for n in values if hasattr(report, n)):
            assert values[name] == getattr(report, name), f"{executable}.yaml: {name}"
    assert all(not isinstance(v, int) or isinstance(v, bool) or name in INTEGERS
               for name, v in values.items()), f"{executable}.yaml: a float written as 1"


INTEGERS = {"n", "seed", "batch", "count_window"}


def test_each_node_takes_its_parameter_file(procs):
    started = {}
    for package, executable, _ in PARAMETER_FILES:
        ns = f"/pf_{executable}"
        started[f"{ns}/{'env' if package == 'tlearn_env' else executable}"] = (
            start(procs, "run", package, executable, "--ros-args", "-r", f"__ns:={ns}",
                  "--params-file", str(parameter_file(package, executable)),
                  label=executable), file_values(parameter_file(package, executable)))
    for node, (proc, values) in started.items():
        dumped = param_dump(node)
        for name, value in values.items():
            assert dumped[name] == value and type(dumped[name]) is type(value), \
                f"{node}: {name} is {dumped[name]!r}, its file says {value!r}"
    for proc, _ in started.values():
        stop_cleanly(proc)


def test_a_yaml_integer_for_a_float_parameter_is_taken_as_a_float(procs, tmp_path):
    given = tmp_path / "integers.yaml"
    given.write_text("/**:\n  ros__parameters:\n    alpha: 1\n    epsilon: 0\n"
                     "    env_timeout: 3\n    resend_period: 1\n")
    learner = start(procs, "run", "tlearn_agent", "t_learner", "--ros-args", "-r",
                    "__ns:=/ints", "--params-file", str(given), label="t_learner")
    env = start(procs, "run", "tlearn_env", "env_node", "--ros-args", "-r", "__ns:=/ints",
                "-p", "n:=2", "--params-file", str(given), label="env")
    learned = param_dump("/ints/t_learner")
    assert (learned["alpha"], learned["epsilon"], learned["env_timeout"]) == (1.0, 0.0, 3.0)
    assert all(type(learned[k]) is float for k in ("alpha", "epsilon", "env_timeout"))
    assert type(param_dump("/ints/env")["resend_period"]) is float
    stop_cleanly(env)
    stop_cleanly(learner)


def converged(stats) -> bool:
    return any(m.policy_converged == EpisodeStats.CONVERGED for m in stats)


def test_side_by_side_launch_learns_and_stops_cleanly(ros, procs):
    probe = ros.node("watcher")
    t_stats = collect(probe, EpisodeStats, "/t_learning/episode_stats")
    q_stats = collect(probe, EpisodeStats, "/q_learning/episode_stats")
    launch = start(procs, "launch", "tlearn_agent", "side_by_side.launch.py", "n:=2",
                   "seed:=1", label="side_by_side")
    ros.spin_until(lambda: converged(t_stats) and converged(q_stats), 120.0,
                   "both policies converged")
    assert {m.agent for m in t_stats} == {"t_learner"}
    assert {m.agent for m in q_stats} == {"q_learner"}
    stop_launch_cleanly(launch, 4)


def test_skills_launch_hands_goals_to_the_skill_controller(ros, procs):
    probe = ros.node("watcher")
    stats = collect(probe, EpisodeStats, "/sk/episode_stats")
    launch = start(procs, "launch", "tlearn_agent", "skills.launch.py", "namespace:=sk",
                   "n:=2", "seed:=2", label="skills")
    ros.spin_until(lambda: any(m.agent == "skill_controller"
                               and m.policy_converged == EpisodeStats.CONVERGED
                               for m in stats), 120.0, "the skill controller converged")
    stop_launch_cleanly(launch, 3)


def test_the_launch_tests_tolerate_the_middleware_hang_alone(procs, tmp_path):
    """``stop_launch_cleanly`` excuses only a node that node_main's bound on the middleware's
    teardown ended: of a launch of a node whose destroy hangs (tests/support/stuck_node.py)
    and an env_node, ``launched_middleware_hangs`` names the stuck node and not the env,
    from the log ``ros2 launch`` writes."""
    launch_file = tmp_path / "stuck.launch.py"
    launch_file.write_text(
        "import sys\n"
        "from launch import LaunchDescription\n"
        "from launch.actions import ExecuteProcess\n"
        "from launch_ros.actions import Node\n"
        "def generate_launch_description():\n"
        "    return LaunchDescription([\n"
        f"        ExecuteProcess(cmd=[sys.executable, {str(STUCK_NODE)!r}], name='stuck',\n"
        "                       output='screen'),\n"
        "        Node(package='tlearn_env', executable='env_node', namespace='stuck_env',\n"
        "             output='screen')])\n")
    launch = start(procs, "launch", str(launch_file), label="stuck_launch")
    deadline = time.monotonic() + 60.0
    while not ("waiting for answers" in launch.log() and "] up" in launch.log()):
        assert time.monotonic() < deadline, launch.log()
        time.sleep(0.1)
    rc = processes.stop(launch.popen, timeout=15.0, group=True)
    log = launch.log()
    assert rc == 0, log
    hung = launched_middleware_hangs(log)
    assert len(hung) == 1 and hung[0].startswith("stuck"), log
    assert f"[{hung[0]}] finished" in log, log
    assert log.count("process has finished cleanly") == 1, log
    assert launched_middleware_hangs(log.replace("in destroy_node", "in spin")) == [], log


def node_processes(launch, namespace: str, executables) -> dict:
    """The process of each of ``executables`` the launch started in ``namespace``."""
    found = {}
    for child in psutil.Process(launch.popen.pid).children(recursive=True):
        argv = child.cmdline()
        for executable in executables:
            if argv[1:2] and argv[1].endswith(f"/{executable}") \
                    and f"__ns:=/{namespace}" in argv:
                found[executable] = child.pid
    return found


def test_skills_launch_two_cores_places_the_nodes_as_the_2_core_recipe(ros, procs):
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        pytest.skip("one CPU: the refusal is tested with one CPU given (below)")
    probe = ros.node("two_cores_watcher")
    stats = collect(probe, EpisodeStats, "/tc/episode_stats")
    launch = start(procs, "launch", "tlearn_agent", "skills.launch.py", "namespace:=tc",
                   "n:=2", "seed:=2", "two_cores:=true", label="skills_two_cores")
    ros.spin_until(lambda: any(m.agent == "skill_controller" for m in stats), 120.0,
                   "the skill controller's first episode")
    expected = {"env_node": ({cpus[0]}, os.SCHED_OTHER, "env", 0.0),
                "t_learner": ({cpus[1]}, os.SCHED_OTHER, "t_learner",
                              parameters.BUSY_WAIT_DEFAULT),
                "skill_controller": ({cpus[0]}, os.SCHED_BATCH, "skill_controller", 0.0)}
    pids = node_processes(launch, "tc", expected)
    assert set(pids) == set(expected), launch.log()
    for executable, (cpu_set, policy, node, busy_wait) in expected.items():
        assert os.sched_getaffinity(pids[executable]) == cpu_set, executable
        assert os.sched_getscheduler(pids[executable]) == policy, executable
        assert param_dump(f"/tc/{node}")["busy_wait"] == busy_wait, executable
    stop_launch_cleanly(launch, 3)


@pytest.mark.parametrize("value,one_cpu,refusal", [
    ("maybe", False, "two_cores:='maybe': allowed: true or false"),
    ("true", True, "two_cores:=true needs two CPUs; this launch may use 1"),
])
def test_skills_launch_refuses_a_two_cores_it_cannot_apply(procs, value, one_cpu, refusal):
    argv = [ros2_command(), "launch", "tlearn_agent", "skills.launch.py", "namespace:=tcr",
            f"two_cores:={value}"]
    if one_cpu:
        argv = ["taskset", "-c", str(min(os.sched_getaffinity(0))), *argv]
    launch = procs.spawn(argv, "skills_refused", group=True)
    try:
        launch.popen.wait(timeout=60)
    except subprocess.TimeoutExpired:
        pytest.fail(f"two_cores:={value} was not refused within 60 s:\n{launch.log()}")
    assert launch.popen.returncode != 0 and refusal in launch.log(), launch.log()
    assert "process started" not in launch.log(), launch.log()


@pytest.mark.parametrize("launch_file", LAUNCH_FILES)
def test_launch_arguments_are_described(launch_file):
    shown = ros2("launch", "tlearn_agent", launch_file, "--show-args").stdout
    for name in ("model", "n", "model_kwargs", "seed"):
        assert f"'{name}':" in shown, shown
