#!/usr/bin/env python3
"""An env node written apart from this project, from the protocol as documented (the .msg
comments of tlearn_msgs and docs/protocol.md) alone: rclpy and tlearn_msgs, nothing of
tlearn_env or of tlearn_core's lock-step code. The system test test_protocol_env.py runs it
as a script beside a t_learner:

    python tests/support/protocol_env.py [--seed S] [--drop-every K] [--no-reference] \
        [--ros-args -r __ns:=/x]

Its model, a chain of its own: states 1 .. 5 in a row, 6 the goal (terminal, reward 1 on
entering it, 0 elsewhere); three actions: 0 "shuffle" (to s + 1 or stay, even odds), 1 "back"
(to s - 1, at 1 stay), 2 "skilled" (a*: to s + 1, surely). Episodes start at 1 and are cut
after MAX_STEPS steps (the last observation truncated: not terminal, answered as terminal).
With gamma 0.85 the skilled action alone is optimal at every state 1 .. 5: the env says so
on convergence_reference.

What it does that the project's envs do not: a re-send carries a fresh stamp (the stamp never
identifies an observation: (incarnation, episode, step) does), and every ``--drop-every``-th
answer is dropped the first time it comes, as if lost, so the observation is re-sent. One
line per ended episode on stdout (``episode E: S steps, terminal|truncated``) and a summary
at the end, for the test to compare with what the learner reports.
"""

from __future__ import annotations

import argparse
import random
import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from tlearn_msgs.msg import Action, ConvergenceReference, EnvSpec, Observation

N_STATES, N_ACTIONS, GOAL, A_STAR = 6, 3, 6, 2
MAX_STEPS = 8
GAMMA = 0.85
RESEND_PERIOD = 0.3  # seconds

LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
STEPS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                   reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.VOLATILE)


def outcome(state: int, action: int, rng: random.Random) -> int:
    """The next state of the chain."""
    if action == A_STAR:
        return state + 1
    if action == 0:
        return state + 1 if rng.random() < 0.5 else state
    return max(1, state - 1)


class ChainEnv(Node):
    def __init__(self, seed: int, drop_every: int, reference: bool):
        super().__init__("env")
        self.rng = random.Random(seed)
        self.drop_every = drop_every
        self.incarnation = random.SystemRandom().randrange(1, 2**32)
        self.episode, self.step, self.state = 0, 0, 1
        self.terminal = self.truncated = False
        self.previous_state, self.action, self.reward = -1, -1, 0.0
        self.answers = self.dropped = self.resent = self.applied = 0
        self.last_dropped: tuple[int, int] | None = None

        spec = EnvSpec(incarnation=self.incarnation, model="protocol_chain", n=0,
                       n_states=N_STATES, n_actions=N_ACTIONS,
                       state_labels=[f"chain {s}" for s in range(1, GOAL)] + ["goal"],
                       start_state=1, start_states=[1], start_probabilities=[1.0],
                       terminal_states=[GOAL], a_star=A_STAR, max_episode_steps=MAX_STEPS,
                       max_successors=2, accepts_first_action=False)
        self.create_publisher(EnvSpec, "env_spec", LATCHED).publish(spec)
        optimal = [a == A_STAR for _ in range(1, GOAL) for a in range(N_ACTIONS)]
        if reference:  # an env that does not know its model (a robot's) publishes none
            msg = ConvergenceReference(
                incarnation=self.incarnation, gamma=GAMMA, n_actions=N_ACTIONS,
                check_states=list(range(1, GOAL)), optimal_actions=optimal, shift_state=-1,
                shift_to=-1, shift_alternative=-1)
            msg.header.stamp = self.get_clock().now().to_msg()
            self.reference_pub = self.create_publisher(ConvergenceReference,
                                                       "convergence_reference", LATCHED)
            self.reference_pub.publish(msg)
        self.obs_pub = self.create_publisher(Observation, "observation", STEPS)
        self.create_subscription(Action, "action", self.on_action, STEPS)
        self.last_sent = time.monotonic()
        self.create_timer(RESEND_PERIOD / 3, self.on_timer)
        self.start_episode()

    def start_episode(self) -> None:
        self.episode += 1
        self.step, self.state, self.reward = 0, 1, 0.0
        self.terminal = self.truncated = False
        self.previous_state = self.action = -1
        self.publish()

    def publish(self) -> None:
        """The current observation, stamped now (a re-send too: a fresh stamp)."""
        msg = Observation(incarnation=self.incarnation, episode=self.episode, step=self.step,
                          state=self.state, reward=self.reward, terminal=self.terminal,
                          truncated=self.truncated, previous_state=self.previous_state,
                          action=self.action)
        msg.header.stamp = self.get_clock().now().to_msg()
        self.obs_pub.publish(msg)
        self.last_sent = time.monotonic()

    def on_timer(self) -> None:
        if time.monotonic() - self.last_sent >= RESEND_PERIOD:
            self.resent += 1
            self.publish()

    def on_action(self, msg: Action) -> None:
        if (msg.episode, msg.step) != (self.episode, self.step):
            return  # not an answer to the current observation: ignored
        self.answers += 1
        key = (msg.episode, msg.step)
        if self.drop_every and self.answers % self.drop_every == 0 and key != self.last_dropped:
            self.dropped += 1  # lost on the way, as it were: the observation is re-sent
            self.last_dropped = key
            return
        if self.terminal or self.truncated:
            if msg.action != Action.END_OF_EPISODE:
                return
            print(f"episode {self.episode}: {self.step} steps, "
                  f"{'terminal' if self.terminal else 'truncated'}", flush=True)
            self.start_episode()
            return
        if not 0 <= msg.action < N_ACTIONS:
            return
        nxt = outcome(self.state, msg.action, self.rng)
        self.previous_state, self.action = self.state, msg.action
        self.state, self.step = nxt, self.step + 1
        self.applied += 1
        self.reward = 1.0 if nxt == GOAL else 0.0
        self.terminal = nxt == GOAL
        self.truncated = not self.terminal and self.step >= MAX_STEPS
        self.publish()


def main(argv=None) -> int:
    argv = sys.argv if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--drop-every", type=int, default=50,
                        help="drop every K-th answer the first time it comes (0: none)")
    parser.add_argument("--no-reference", action="store_true",
                        help="publish no convergence_reference (as an env that does not know "
                             "its model)")
    args = parser.parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    rclpy.init(args=argv)
    node = ChainEnv(args.seed, args.drop_every, not args.no_reference)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        print(f"applied {node.applied} steps in {node.episode} episodes; dropped "
              f"{node.dropped} answers; re-sent {node.resent} observations", flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
