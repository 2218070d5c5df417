"""The ceilings' processes and the goal_state listener: child processes of the bench, run
like the nodes (``node_main.run``).

    python -m bench.pingpong {ping,pong,relay_goal,relay_action,listen} --executor single
        [--like-nodes] [--busy-wait SECONDS] [--step-times DIR] [--takes-ping]
        --ros-args -r __ns:=/bench_pingpong

The ping-pong: ``ping`` (Observation on ``ping``) and ``pong`` (Action back on ``pong``). The
three-process ring, the ceiling of the goal-state hand-off (env -> T-learner -> skill
controller -> env): ``ping``, then ``relay_goal`` (a GoalState on ``goal_state`` for each
ping, as the T-learner names a goal), then ``relay_action`` (an Action on ``pong`` for each
goal, as the skill controller answers), back to ``ping``. ``relay_action --takes-ping``: the
third process also takes every ``ping`` (and drops it), as the skill controller takes each
observation: the ring with the hand-off's four deliveries a step.

``--like-nodes``: spun as the nodes are (the step topic through the ``StepWaiter``, with the
nodes' default busy_wait, or ``--busy-wait SECONDS``); without it, by the executor alone
(plain rclpy). ``--step-times DIR``: the steps timed (``profiling.TimedStepWaiter``), the
medians written to DIR.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rclpy.node import Node
from tlearn_core.lockstep import Obs
from tlearn_msgs.msg import Action, EnvStats, GoalState, Observation
from tlearn_ros import messages, node_main, parameters, qos, spinning

from bench.profiling import TimedStepWaiter

#: Seconds between the ``env_stats`` reports of the ping (and of the measured envs).
STATS_PERIOD = 0.1


#: The seconds a process spun as the nodes spin polls for its next message (``--busy-wait``;
#: by default the nodes' default).
busy_wait = parameters.BUSY_WAIT_DEFAULT


def _run(name: str, executor_name: str, like_nodes: bool, work,
         step_times: Path | None = None) -> int:
    """Run a node ``name`` whose topics ``work(node)`` makes, as the nodes run."""
    def make() -> Node:
        node = Node(name)
        node.executor_name = executor_name
        node.busy_wait = busy_wait if like_nodes else 0.0
        work(node)
        return node

    if step_times is None:
        return node_main.run(make)
    return node_main.run(make, waiter_class=TimedStepWaiter.writing_to(step_times))


def pong(executor_name: str, like_nodes: bool, step_times: Path | None = None) -> int:
    """One side of the ping-pong: answers each ``ping`` Observation with a ``pong`` Action."""
    def work(node) -> None:
        pub = node.create_publisher(Action, "pong", qos.STEP_QOS)

        def on_ping(msg: Observation) -> None:
            answer = Action()
            answer.episode, answer.step, answer.action = msg.episode, msg.step, 0
            answer.agent = "bench_pong"
            pub.publish(answer)

        sub = node.create_subscription(Observation, "ping", on_ping, qos.STEP_QOS)
        if like_nodes:
            spinning.step_subscription(node, sub)

    return _run("bench_pong", executor_name, like_nodes, work, step_times)


def ping(executor_name: str, like_nodes: bool, step_times: Path | None = None) -> int:
    """The other side: sends the next ``ping`` on each ``pong`` and reports its round trips
    on ``env_stats`` (as ``applied_steps``) every ``STATS_PERIOD`` s, as an env reports its
    steps, so both kinds of pair are measured alike. Holds the next ping while its
    ``paused`` parameter is true, as the env does."""
    def work(node) -> None:
        pub = node.create_publisher(Observation, "ping", qos.STEP_QOS)
        stats_pub = node.create_publisher(EnvStats, "env_stats", qos.STEP_QOS)
        count = [0]
        template = messages.obs_to_msg(Obs(1, 0, 1), node)

        paused = [False]  # the env's "paused": the next ping is held while true
        timers = []  # rest while paused, as the env's do

        def on_pong(msg: Action) -> None:
            if msg.step != template.step:
                return  # the answer to a re-sent ping
            count[0] += 1
            template.step = count[0]
            if not paused[0]:
                pub.publish(template)

        def after_set(params) -> None:
            for p in params:
                if p.name == "paused" and p.value != paused[0]:
                    paused[0] = p.value
                    if p.value:  # one report as it pauses, then its timers rest
                        report()
                        for timer in timers:
                            timer.cancel()
                    else:
                        for timer in timers:
                            timer.reset()
                        pub.publish(template)

        node.declare_parameter("paused", False)
        node.add_post_set_parameters_callback(after_set)
        seen = [-1]

        def resend_if_stalled() -> None:
            # the first ping can be lost while discovery completes on the other side
            if seen[0] == count[0] and not paused[0]:
                pub.publish(template)
            seen[0] = count[0]

        def report() -> None:
            stats_pub.publish(messages.env_stats_to_msg(1, 1, count[0], {"applied": count[0]},
                                                      (), node))

        timers[:] = (node.create_timer(0.5, resend_if_stalled),
                     node.create_timer(STATS_PERIOD, report))
        sub = node.create_subscription(Action, "pong", on_pong, qos.STEP_QOS)
        if like_nodes:
            spinning.step_subscription(node, sub)

    return _run("bench_ping", executor_name, like_nodes, work, step_times)


def relay_goal(executor_name: str, like_nodes: bool, step_times: Path | None = None) -> int:
    """The ring's second process, in the T-learner's place: answers each ``ping``
    Observation with a GoalState on ``goal_state`` for the same (episode, step), a goal and
    a row of two successors, as the T-learner's goal messages are on the beam."""
    def work(node) -> None:
        pub = node.create_publisher(GoalState, "goal_state", qos.STEP_QOS)
        goal = GoalState()
        goal.successors, goal.successor_values = [2, 3], [0.0, 0.0]

        def on_ping(msg: Observation) -> None:
            goal.episode, goal.step, goal.state = msg.episode, msg.step, msg.state
            goal.goal_state = 2
            pub.publish(goal)

        sub = node.create_subscription(Observation, "ping", on_ping, qos.STEP_QOS)
        if like_nodes:
            spinning.step_subscription(node, sub)

    return _run("bench_relay_goal", executor_name, like_nodes, work, step_times)


def relay_action(executor_name: str, like_nodes: bool, step_times: Path | None = None,
                 takes_ping: bool = False) -> int:
    """The ring's third process, in the skill controller's place: answers each
    ``goal_state`` with a ``pong`` Action for the same (episode, step), back to the ping.
    ``takes_ping``: it also takes each ``ping`` Observation, through the same wait set, and
    drops it, as the controller takes each observation."""
    def work(node) -> None:
        pub = node.create_publisher(Action, "pong", qos.STEP_QOS)
        answer = Action(agent="bench_relay_action")

        def on_goal(msg: GoalState) -> None:
            answer.episode, answer.step, answer.action = msg.episode, msg.step, 0
            pub.publish(answer)

        subs = [node.create_subscription(GoalState, "goal_state", on_goal, qos.STEP_QOS)]
        if takes_ping:
            subs.append(node.create_subscription(Observation, "ping", lambda msg: None,
                                                 qos.STEP_QOS))
        if like_nodes:
            for sub in subs:
                spinning.step_subscription(node, sub)

    return _run("bench_relay_action", executor_name, like_nodes, work, step_times)


def listen(executor_name: str, like_nodes: bool = False, step_times: Path | None = None) -> int:
    """A downstream user of ``goal_state``, in a process of its own as a skill controller or
    ``ros2 topic echo`` would be: takes every message (through the same wait set as the
    nodes' step topics) and does nothing with it. It blocks while it waits rather than
    polling: a third process polling on two cores slows the loop more than it listens."""
    def work(node) -> None:
        spinning.step_subscription(node, node.create_subscription(
            GoalState, "goal_state", lambda msg: None, qos.STEP_QOS))

    return _run("bench_listener", executor_name, False, work, step_times)


ROLES = {"ping": ping, "pong": pong, "relay_goal": relay_goal, "relay_action": relay_action,
         "listen": listen}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.pingpong", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("role", choices=sorted(ROLES))
    p.add_argument("--executor", default="single", choices=spinning.EXECUTORS)
    p.add_argument("--like-nodes", action="store_true")
    p.add_argument("--step-times", type=Path, metavar="DIR")
    p.add_argument("--takes-ping", action="store_true",
                   help="relay_action: also take every ping (the ring with the hand-off's "
                        "four deliveries a step)")
    p.add_argument("--busy-wait", type=float, metavar="SECONDS",
                   help="with --like-nodes: poll this long for the next message (default: "
                        "the nodes' default busy_wait)")
    argv = sys.argv[1:] if argv is None else list(argv)
    if "--ros-args" in argv:  # the namespace: rclpy reads it from sys.argv
        argv = argv[:argv.index("--ros-args")]
    args = p.parse_args(argv)
    if args.busy_wait is not None:
        global busy_wait
        busy_wait = args.busy_wait
    if args.takes_ping and args.role != "relay_action":
        p.error("--takes-ping is relay_action's only")
    if args.takes_ping:
        return relay_action(args.executor, args.like_nodes, args.step_times, takes_ping=True)
    return ROLES[args.role](args.executor, args.like_nodes, args.step_times)


if __name__ == "__main__":
    sys.exit(main())
