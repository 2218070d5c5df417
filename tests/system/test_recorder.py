"""The recorder (``ros2 run tlearn_ros recorder``) writes a bag of a run that holds what the
env and the learner published: read back with rosbags (a typestore with tlearn_msgs'
definitions registered from their .msg files), the counts match what the env reports it
applied (nothing lost at the loop's rate), and the types and fields are those published.
Also: its refusals at start (one line, exit status 2), a topic it learns the type of from
the graph, a stop by SIGTERM, and ``scripts/run --record`` (through the module it runs)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_share_directory
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from ros_helpers import ParamClient, assert_clean_exit, collect
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from std_msgs.msg import String
from tlearn_msgs.msg import Action, EpisodeStats
from tlearn_ros import processes, qos

REPO = Path(__file__).resolve().parents[2]
N = 4
TERMINAL = {14, 15, 16}
EPISODES = 300


def typestore():
    """rosbags' typestore of Jazzy's types with tlearn_msgs' registered from the installed
    .msg files."""
    store = get_typestore(Stores.ROS2_JAZZY)
    share = Path(get_package_share_directory("tlearn_msgs")) / "msg"
    for path in share.glob("*.msg"):
        store.register(get_types_from_msg(path.read_text(), f"tlearn_msgs/msg/{path.stem}"))
    return store


def read_bag(path: Path) -> tuple[dict, dict[str, list]]:
    """(topic -> type from the bag's connections, topic -> [(receive time, message)])."""
    store = typestore()
    with Reader(path) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        messages: dict[str, list] = {topic: [] for topic in types}
        for connection, stamp, raw in reader.messages():
            messages[connection.topic].append(
                (stamp, store.deserialize_cdr(raw, connection.msgtype)))
    return types, messages


def lost_on_the_way(log: str) -> dict[str, int]:
    """Topic -> messages the recorder counted as lost before it took them (its last line)."""
    found = re.search(r"lost on the way: (.*)$", log, re.MULTILINE)
    if not found:
        return {}
    return {topic: int(count.replace(",", "")) for topic, count in
            (part.rsplit(" ", 1) for part in found.group(1).split(", "))}


def check_step_topics(bag: dict, last, lost: dict) -> None:
    """The step topics of a bag: what it holds was sent (one incarnation, the episodes and
    steps the env counted, actions of the learner in range), and fewer observations than the
    env made only with a loss counted by the recorder."""
    observations = [m for _, m in bag["/observation"]]
    identity = Counter((m.incarnation, m.episode, m.step) for m in observations)
    assert observations and len({i[0] for i in identity}) == 1
    assert all(1 <= e <= last.episodes_started for (_, e, _) in identity)
    new_steps = sum(1 for (_, _, step) in identity if step >= 1)
    assert new_steps <= last.applied_steps
    assert new_steps == last.applied_steps or lost.get("/observation", 0) > 0, \
        f"{last.applied_steps - new_steps} observations missing and no loss counted"
    actions = [m for _, m in bag["/action"]]
    assert actions and {m.agent for m in actions} == {"t_learner"}
    assert all(0 <= m.action < 2 * N + 1 for m in actions if m.action != Action.END_OF_EPISODE)
    if lost:
        print(f"\nthe recorder fell behind and lost (and counted) {lost}")


def wait_for_the_recorder(ros, probe, recorder, topics) -> None:
    """Until the recorder's subscriptions are in the graph (it logs first, then spins)."""
    def up():
        assert recorder.running(), f"the recorder stopped:\n{recorder.log()}"
        return all(probe.count_subscribers(t) >= 1 for t in topics)

    ros.spin_until(up, 30.0, f"the recorder's subscriptions on {', '.join(topics)}")


def wait_for_log(ros, proc, text: str, timeout: float = 30.0) -> None:
    ros.spin_until(lambda: text in proc.log(), timeout, f"{proc.label} to log {text!r}")


@pytest.mark.timeout(150)
@pytest.mark.parametrize("steps", [False, True], ids=["default_topics", "step_topics"])
def test_a_bag_of_a_run_holds_every_message_the_env_counted(ros, procs, tmp_path, steps):
    """The default topics: every message, checked against the env's counts. The step
    topics: their publishers keep the last 10 (STEP_QOS), under 2 ms at the loop's full
    rate, so a recorder that falls behind longer loses the older ones; every message it
    has is one the env or learner sent, and a loss is never silent (it counts them)."""
    out = tmp_path / "run1"
    probe = ros.node("probe")
    recorder = procs.start("tlearn_ros", "recorder", params={"output": str(out),
                                                            "steps": steps})
    wait_for_the_recorder(ros, probe, recorder, ("episode_stats", "env_stats")
                          + (("observation", "action") if steps else ()))
    reports = collect(probe, EpisodeStats, "episode_stats", qos.STATS_QOS)
    # a volatile topic is recorded from when the recorder matched its publisher: the
    # learner, then the env (held paused), are matched before the loop starts
    learner = procs.start("tlearn_agent", "t_learner", params={"seed": 5})
    wait_for_log(ros, recorder, "/episode_stats: 1 publisher(s) matched")
    env = procs.start("tlearn_env", "env_node", params={"n": N, "seed": 5, "paused": True,
                                                       "stats_period": 0.2})
    wait_for_log(ros, recorder, "/env_stats: 1 publisher(s) matched")
    if steps:
        wait_for_log(ros, recorder, "/observation: 1 publisher(s) matched")
    env_params = ParamClient(ros, probe, "env")
    assert all(r.successful for r in env_params.set(paused=False))
    ros.spin_until(lambda: len(reports) >= EPISODES, 90.0, f"{EPISODES} episodes reported")

    # the learner first (its last report lingers out), then the env is paused: it reports
    # its counts once more and publishes nothing after; then it stops, the recorder last
    stopped = time.time_ns()
    assert_clean_exit(learner, processes.stop(learner.popen))
    assert all(r.successful for r in env_params.set(paused=True))
    assert_clean_exit(env, processes.stop(env.popen))
    assert_clean_exit(recorder, processes.stop(recorder.popen))
    assert f"wrote {out}: " in recorder.log()
    lost = lost_on_the_way(recorder.log())
    assert not {"/episode_stats", "/env_stats"} & set(lost), lost  # their publishers keep 1000
    assert out.is_dir() and not (tmp_path / "run1.partial").exists()

    types, bag = read_bag(out)
    assert types == {"/episode_stats": "tlearn_msgs/msg/EpisodeStats",
                     "/env_stats": "tlearn_msgs/msg/EnvStats",
                     **({"/observation": "tlearn_msgs/msg/Observation",
                         "/action": "tlearn_msgs/msg/Action"} if steps else {})}
    stats = [m for _, m in bag["/env_stats"]]
    last = stats[-1]  # published as the env paused: its final counts
    assert last.header.stamp.sec * 10**9 + last.header.stamp.nanosec >= stopped
    assert last.copies == 1 and last.applied_steps > EPISODES
    for a, b in zip(stats, stats[1:]):
        assert b.applied_steps >= a.applied_steps and b.episodes_started >= a.episodes_started

    if steps:
        check_step_topics(bag, last, lost)
        return

    # episode_stats: one per episode ended (the last one started has not), in order
    episodes = [m for _, m in bag["/episode_stats"]]
    assert [m.episode for m in episodes] == list(range(1, last.episodes_started))
    assert {m.agent for m in episodes} == {"t_learner"}
    assert all(m.steps >= 1 and m.final_state in TERMINAL and not m.truncated
               and m.policy_converged in ("true", "false", "unknown") for m in episodes)
    totals = [m.total_steps for m in episodes]
    assert totals == [sum(m.steps for m in episodes[:i + 1]) for i in range(len(episodes))]
    assert [(m.episode, m.total_steps) for m in episodes[:len(reports)]] == \
        [(m.episode, m.total_steps) for m in reports[:len(episodes)]]  # as the probe got them

    # receive times: in order, from the run's start on
    stamps = [t for messages in bag.values() for t, _ in messages]
    assert all(t > 0 for t in stamps)
    for messages in bag.values():
        assert [t for t, _ in messages] == sorted(t for t, _ in messages)


def test_the_recorder_refuses_what_it_cannot_do_in_one_line(procs, tmp_path):
    existing = tmp_path / "old"
    existing.mkdir()
    for params, expected in [
            ({}, "parameter output: give the bag folder to make"),
            ({"output": str(existing)}, f"{existing} exists already: bags are never written "
                                        "over"),
            ({"output": str(tmp_path / "new"), "storage": "rosbag1"},
             "parameter storage: one of mcap, sqlite3, got 'rosbag1'"),
            ({"output": str(tmp_path / "new"), "topics": "[ 'bad name' ]"},
             "parameter topics: 'bad name' is not a topic name"),
            ({"output": str(tmp_path / "new"), "topic": "[a]"}, "no such parameter: topic")]:
        proc = procs.start("tlearn_ros", "recorder", params=params)
        assert proc.wait(30.0) == 2, proc.log()
        lines = [line for line in proc.log().splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith("[recorder] cannot start: "), lines
        assert expected in lines[0], lines
    assert sorted(p.name for p in tmp_path.iterdir()) == ["logs", "old"]  # nothing made


@pytest.mark.timeout(90)
def test_a_topic_of_any_type_is_recorded_once_a_publisher_shows_it(ros, procs, tmp_path):
    out = tmp_path / "chatter_bag"
    recorder = procs.start("tlearn_ros", "recorder", namespace="/demo", params={
        "output": str(out), "topics": "[chatter, env_stats]", "storage": "sqlite3"})
    probe = ros.node("talker", namespace="/demo")
    wait_for_the_recorder(ros, probe, recorder, ("env_stats",))
    latched = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pub = probe.create_publisher(String, "chatter", latched)
    for i in range(5):
        pub.publish(String(data=f"hello {i}"))
    ros.wait_matched(pub)  # the recorder saw the type and subscribed (transient local too)
    log = recorder.log()
    assert "waiting for a publisher to show the type of /demo/chatter" in log
    ros.spin_until(lambda: "recording /demo/chatter (std_msgs/msg/String) too" in
                   recorder.log(), 10.0, "the recorder's word that it records chatter")
    pub.publish(String(data="hello 5"))
    ros.spin_until(lambda: False, 0.5, fail=False)  # the last one on its way
    recorder.signal(signal.SIGTERM)
    assert_clean_exit(recorder, recorder.wait(30.0))
    types, bag = read_bag(out)
    assert types == {"/demo/chatter": "std_msgs/msg/String",
                     "/demo/env_stats": "tlearn_msgs/msg/EnvStats"}
    assert [m.data for _, m in bag["/demo/chatter"]] == [f"hello {i}" for i in range(6)]
    assert sorted(p.name for p in out.iterdir()) == ["chatter_bag.db3", "metadata.yaml"]


@pytest.mark.timeout(180)
def test_scripts_run_record_writes_a_bag_per_pair(domain_id, tmp_path):
    out = tmp_path / "run"
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
    done = subprocess.run([sys.executable, "-m", "tlearn_agent.side_by_side", "--record",
                           "--budget", "1500", "--after", "0", "--timeout", "120",
                           "--out", str(out)], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=170)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    for ns in ("t_learning", "q_learning"):
        bag = out / "bags" / ns
        assert f"bag of /{ns}: {bag} (" in done.stdout
        types, messages = read_bag(bag)
        assert types == {f"/{ns}/episode_stats": "tlearn_msgs/msg/EpisodeStats",
                         f"/{ns}/env_stats": "tlearn_msgs/msg/EnvStats"}
        episodes = [m.episode for _, m in messages[f"/{ns}/episode_stats"]]
        assert episodes and episodes == list(range(1, len(episodes) + 1))
        # env_stats come once a second: a pair can spend its budget before the first
        assert all(m.copies == 1 for _, m in messages[f"/{ns}/env_stats"])
    again = subprocess.run([sys.executable, "-m", "tlearn_agent.side_by_side", "--record",
                            "--out", str(out)], cwd=REPO, env=env, capture_output=True,
                           text=True, timeout=60)
    assert again.returncode == 2 and "bags are never written over" in again.stderr


def test_scripts_run_help_says_how_to_record():
    help_text = subprocess.run([sys.executable, "-m", "tlearn_agent.side_by_side", "--help"],
                               cwd=REPO, capture_output=True, text=True, timeout=60).stdout
    assert "--record [TOPIC ...]" in help_text and "--record-steps" in help_text
