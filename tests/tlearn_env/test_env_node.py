"""The env node in this process (one rclpy context per test): the lock-step protocol over
topics, the resend timer, the reset service; and a learner node beside it in one executor."""

from __future__ import annotations

import time

import pytest
from rclpy.parameter import Parameter
from ros_helpers import collect, key, parameter_overrides, took_current
from tlearn_agent.t_learner_node import TLearnerNode
from tlearn_core.models import make
from tlearn_env.env_node import EnvNode
from tlearn_msgs.msg import Action, EnvSpec, EnvStats, Observation
from tlearn_msgs.srv import Reset
from tlearn_ros import messages, qos

A_STAR = 8  # balance beam, n = 4


def make_env(ros, **params):
    params = {"n": 4, "seed": 3, "resend_period": 60.0, **params}
    return ros.add(EnvNode(context=ros.context, parameter_overrides=parameter_overrides(
        **params)))


class Agent:
    """A probe that answers the env by hand over the ``action`` topic."""

    def __init__(self, ros, env, name="probe"):
        self.ros, self.env, self.name = ros, env, name
        self.node = ros.node(name)
        self.pub = self.node.create_publisher(Action, "action", 10)
        self.observations = collect(self.node, Observation, "observation")
        ros.wait_matched(self.pub)
        ros.wait_matched(self.observations.subscription)

    def answer(self, episode, step, action, expect, agent=None):
        """Publish one answer and wait until the env has judged it ``expect``."""
        before = self.env.env.counts[expect]
        msg = Action(episode=episode, step=step, action=action, agent=agent or self.name)
        self.pub.publish(msg)
        self.ros.spin_until(lambda: self.env.env.counts[expect] > before, 5.0,
                            f"the env to judge {msg} {expect!r} (counts {self.env.env.counts})")

    def step(self, action):
        """Answer the current observation with ``action``; the new current observation."""
        cur = self.env.env.current
        self.answer(cur.episode, cur.step, action,
                    "next_episode" if cur.terminal else "applied")
        return self.env.env.current


@pytest.mark.timeout(30)
def test_env_applies_only_the_answer_to_the_current_observation(ros):
    env = make_env(ros)
    agent = Agent(ros, env)
    start = env.env.current
    assert (start.episode, start.step, start.state) == (1, 0, 1)

    agent.answer(0, 0, 0, "stale")
    agent.answer(1, 1, 0, "future")
    agent.answer(2, 0, 0, "future")
    agent.answer(1, 0, 9, "out_of_range")
    agent.answer(1, 0, Action.END_OF_EPISODE, "out_of_range")
    assert env.env.current == start and env.env.counts["applied"] == 0

    agent.answer(1, 0, A_STAR, "applied")
    first = env.env.current
    assert (first.episode, first.step, first.previous_state, first.action) == (1, 1, 1, A_STAR)
    assert first.state in (2, 3)
    ros.spin_until(lambda: any(key(m) == (1, 1) for m in agent.observations), 5.0,
                   "observation (1, 1)")

    agent.answer(1, 0, A_STAR, "stale")  # the same answer again: not applied twice
    agent.answer(1, 1, 0, "other_agent", agent="intruder")  # the episode belongs to "probe"
    assert env.env.current == first

    while not env.env.current.terminal:  # a* never falls off the beam
        agent.step(A_STAR)
    end = env.env.current
    assert end.state in (14, 15) and end.step == 7
    agent.answer(end.episode, end.step, 0, "not_end_of_episode")
    assert env.env.current == end
    nxt = agent.step(Action.END_OF_EPISODE)
    assert (nxt.episode, nxt.step, nxt.state, nxt.previous_state) == (2, 0, 1, -1)

    assert dict(env.kinds.counts) == {"stale": 2, "future": 2, "out_of_range": 2,
                                    "other_agent": 1, "not_end_of_episode": 1}
    assert env.env.counts["applied"] == 7 and env.env.counts["next_episode"] == 1
    ros.spin_until(lambda: any(key(m) == (2, 0) for m in agent.observations), 5.0,
                   "observation (2, 0)")
    keys = [key(m) for m in agent.observations]
    assert keys == sorted(set(keys)), f"each applied answer is observed once, in order: {keys}"
    assert keys == [(1, s) for s in range(1, 8)] + [(2, 0)]


@pytest.mark.timeout(30)
def test_env_resends_the_current_observation_when_nobody_answers(ros):
    period = 0.2
    env = make_env(ros, resend_period=period)
    probe = ros.node("listener")
    observations, arrived = [], []

    def on_observation(msg):
        observations.append(msg)
        arrived.append(time.monotonic())

    probe.create_subscription(Observation, "observation", on_observation, qos.STEP_QOS)
    ros.spin_until(lambda: len(observations) >= 4, 10.0, "4 (re)sent observations")
    assert {(key(m), m.state, m.previous_state, m.action) for m in observations} == \
        {((1, 0), 1, -1, -1)}, "a resend repeats the current observation"
    assert len({(m.header.stamp.sec, m.header.stamp.nanosec) for m in observations}) == 1, \
        "a resend keeps the stamp of the observation (when it was made)"
    assert env.env.counts["resent"] >= 3 and env.env.counts["applied"] == 0
    gaps = [b - a for a, b in zip(arrived[1:], arrived[2:])]  # the first may be a late join
    assert all(period * 0.8 <= gap < period + 1.0 for gap in gaps), gaps


def test_with_sim_time_and_no_clock_the_env_resends_reports_and_says_so(ros, capfd):
    # issue 17, case 3: the timers ran on ROS time, which stands still without /clock
    env = make_env(ros, resend_period=0.2, stats_period=0.3, use_sim_time=True)
    assert env.get_clock().ros_time_is_active
    probe = ros.node("listener")
    observations = collect(probe, Observation, "observation")
    stats = collect(probe, EnvStats, "env_stats")
    ros.spin_until(lambda: len(observations) >= 3 and len(stats) >= 2, 10.0,
                   "re-sent observations and env_stats without a clock")
    assert env.env.counts["resent"] >= 2
    assert observations[0].header.stamp.sec == 0, "stamps follow ROS time, which is 0 here"
    ros.spin_until(lambda: env.kinds.counts["no_clock"] >= 1, 5.0, "the word about /clock")
    assert "use_sim_time is true and nothing has come on /clock yet" in capfd.readouterr().err


@pytest.mark.timeout(30)
def test_learner_answers_a_resend_again_without_learning_twice(ros):
    env = make_env(ros, resend_period=0.1)
    learner = ros.add(TLearnerNode(context=ros.context,
                                   parameter_overrides=parameter_overrides(seed=1)))
    sent = []

    def lose_first_answer(reply, send=learner.send):
        sent.append(reply)
        if len(sent) > 1:
            send(reply)

    learner.send = lose_first_answer
    ros.spin_until(lambda: learner.loop is not None and learner.loop.last_key >= (1, 1), 10.0,
                   "the learner to take observation (1, 1)")
    loop = learner.loop
    assert env.env.counts["resent"] >= 1
    assert loop.counts["duplicate"] >= 1, loop.counts
    assert sent[0].step == 0 and sent[1] == sent[0], f"the resend got another answer: {sent}"
    assert env.env.counts["applied"] == 1
    assert loop.counts["taken"] == 2 and loop.total_steps == 1
    assert learner.learner.c_sa.sum() == 1, "the transition was learned more than once"


@pytest.mark.timeout(30)
def test_learner_takes_a_repeated_observation_once(ros):
    """Observations sent by hand: a repeat of a transition is answered with the same action
    and not learned again; one under the identity of an observation taken but with other
    content is ignored as invalid."""
    learner = ros.add(TLearnerNode(context=ros.context,
                                   parameter_overrides=parameter_overrides(seed=1)))
    probe = ros.node("fake_env")
    spec_pub = probe.create_publisher(EnvSpec, "env_spec", qos.LATCHED_QOS)
    spec_pub.publish(messages.spec_to_msg(make("balance_beam", 4), "balance_beam"))
    obs_pub = probe.create_publisher(Observation, "observation", qos.STEP_QOS)
    actions = collect(probe, Action, "action")
    ros.spin_until(lambda: learner.loop is not None, 10.0, "the learner to read env_spec")
    ros.wait_matched(obs_pub)
    ros.wait_matched(actions.subscription)

    def send(episode, step, state, previous_state=-1, action=-1, expect_answers=None):
        obs_pub.publish(Observation(episode=episode, step=step, state=state,
                                    previous_state=previous_state, action=action))
        if expect_answers is not None:
            ros.spin_until(lambda: len(actions) >= expect_answers, 5.0,
                           f"{expect_answers} answers")

    send(1, 0, 1, expect_answers=1)
    send(1, 1, 3, previous_state=1, action=A_STAR, expect_answers=2)
    send(1, 1, 3, previous_state=1, action=A_STAR, expect_answers=3)
    before = dict(learner.loop.counts)
    send(1, 0, 2)  # the identity of (1, 0), other content: ignored, not answered
    ros.spin_until(lambda: learner.loop.counts["invalid"] > before.get("invalid", 0), 5.0,
                   "the conflicting observation to be counted")
    send(1, 0, 1, expect_answers=4)  # taken before: known by its content, answered alike
    assert [key(m) for m in actions] == [(1, 0), (1, 1), (1, 1), (1, 0)]
    assert actions[1].action == actions[2].action and actions[3].action == actions[0].action
    assert learner.loop.counts["duplicate"] == 2 and learner.loop.counts["taken"] == 2
    assert learner.learner.c_sa[1, A_STAR] == 1 and learner.learner.c_sa.sum() == 1


@pytest.mark.timeout(30)
def test_reset_service_returns_the_step_zero_observation(ros):
    env = make_env(ros)
    agent = Agent(ros, env)
    client = agent.node.create_client(Reset, "reset")
    agent.step(A_STAR)  # episode 1 is under way

    response = ros.call(client, Reset.Request(use_seed=False))
    assert response.success, response.message
    obs = response.observation
    assert (obs.episode, obs.step, obs.state, obs.reward, obs.terminal, obs.previous_state,
            obs.action) == (2, 0, 1, 0.0, False, -1, -1)
    assert "episode 2" in response.message
    assert (env.env.current.episode, env.env.current.step) == (2, 0)
    ros.spin_until(lambda: any(key(m) == (2, 0) for m in agent.observations), 5.0,
                   "the step-0 observation of episode 2 on the topic")

    refused = ros.call(client, Reset.Request(use_seed=True, seed=-1))
    assert not refused.success and "seed" in refused.message, refused.message
    assert (env.env.current.episode, env.env.current.step) == (2, 0), "a refused reset resets"

    def trajectory(seed):
        response = ros.call(client, Reset.Request(use_seed=True, seed=seed))
        assert response.success and str(seed) in response.message, response.message
        states = []
        for _ in range(3):  # three episodes: a* from 1 (2 or 3), then action 0 (may fall)
            obs = agent.step(A_STAR)
            while not obs.terminal:
                states.append(obs.state)
                obs = agent.step(0)
            states.append(obs.state)
            agent.step(Action.END_OF_EPISODE)
        return states

    assert trajectory(7) == trajectory(7), "the same seed gives the same outcomes"


@pytest.mark.timeout(30)
def test_env_and_learner_in_one_executor_lose_no_step(ros):
    env = make_env(ros, resend_period=0.5)
    learner = ros.add(TLearnerNode(context=ros.context,
                                   parameter_overrides=parameter_overrides(seed=2)))
    ros.spin_until(lambda: env.env.episode > 50, 20.0, "50 episodes")
    ros.remove(env)  # freeze the env: nothing more is applied
    ros.spin_until(lambda: took_current(learner, env), 5.0,
                   "the learner to take the env's last observation")
    assert dict(env.kinds.counts) == {}, env.ignored_counts()
    assert learner.loop.total_steps == env.env.counts["applied"]
    assert learner.learner.c_sa.sum() == env.env.counts["applied"]
    assert learner.loop.counts["stale"] == learner.loop.counts["invalid"] == 0


@pytest.mark.timeout(30)
def test_a_paused_env_holds_its_next_observation_and_sends_it_when_it_carries_on(ros):
    env = make_env(ros, resend_period=0.1, stats_period=0.05)
    agent = Agent(ros, env)
    reports = collect(ros.node("stats_probe"), EnvStats, "env_stats", qos.RECORD_QOS)
    ros.spin_until(lambda: agent.observations and len(reports) > 2, 5.0,
                   "the first observation and env_stats reports")
    assert env.set_parameters([Parameter("paused", value=True)])[0].successful
    agent.step(A_STAR)  # still applied while paused
    held = env.env.current
    ros.spin_until(lambda: False, 0.2, fail=False)
    seen, resent, reported = len(agent.observations), env.env.counts["resent"], len(reports)
    ros.spin_until(lambda: False, 1.0, fail=False)  # ten resend periods, twenty stats periods
    assert len(agent.observations) == seen, "a paused env published"
    assert env.env.counts["resent"] == resent
    assert len(reports) == reported, "a paused env reported (its timers rest)"
    assert env.set_parameters([Parameter("paused", value=False)])[0].successful
    ros.spin_until(lambda: len(reports) > reported + 2, 5.0, "env_stats again")
    ros.spin_until(lambda: any(key(m) == held.key for m in agent.observations), 5.0,
                   "the held observation once the pause ends")
    out = [m for m in agent.observations if key(m) == held.key]
    assert out[0].state == held.state and out[0].previous_state == held.previous_state
    assert not env.set_parameters([Parameter("paused", value=3)])[0].successful
