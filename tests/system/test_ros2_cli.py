"""The nodes driven with the real ros2 CLI, as a ROS 2 user drives them: ``ros2 run`` of
every executable, ``ros2 topic echo`` of every topic (the latched ``env_spec`` and
``convergence_reference`` too, echoed after they were published), ``ros2 param
set/get/describe/dump``, ``ros2 service call`` of every service, ``ros2 interface show`` of
every interface, and a clean exit on Ctrl-C (SIGINT to the command's session). No ros2
daemon is started. Skipped without a ``ros2`` command (see tests/support/ros_cli.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from ament_index_python.packages import get_package_share_directory
from ros_cli import (
    EXECUTABLES,
    SERVICE_CALLS_GAP,
    echo_once,
    no_daemon,  # noqa: F401
    param_dump,
    ros2,
    service_calls_work,
    service_response,
    start,
)
from ros_helpers import assert_clean_exit
from tlearn_ros import processes

pytestmark = [pytest.mark.timeout(240), pytest.mark.usefixtures("no_daemon")]


def run(procs, package: str, executable: str, namespace: str, **params):
    """``ros2 run package executable --ros-args -r __ns:=namespace -p k:=v ...``."""
    args = ["run", package, executable, "--ros-args", "-r", f"__ns:={namespace}"]
    for key, value in params.items():
        value = str(value).lower() if isinstance(value, bool) else value
        args += ["-p", f"{key}:={value}"]
    return start(procs, *args, label=f"{namespace.strip('/')}_{executable}")


def stop_cleanly(*started) -> None:
    """Ctrl-C to each command's session, the last started first: each exits 0."""
    for proc in reversed(started):
        assert_clean_exit(proc, processes.stop(proc.popen, timeout=10.0, group=True))


def assert_param(node: str, name: str, shown: str) -> None:
    done = ros2("param", "get", "--no-daemon", "--timeout", "20", node, name)
    assert done.stdout.strip() == shown, done.stdout


def set_param(node: str, name: str, value: str) -> str:
    done = ros2("param", "set", "--no-daemon", "--timeout", "20", node, name, value,
                check=False)
    return done.stdout + done.stderr


def call(service: str, srv_type: str, request: str) -> str:
    return service_response(ros2("service", "call", service, srv_type, request, timeout=90))


def save_and_load(node: str, table: Path) -> None:
    """``ros2 service call`` of the node's ``~/save_table``, then of ``~/load_table``: both
    succeed (where this rclpy runs ``ros2 service call``: see test_ros2_service_call_runs)."""
    if not service_calls_work():
        return
    saved = call(f"{node}/save_table", "tlearn_msgs/srv/SaveTable", f"{{path: '{table}'}}")
    assert "success=True" in saved and table.is_file(), saved
    loaded = call(f"{node}/load_table", "tlearn_msgs/srv/LoadTable", f"{{path: '{table}'}}")
    assert "success=True" in loaded, loaded


def test_ros2_service_call_runs():
    """The services are called with ``ros2 service call`` in the tests below where the
    installed ros2cli runs on this rclpy; where it does not, this test says so (skipped)."""
    if not service_calls_work():
        pytest.skip(SERVICE_CALLS_GAP)


def test_every_executable_is_listed_by_ros2_pkg():
    for package, executables in EXECUTABLES.items():
        done = ros2("pkg", "executables", package)
        listed = {line.split()[1] for line in done.stdout.splitlines() if line.strip()}
        assert listed == executables, f"{package}: {done.stdout}"


def test_t_learner_and_env_with_the_cli(procs, tmp_path):
    ns = "/cli"
    bag = tmp_path / "cli_bag"
    recorder = run(procs, "tlearn_ros", "recorder", ns, output=bag)
    env = run(procs, "tlearn_env", "env_node", ns, n=2, seed=1)
    learner = run(procs, "tlearn_agent", "t_learner", ns, seed=1, table_dir=tmp_path)

    stats = echo_once(f"{ns}/episode_stats")
    assert stats["agent"] == "t_learner" and stats["episode"] >= 1
    assert stats["policy_converged"] in ("true", "false", "unknown")
    spec = echo_once(f"{ns}/env_spec")  # latched: published long before this echo
    assert (spec["n_states"], spec["n_actions"]) == (16, 5), spec
    reference = echo_once(f"{ns}/convergence_reference")
    assert reference["gamma"] == pytest.approx(0.85) and reference["check_states"], reference
    observation = echo_once(f"{ns}/observation")
    assert 1 <= observation["state"] <= 16, observation
    action = echo_once(f"{ns}/action")
    assert 0 <= action["action"] < 5 and action["agent"] == "t_learner", action
    goal = echo_once(f"{ns}/goal_state")
    assert 1 <= goal["state"] <= 16 and len(goal["successors"]) == len(
        goal["successor_values"]), goal
    env_stats = echo_once(f"{ns}/env_stats")
    assert env_stats["applied_steps"] >= 1, env_stats

    names = {f"{ns}/env", f"{ns}/t_learner"}
    nodes = graph_listing("node", names)
    assert names <= nodes, sorted(nodes)
    names = {f"{ns}/{t}" for t in ("observation", "action", "goal_state", "env_spec",
                                   "episode_stats", "env_stats")}
    topics = graph_listing("topic", names)
    assert names <= topics, sorted(topics)

    node = f"{ns}/t_learner"
    assert "Set parameter successful" in set_param(node, "alpha", "1")
    assert_param(node, "alpha", "Double value is: 1.0")
    refused = set_param(node, "alpha", "2")
    assert "Setting parameter failed" in refused and "alpha" in refused, refused
    assert_param(node, "alpha", "Double value is: 1.0")
    described = ros2("param", "describe", "--no-daemon", "--timeout", "20", node,
                     "alpha").stdout
    assert "learning rate alpha" in described and "Min value: 0.0" in described \
        and "Max value: 1.0" in described, described
    dumped = param_dump(node)
    assert dumped["alpha"] == 1.0 and dumped["kappa"] == 0.75 and dumped["seed"] == 1

    names = {f"{ns}/reset", f"{node}/save_table", f"{node}/load_table"}
    services = graph_listing("service", names)
    assert names <= services, sorted(services)
    save_and_load(node, tmp_path / "t.npz")
    if service_calls_work():
        reset = call(f"{ns}/reset", "tlearn_msgs/srv/Reset", "{use_seed: true, seed: 3}")
        assert "success=True" in reset, reset
    stop_cleanly(recorder, env, learner)
    assert (bag / "metadata.yaml").is_file(), sorted(tmp_path.iterdir())


def test_q_learner_with_the_cli(procs, tmp_path):
    ns = "/cli_q"
    env = run(procs, "tlearn_env", "env_node", ns, n=2, seed=1)
    learner = run(procs, "tlearn_agent", "q_learner", ns, seed=1, table_dir=tmp_path)
    assert echo_once(f"{ns}/episode_stats")["agent"] == "q_learner"
    assert echo_once(f"{ns}/action")["agent"] == "q_learner"
    node = f"{ns}/q_learner"
    assert "Set parameter successful" in set_param(node, "epsilon", "0")
    assert_param(node, "epsilon", "Double value is: 0.0")
    save_and_load(node, tmp_path / "q.npz")
    stop_cleanly(env, learner)


def test_skill_decomposition_with_the_cli(procs, tmp_path):
    ns = "/cli_skill"
    env = run(procs, "tlearn_env", "env_node", ns, n=2, seed=2)
    t_learner = run(procs, "tlearn_agent", "t_learner", ns, seed=2, act=False,
                    table_dir=tmp_path)
    skill = run(procs, "tlearn_agent", "skill_controller", ns, seed=2, table_dir=tmp_path)
    assert echo_once(f"{ns}/action")["agent"] == "skill_controller"
    assert 1 <= echo_once(f"{ns}/goal_state")["state"] <= 16
    node = f"{ns}/skill_controller"
    assert "Set parameter successful" in set_param(node, "kappa", "1")
    assert_param(node, "kappa", "Double value is: 1.0")
    assert_param(f"{ns}/t_learner", "act", "Boolean value is: False")
    for owner in ("t_learner", "skill_controller"):
        save_and_load(f"{ns}/{owner}", tmp_path / f"{owner}.npz")
    stop_cleanly(env, t_learner, skill)


def graph_listing(kind: str, names: set[str], tries: int = 10) -> set[str]:
    """What ``ros2 KIND list --no-daemon`` lists (``node``, ``topic``, ``service``), tried
    again until it lists every one of ``names``: each try discovers the graph anew within
    its spin time, and on a loaded machine one try may miss a node (a busy env, once, on
    Jazzy). The last listing."""
    for _ in range(tries):
        shown = set(ros2(kind, "list", "--no-daemon", "--spin-time", "3").stdout.split())
        if names <= shown:
            break
    return shown


def graph(namespace: str, nodes: tuple[str, ...]) -> dict:
    """What the CLI shows of ``nodes`` in ``namespace``: the node list, each node's
    ``ros2 node info`` (its publishers, subscribers, services, with types) and ``ros2 param
    list``; waits until every node is listed."""
    names = {f"{namespace}/{node}" for node in nodes}
    listed = graph_listing("node", names)
    shown = {"nodes": sorted(n for n in listed if n.startswith(f"{namespace}/"))}
    for name in sorted(names):
        shown[name] = _discovered("node", "info", name)
    # every node's parameters in one command: "/ns/node:" and its names, indented, in turn
    shown["params"] = _discovered("param", "list", complete=lambda out: all(
        f"{name}:" in out.split() for name in names))
    return shown


def _discovered(*args: str, tries: int = 3, complete=lambda out: True) -> str:
    """What ``ros2 ARGS --no-daemon`` prints, tried again while it fails (does not find a
    node) or ``complete(output)`` is false: each try discovers the graph anew, within its
    spin time."""
    for _ in range(tries - 1):
        done = ros2(*args, "--no-daemon", "--spin-time", "3", check=False)
        if done.returncode == 0 and complete(done.stdout):
            return done.stdout
    out = ros2(*args, "--no-daemon", "--spin-time", "3").stdout
    assert complete(out), out
    return out


def test_composed_nodes_show_the_cli_the_graph_they_show_apart(procs, tmp_path):
    ns, nodes = "/cli_composed", ("env", "t_learner", "skill_controller")
    apart = [run(procs, "tlearn_env", "env_node", ns, n=2, seed=2),
             run(procs, "tlearn_agent", "t_learner", ns, seed=2, act=False, table_dir=tmp_path),
             run(procs, "tlearn_agent", "skill_controller", ns, seed=2, table_dir=tmp_path)]
    assert echo_once(f"{ns}/action")["agent"] == "skill_controller"
    seen_apart = graph(ns, nodes)
    stop_cleanly(*apart)
    composed = start(procs, "run", "tlearn_agent", "composed", "env_node", "t_learner",
                     "skill_controller", "--ros-args", "-r", f"__ns:={ns}", "-p", "n:=2",
                     "-p", "seed:=2", "-p", "t_learner:act:=false", "-p",
                     f"table_dir:={tmp_path}", label="composed")
    assert echo_once(f"{ns}/action")["agent"] == "skill_controller"
    seen_composed = graph(ns, nodes)
    assert seen_composed["nodes"] == seen_apart["nodes"] == sorted(f"{ns}/{n}" for n in nodes)
    for name in seen_apart:
        assert seen_composed[name] == seen_apart[name], name
    assert_param(f"{ns}/t_learner", "act", "Boolean value is: False")
    assert "Set parameter successful" in set_param(f"{ns}/skill_controller", "kappa", "1")
    save_and_load(f"{ns}/skill_controller", tmp_path / "composed.npz")
    stop_cleanly(composed)


def test_batch_nodes_with_the_cli(procs):
    ns = "/cli_batch"
    env = run(procs, "tlearn_env", "batch_env", ns, n=2, batch=3, seed=1)
    learner = run(procs, "tlearn_agent", "batch_learner", ns, batch=3, seed=1)
    observations = echo_once(f"{ns}/observation_batch")
    assert len(observations["state"]) == 3, observations
    assert len(echo_once(f"{ns}/action_batch")["action"]) == 3
    assert echo_once(f"{ns}/episode_stats_batch")["agent"] == "batch_learner"
    assert echo_once(f"{ns}/env_spec")["n_actions"] == 5
    assert_param(f"{ns}/batch_learner", "algorithm", "String value is: t")
    assert_param(f"{ns}/env", "batch", "Integer value is: 3")
    stop_cleanly(env, learner)


def interfaces() -> list[Path]:
    share = Path(get_package_share_directory("tlearn_msgs"))
    return sorted([*share.glob("msg/*.msg"), *share.glob("srv/*.srv")])


def test_every_interface_is_shown_as_written():
    files = interfaces()
    listed = ros2("interface", "package", "tlearn_msgs").stdout.split()
    assert sorted(listed) == sorted(f"tlearn_msgs/{f.parent.name}/{f.stem}" for f in files)
    for path in files:
        shown = ros2("interface", "show", f"tlearn_msgs/{path.parent.name}/{path.stem}",
                     "--no-comments").stdout
        # the file's definitions, without comments, against what is shown at the top level
        # (a nested type's fields are shown indented below it)
        written = [" ".join(line.split("#", 1)[0].split()) for line in
                   path.read_text().splitlines()]
        top = [" ".join(line.split("#", 1)[0].split()) for line in shown.splitlines()
               if not line[:1].isspace()]
        assert [w for w in written if w] == [t for t in top if t], f"{path.name}:\n{shown}"
