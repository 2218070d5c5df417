"""Nodes composed in one process (``ros2 run tlearn_agent composed``) against the same nodes
as processes of their own: with the same seeds the lock-step protocol makes the run
independent of timing, so both must give the same episodes, step for step. Checked for the
decomposition (env, t_learner act:=false, skill_controller) and for env + t_learner, with
the single-threaded executor and with the events executor; and what the composed
executable refuses."""

from __future__ import annotations

import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_helpers import ParamClient, collect
from tlearn_msgs.msg import EnvStats, EpisodeStats
from tlearn_ros import processes, qos

#: Episodes reported before a run stops (balance beam n = 4: a few thousand steps, a few
#: seconds each way). A report can be lost on the way here when the composed nodes run
#: faster than this process takes them, and come again too late: of the first EPISODES,
#: both runs must have reported at least COMMON.
EPISODES, COMMON = 300, 150
FIRST = set(range(1, EPISODES + 1))
#: Seconds to wait for reports lost on the way to come again (Fast DDS's heartbeat: 3 s).
REPAIR = 5.0
#: What the reports are taken with: reliable, a deep queue (fewer drops than STEP_QOS).
REPORTS_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)

DECOMPOSITION = (("tlearn_env", "env_node", {"n": 4, "paused": True}),
                 ("tlearn_agent", "t_learner", {"act": False}),
                 ("tlearn_agent", "skill_controller", {}))
T_PAIR = (("tlearn_env", "env_node", {"n": 4, "paused": True}),
          ("tlearn_agent", "t_learner", {}))


def episodes(ros, procs, nodes, start, agent: str, label: str) -> dict[int, tuple]:
    """Start ``nodes`` (``start(nodes)``), the env paused, until they and this process's
    subscriber are matched and each learner logged that it serves the env (a learner sums up
    episodes only while someone listens, and a goal_state that reaches the skill controller
    late makes it act without it: the run then depends on timing); then let the env go on,
    keep ``agent``'s episode reports until EPISODES came (and, for up to REPAIR seconds
    more, until episodes 1..EPISODES all have: one lost on the way comes again at the
    writer's next heartbeat), pause the env and check from the env_stats it sends then that
    no other agent answered, stop the nodes. Returns ``agent``'s reports by episode: steps,
    total_steps, final_state, return."""
    probe = ros.node(f"watch_{label}")
    stats = collect(probe, EpisodeStats, "episode_stats", REPORTS_QOS)
    env_stats = collect(probe, EnvStats, "env_stats", qos.RECORD_QOS)
    started = start(nodes)
    goals = any(executable == "skill_controller" for _, executable, _ in nodes)
    ros.spin_until(lambda: probe.count_publishers("episode_stats") >= 1
                   and probe.count_publishers("env_stats") >= 1
                   and probe.count_subscribers("observation") >= len(nodes) - 1
                   and (not goals or probe.count_subscribers("goal_state") >= 1), 60.0,
                   f"the nodes matched ({label})")
    # each learner serves the env (it took env_spec, is spinning, made its tables): one
    # still starting would miss the first goals and the skill controller act without them
    serving = {f"[{agent}]: env ", "[t_learner]: env "}
    ros.spin_until(lambda: all(text in "".join(proc.log() for proc in started)
                               for text in serving), 60.0, f"the learners serving ({label})")
    ros.spin_until(lambda: False, 1.0, fail=False)  # their side of the matching too
    env = ParamClient(ros, probe, "/env")
    assert all(r.successful for r in env.set(paused=False))

    def reported():
        for proc in started:
            assert proc.running(), f"{proc.label} died:\n{proc.log()}"
        return {m.episode for m in stats if m.agent == agent}

    ros.spin_until(lambda: len(reported()) >= EPISODES, 60.0,
                   f"{EPISODES} episodes of {agent} ({label})")
    ros.spin_until(lambda: reported() >= FIRST, REPAIR, fail=False)
    seen = len(env_stats)
    assert all(r.successful for r in env.set(paused=True))
    last = ros.spin_until(lambda: len(env_stats) > seen and env_stats[-1], 10.0,
                          f"the env_stats the pause sends ({label})")
    ignored = dict(zip(last.ignored_kinds, last.ignored_counts))
    # an action from a second node is another agent's, or stale once the first was applied
    # (one answer to a resent observation is stale too)
    assert last.applied_steps > 0 and "other_agent" not in ignored \
        and ignored.get("stale", 0) <= last.resent, \
        f"only the answering node sends actions: {ignored}, {last.resent} resent"
    for proc in started:
        assert processes.stop(proc.popen, timeout=10.0) == 0, proc.log()
    return {m.episode: (m.steps, m.total_steps, m.final_state, m.episode_return)
            for m in stats if m.agent == agent}


def assert_same_episodes(one: dict, other: dict) -> None:
    """The episodes both runs reported are the same, and most of the first EPISODES were."""
    common = sorted(set(one) & set(other) & FIRST)
    assert len(common) >= COMMON and common[0] == 1 and common[-1] >= EPISODES - 50, \
        (len(one), len(other), common[:3], common[-3:])
    different = [(e, one[e], other[e]) for e in common if one[e] != other[e]]
    assert not different, f"{len(different)} of {len(common)} episodes differ: {different[:3]}"


def apart(procs, common: dict):
    """Start the nodes as processes of their own."""
    def start(nodes):
        return [procs.start(package, executable, params={**common, **params})
                for package, executable, params in nodes]
    return start


def composed(procs, common: dict):
    """Start the nodes composed in one process, with the rules aimed at each
    (``-p t_learner:act:=false``)."""
    def start(nodes):
        aimed = {f"{'env' if executable == 'env_node' else executable}:{key}": value
                 for _, executable, params in nodes for key, value in params.items()}
        argv = [str(processes.executable("tlearn_agent", "composed")),
                *(executable for _, executable, _ in nodes),
                *processes.ros_args("", {**common, **aimed})]
        return [procs.spawn(argv, "composed")]
    return start


@pytest.mark.timeout(150)
@pytest.mark.parametrize("executor", ["single", "events"])
def test_the_decomposition_composed_gives_the_episodes_it_gives_apart(ros, procs, executor):
    common = {"seed": 2, "executor": executor}
    one = episodes(ros, procs, DECOMPOSITION, apart(procs, common), "skill_controller",
                   "apart")
    other = episodes(ros, procs, DECOMPOSITION, composed(procs, common), "skill_controller",
                     "composed")
    assert_same_episodes(one, other)


@pytest.mark.timeout(150)
def test_env_and_t_learner_composed_give_the_episodes_they_give_apart(ros, procs):
    common = {"seed": 1}
    one = episodes(ros, procs, T_PAIR, apart(procs, common), "t_learner", "apart")
    other = episodes(ros, procs, T_PAIR, composed(procs, common), "t_learner", "composed")
    assert_same_episodes(one, other)


def refused(procs, *args: str) -> str:
    """Run the composed executable with ``args``: it must exit 2; returns its output."""
    proc = procs.spawn([str(processes.executable("tlearn_agent", "composed")), *args],
                       "composed_refused")
    assert proc.wait(60.0) == 2, proc.log()
    return proc.log()


@pytest.mark.timeout(120)
def test_what_the_composed_executable_refuses(procs):
    assert "no executable 't_lerner' to compose" in refused(procs, "env_node", "t_lerner")
    assert "compose one env" in refused(procs, "t_learner")
    assert "named twice" in refused(procs, "env_node", "t_learner", "t_learner")
    assert "batch_env does not serve t_learner" in refused(procs, "batch_env", "t_learner")
    assert "composed nodes keep their own names" in refused(
        procs, "env_node", "t_learner", "--ros-args", "-r", "__node:=x")
    out = refused(procs, "env_node", "t_learner", "--ros-args", "-p", "alpah:=0.5")
    assert "no such parameter in any node of this process: alpah (nearest: alpha" in out, out
    out = refused(procs, "env_node", "t_learner", "--ros-args", "-p", "env:alpha:=0.5")
    assert "[env] cannot start: no such parameter: alpha" in out, out
    out = refused(procs, "env_node", "t_learner", "skill_controller", "--ros-args",
                  "-r", "__ns:=/refused")
    assert "must leave the answers to it: -p t_learner:act:=false" in out, out
    out = refused(procs, "env_node", "t_learner", "--ros-args", "-p", "env:executor:=events")
    assert "spin on one executor" in out and "env events, t_learner single" in out, out
