"""The agent side of the lock-step protocol (``tlearn_core.agent.AgentLoop``), driven by
``LockStepEnv`` directly or through a lossy link: a terminal or truncated observation is
answered with END_OF_EPISODE or with the first action of the next episode, observations are
known by (incarnation, episode, step) and never by stamp, and nothing is lost or doubled.
"""

from __future__ import annotations

import numpy as np
import pytest
from core_helpers import drive, run_to_terminal
from tlearn_core import AgentLoop, QLearner, TLearner
from tlearn_core.lockstep import END_OF_EPISODE, LockStepEnv, Obs
from tlearn_core.models import balance_beam, solve


def loop_for(learner_class, mdp, start_state, **kwargs) -> AgentLoop:
    learner = learner_class(mdp.n_states, mdp.n_actions, rng=np.random.default_rng(1))
    return AgentLoop(learner, start_state=start_state, **kwargs)


def test_agent_answers_a_terminal_with_the_next_episodes_first_action():
    env = LockStepEnv(balance_beam(2, rng=np.random.default_rng(0)))
    agent = loop_for(TLearner, env.mdp, env.mdp.start_state)
    end = run_to_terminal(env)
    verdict, reply, summary = agent.on_observation(end)
    assert verdict == "new" and summary is not None and summary.episode == end.episode
    assert (reply.episode, reply.step) == (end.episode + 1, 0)
    assert 0 <= reply.action < env.mdp.n_actions
    assert agent.started is not None and agent.started.state == env.mdp.start_state
    # a re-sent terminal observation gets the same answer and is not learned again
    taken = agent.counts["taken"]
    assert agent.on_observation(end) == ("duplicate", reply, None)
    assert agent.counts["taken"] == taken
    assert agent.total_steps == summary.total_steps


@pytest.mark.parametrize("kwargs", [{"start_state": None}, {"start_state": 1, "defer": True}])
def test_agent_answers_end_of_episode_without_a_start_state_or_when_deferring(kwargs):
    env = LockStepEnv(balance_beam(2, rng=np.random.default_rng(0)))
    start = kwargs.pop("start_state")
    agent = loop_for(TLearner, env.mdp, start, **kwargs)
    end = run_to_terminal(env)
    _, reply, _ = agent.on_observation(end)
    assert (reply.episode, reply.step, reply.action) == (end.episode, end.step, END_OF_EPISODE)
    assert agent.started is None


@pytest.mark.parametrize("limit", [0, 4])
@pytest.mark.parametrize("first_action", [True, False])
@pytest.mark.parametrize("learner_class", [TLearner, QLearner])
def test_a_lossy_link_loses_and_doubles_no_step(learner_class, first_action, limit):
    """Every 5th observation and every 7th answer is dropped; the env re-sends its current
    observation when an answer does not come (as the node's timer does), with a fresh stamp.
    Every applied step is learned once; with a step limit, episodes are cut too."""
    env = LockStepEnv(balance_beam(3, rng=np.random.default_rng(2)), max_episode_steps=limit,
                      incarnation=5)
    agent = loop_for(learner_class, env.mdp, env.mdp.start_state if first_action else None)
    to_agent = to_env = 0
    pending = env.current
    for i in range(6000):
        to_agent += 1
        obs = pending._replace(stamp=i + 1)  # each sending stamped anew
        if to_agent % 5 == 0:
            pending = env.current  # lost on the way to the agent: the env re-sends
            continue
        _, reply, _ = agent.on_observation(obs)
        to_env += 1
        if reply is None or to_env % 7 == 0:
            pending = env.current  # no answer, or lost on the way back: a re-send
            continue
        env.answer(reply.episode, reply.step, reply.action, "agent")
        pending = env.current
    agent.on_observation(env.current)  # the last observation, delivered
    assert env.counts["applied"] > 1000
    assert agent.total_steps == env.counts["applied"]  # each applied step learned once
    assert agent.counts["duplicate"] > 0
    assert agent.counts.get("stale", 0) == agent.counts.get("invalid", 0) == 0
    if first_action:
        assert env.counts["first_action"] == env.counts["episodes"] - 1
    else:
        assert env.counts.get("first_action", 0) == 0


@pytest.mark.parametrize("start_state", [None, "start"])
def test_agent_hands_each_reply_to_send_once_before_keeping_its_books(start_state):
    """With ``send``, every reply the loop returns (actions, END_OF_EPISODE or the next
    episode's first action, the same reply again for a re-sent observation) was handed to
    ``send`` once; a mid-episode one before the step's books were kept (the observation
    not yet among the recent ones, its step not yet counted)."""
    env = LockStepEnv(balance_beam(2, rng=np.random.default_rng(0)))
    sent = []

    def send(reply):
        sent.append((reply, agent.total_steps, agent.current in agent.recent))

    agent = loop_for(TLearner, env.mdp, env.mdp.start_state if start_state else None,
                     send=send)
    returned, taken_before = [], []
    for i in range(400):
        obs = env.current
        steps = agent.total_steps
        verdict, reply, _ = agent.on_observation(obs)
        returned.append(reply)
        taken_before.append(None if obs.terminal else (steps, verdict))
        if i % 10 == 3:  # the env re-sends: the same reply again
            assert agent.on_observation(obs)[:2] == ("duplicate", reply)
            returned.append(reply)
            taken_before.append(None)
        env.answer(reply.episode, reply.step, reply.action, "a")
    assert [r for r, _, _ in sent] == returned
    for (reply, steps_then, remembered), before in zip(sent, taken_before):
        if before is None:
            continue  # a re-send (answered from the books) or a terminal
        steps, verdict = before
        assert verdict == "new" and steps_then == steps and not remembered, reply
    agent.on_observation(env.current)  # the last observation, delivered
    assert env.counts["applied"] == agent.total_steps


def test_deferred_agent_sends_when_it_acts():
    env = LockStepEnv(balance_beam(2, rng=np.random.default_rng(0)))
    sent = []
    agent = loop_for(TLearner, env.mdp, None, defer=True, send=sent.append)
    verdict, reply, _ = agent.on_observation(env.current)
    assert (verdict, reply, sent) == ("new", None, [])
    reply = agent.act_now()
    assert sent == [reply] and agent.act_now() is None and sent == [reply]


@pytest.mark.parametrize("start_certain", [True, False])
def test_the_hand_off_answers_an_episodes_end_with_the_next_ones_first_action(start_certain):
    """The decomposition in the core: a T-learner that does not answer names the goal of
    each observation (``on_learned``), a deferred skill controller acts toward it. Where
    the env starts every episode in one state, an episode's end is answered with the next
    episode's first action (the goal named for its start state, (episode + 1, 0)): the env
    publishes no step-0 observation after the first, and a re-sent end gets the same first
    action. Where it does not, the end is answered with END_OF_EPISODE."""
    from tlearn_core import SkillController

    mdp = balance_beam(3, rng=np.random.default_rng(2))
    env = LockStepEnv(mdp)
    start = mdp.start_state if start_certain else None
    named = []  # the (episode, step) of each goal the T-learner named, in order

    def name_goal(obs):  # the T-learner's goal_state, delivered before the observation is
        named.append(obs.key)
        controller.learner.set_goal(obs.state, t.learner.goal_row(obs.state)[0])

    def act_if_named(obs):  # the controller: the goal of this (episode, step) came first
        if named[-1] == obs.key:
            controller.act_now()

    t = loop_for(TLearner, mdp, start, answers=False, on_learned=name_goal)
    controller = loop_for(SkillController, mdp, start, defer=True, on_learned=act_if_named)
    ends, resent = 0, 0
    for _ in range(3000):
        obs = env.current
        assert t.on_observation(obs)[0] == "new"
        verdict, reply, _ = controller.on_observation(obs)
        reply = reply or controller.last_reply
        assert verdict == "new" and reply is not None
        if obs.ended:
            ends += 1
            want = (obs.episode + 1, 0) if start_certain else obs.key
            assert (reply.episode, reply.step) == want
            assert (named[-1] == want) == start_certain  # else no goal named for an end
            assert (reply.action == END_OF_EPISODE) == (not start_certain)
            if ends % 5 == 0:  # the env re-sends the end: the same answer, nothing learned
                steps = controller.total_steps
                assert controller.on_observation(obs)[:2] == ("duplicate", reply)
                assert t.on_observation(obs)[0] == "duplicate"
                assert controller.total_steps == steps
                resent += 1
        env.answer(reply.episode, reply.step, reply.action, "controller")
    assert ends > 100 and resent > 20
    assert env.counts.get("first_action", 0) == (ends if start_certain else 0)
    t.on_observation(env.current)  # the last observation, delivered
    controller.on_observation(env.current)
    assert t.total_steps == controller.total_steps == env.counts["applied"]
    step_zeros = sum(1 for key in named if key[1] == 0)
    assert step_zeros == ends + 1  # every episode's start named once


@pytest.mark.parametrize("on_policy", [False, True])
def test_a_goal_the_learning_cannot_change_is_named_before_the_learning(on_policy):
    """A T-learner that does not answer, with ``learning_can_wait`` (its node's): where
    learning the transition cannot change the goal row of the observed state, the goal is
    named before the learning, else after. The goals named, and the tables, are the same
    as a loop's that always learns first; the goals that went first are counted."""
    from tlearn_core import TConfig

    mdp = balance_beam(3, rng=np.random.default_rng(2))
    env, acts = LockStepEnv(mdp), np.random.default_rng(3)
    named = {"first": [], "after": []}
    loops = {}

    def hook(name):
        def on_learned(obs):
            learner = loops[name].learner
            named[name].append((obs.key, learner.goal_row(obs.state)[:2],
                                int(learner.c_sa.sum())))
        return on_learned

    for name in named:
        learner = TLearner(mdp.n_states, mdp.n_actions, TConfig(on_policy=on_policy),
                           rng=np.random.default_rng(1))
        wait = (lambda obs, learner=learner: learner.learning_keeps_goal_row(
            obs.previous_state, obs.state)) if name == "first" else None
        loops[name] = AgentLoop(learner, answers=False,
                                on_learned=hook(name), learning_can_wait=wait)
    for _ in range(4000):
        obs = env.current
        for loop in loops.values():
            assert loop.on_observation(obs)[0] == "new"
        action = END_OF_EPISODE if obs.ended else int(acts.integers(mdp.n_actions))
        env.answer(obs.episode, obs.step, action, "driver")
    first, after = named["first"], named["after"]
    assert [(key, goal) for key, goal, _ in first] == [(key, goal) for key, goal, _ in after]
    went_first = sum(1 for (_, _, a), (_, _, b) in zip(first, after) if a == b - 1)
    assert went_first + sum(1 for (_, _, a), (_, _, b) in zip(first, after) if a == b) \
        == len(first)
    assert went_first > len(first) // 2
    for name, table in loops["first"].learner.tables.items():
        assert np.array_equal(table, loops["after"].learner.tables[name]), name


class EveryCaseLoop(AgentLoop):
    """The loop without its short path for the common case."""

    on_observation = AgentLoop._on_any_observation


@pytest.mark.parametrize("kwargs", [{"start_state": "start"}, {"start_state": None},
                                    {"start_state": "start", "answers": False}])
@pytest.mark.parametrize("learner_class", [TLearner, QLearner])
def test_the_short_path_of_the_common_case_changes_nothing(learner_class, kwargs):
    """The same stream (lost and re-sent observations, strays that are stale, invalid or a
    NaN reward, an env restart) into the loop and into the loop without its short path:
    the same verdicts, replies, summaries, sends, counts, tables and state after each."""
    kwargs = dict(kwargs)
    mdp = balance_beam(3, rng=np.random.default_rng(4))
    start = mdp.start_state if kwargs.pop("start_state") else None
    sent = {"short": [], "every": []}
    loops = {name: cls(learner_class(mdp.n_states, mdp.n_actions,
                                     rng=np.random.default_rng(1)),
                       start_state=start, send=sent[name].append, **kwargs)
             for name, cls in (("short", AgentLoop), ("every", EveryCaseLoop))}
    general = []  # the observations the short path handed on
    every_case = loops["short"]._on_any_observation
    loops["short"]._on_any_observation = lambda obs: general.append(obs) or every_case(obs)
    env, stray_rng = LockStepEnv(mdp, max_episode_steps=5, incarnation=1), \
        np.random.default_rng(9)
    seen, outputs, stray = [], {name: [] for name in loops}, None
    for i in range(8000):
        obs = env.current
        draw = stray_rng.random()
        if draw < 0.02 and seen:  # the last stray again (the one a stale verdict keeps)
            obs = stray
        elif draw < 0.05 and seen:  # a stray from earlier
            obs = stray = seen[int(stray_rng.integers(0, len(seen)))]
        elif draw < 0.07:
            obs = obs._replace(state=mdp.n_states + 1)
        elif draw < 0.08:
            obs = obs._replace(reward=float("nan"))
        elif draw < 0.10 and seen:  # an earlier identity with other content
            obs = seen[int(stray_rng.integers(0, len(seen)))]
            obs = obs._replace(reward=obs.reward + 0.5)
        elif draw < 0.15:  # a re-send with a fresh stamp
            obs = obs._replace(stamp=i)
        if i in (3000, 6000):  # the env restarts: episodes count from 1 again
            env = LockStepEnv(mdp, max_episode_steps=5, incarnation=i)
            obs = env.current
            if i == 3000:  # told (a new env_spec); the second time known by the incarnation
                for loop in loops.values():
                    loop.env_restarted()
        seen.append(obs)
        replies = {}
        for name, loop in loops.items():
            out = loop.on_observation(obs)
            outputs[name].append((out, loop.started, loop._stale, loop.last_key, loop.current,
                                  loop.last_reply, loop._steps, loop._return, loop._episode))
            replies[name] = out[1]
        assert replies["short"] == replies["every"]
        reply = replies["short"]
        if reply is None:
            if not kwargs.get("answers", True):  # nobody answers: the env moves on by itself
                env.answer(env.current.episode, env.current.step,
                           END_OF_EPISODE if env.current.ended else 0, "other")
            continue
        if stray_rng.random() > 0.1:  # else lost: the env re-sends
            env.answer(reply.episode, reply.step, reply.action, "agent")
    assert outputs["short"] == outputs["every"]
    assert sent["short"] == sent["every"]
    short, every = loops["short"], loops["every"]
    assert short.counts == every.counts and short.total_steps == every.total_steps
    assert short.counts["taken"] > 3000 and short.counts["stale"] > 50
    assert short.counts["invalid"] > 100
    assert sum(o.truncated for o in seen) > 100
    if kwargs.get("answers", True):
        assert short.counts["duplicate"] > 50
        assert len(general) < 8000 - 2500  # the short path took most steps
        ended = sum(o.terminal for o in seen)
        handed_on = sum(o.terminal for o in general)
        if start is not None:  # most ends too, answered with the next episode's first action
            assert ended > 500 and handed_on < ended / 4
    else:
        assert len(general) == 8000  # an agent that does not answer: every case
    for name, table in short.learner.tables.items():
        assert np.array_equal(table, every.learner.tables[name]), name


@pytest.mark.parametrize("start_state", [True, False])
def test_an_episode_is_summed_up_only_when_wanted_and_nothing_else_changes(start_state):
    """``wants_summary`` is asked once an episode, after the answer; where it says no the
    episode's summary is None, and the replies, the other summaries and the tables are those
    of a loop that always sums up."""
    mdp = balance_beam(3, rng=np.random.default_rng(2))
    start = mdp.start_state if start_state else None
    asked = []

    def every_other() -> bool:
        asked.append(len(asked))
        return len(asked) % 2 == 0

    loops = {"always": loop_for(QLearner, mdp, start),
             "asked": loop_for(QLearner, mdp, start, wants_summary=every_other)}
    envs = {name: LockStepEnv(balance_beam(3, rng=np.random.default_rng(3))) for name in loops}
    summaries = {name: [] for name in loops}
    for _ in range(3000):
        replies = {}
        for name, loop in loops.items():
            obs = envs[name].current
            _, replies[name], summary = loop.on_observation(obs)
            if obs.terminal:
                summaries[name].append(summary)
            reply = replies[name]
            envs[name].answer(reply.episode, reply.step, reply.action, "a")
        assert replies["always"] == replies["asked"]
    ends = len(summaries["always"])
    assert ends > 100 and len(asked) == ends and all(summaries["always"])
    assert summaries["asked"][1::2] == summaries["always"][1::2]
    assert summaries["asked"][0::2] == [None] * len(summaries["asked"][0::2])
    for name, table in loops["always"].learner.tables.items():
        assert np.array_equal(table, loops["asked"].learner.tables[name]), name


def test_a_resend_with_a_fresh_stamp_is_a_duplicate_and_other_content_is_invalid():
    env = LockStepEnv(balance_beam(2, rng=np.random.default_rng(0)), incarnation=3)
    agent = loop_for(TLearner, env.mdp, None)
    first = env.current._replace(stamp=10)
    verdict, reply, _ = agent.on_observation(first)
    env.answer(*reply, "a")
    obs = env.current._replace(stamp=20)
    assert agent.on_observation(obs)[0] == "new"
    tables = {k: v.copy() for k, v in agent.learner.tables.items()}
    steps = agent.total_steps
    # the same observation stamped anew (or with the stamp of another one): a re-send
    for stamp in (21, 10, 0):
        assert agent.on_observation(obs._replace(stamp=stamp))[:2] == \
            ("duplicate", agent.last_reply)
    # other content under the same identity: invalid, named, never learned
    other = obs._replace(reward=obs.reward + 1.0, stamp=22)
    assert agent.on_observation(other) == ("invalid", None, None)
    assert "other content" in agent.problem(other) and "\n" not in agent.problem(other)
    assert agent.counts["duplicate"] == 3 and agent.counts["invalid"] == 1
    assert agent.total_steps == steps
    for name, table in agent.learner.tables.items():
        assert np.array_equal(table, tables[name]), name
    # two different observations that carry one stamp are both taken
    env.answer(*agent.last_reply, "a")
    assert agent.on_observation(env.current._replace(stamp=20))[0] == "new"


def test_a_new_incarnation_is_a_restarted_env_and_the_old_one_is_stale():
    mdp = balance_beam(2, rng=np.random.default_rng(0))
    old = LockStepEnv(mdp, incarnation=11)
    agent = loop_for(QLearner, mdp, None)
    for _ in range(30):  # some episodes of the old run
        _, reply, _ = agent.on_observation(old.current)
        old.answer(*reply, "a")
    stale_obs = old.current
    assert stale_obs.episode > 1
    new = LockStepEnv(mdp, incarnation=12)  # episodes from 1 again, without env_restarted
    assert agent.on_observation(new.current)[0] == "new"
    _, reply, _ = agent.on_observation(new.current)
    new.answer(*reply, "a")
    assert agent.on_observation(new.current)[0] == "new"
    # the restarted env's old run, heard again (a late message): stale
    assert agent.on_observation(stale_obs)[0] == "stale"
    assert agent.on_observation(stale_obs._replace(step=stale_obs.step + 1))[0] == "stale"


@pytest.mark.parametrize("start_state", [None, 1])
@pytest.mark.parametrize("learner_class", [TLearner, QLearner])
def test_a_truncated_observation_is_learned_as_non_terminal_and_ends_the_episode(
        learner_class, start_state):
    """The cut transition is learned as ``step(..., terminal=False, choose=False)`` then
    ``end_episode()``: the tables of a learner fed that way by hand, and not those of one
    that learns it as terminal; answered as a terminal one, summed up as truncated."""
    mdp = balance_beam(2, rng=np.random.default_rng(0))
    env = LockStepEnv(mdp, max_episode_steps=2, incarnation=4)
    agent = loop_for(learner_class, mdp, start_state)
    by_hand = {t: learner_class(mdp.n_states, mdp.n_actions, rng=np.random.default_rng(1))
               for t in (False, True)}
    trained = learner_class(mdp.n_states, mdp.n_actions, rng=np.random.default_rng(5))
    drive(trained, balance_beam(2, rng=np.random.default_rng(6)), 3000)  # values to bootstrap
    for learner in (agent.learner, *by_hand.values()):
        learner.load_tables(trained.tables)
    obs = env.current
    _, reply, _ = agent.on_observation(obs)
    for t, learner in by_hand.items():
        assert learner.select_action(obs.state) == reply.action
    env.answer(*reply, "a")
    obs = env.current
    _, reply, _ = agent.on_observation(obs)
    for t, learner in by_hand.items():
        assert learner.step(obs.previous_state, obs.action, obs.state, obs.reward, False) == \
            reply.action
    env.answer(*reply, "a")
    cut = env.current
    assert cut.truncated and not cut.terminal and cut.step == 2
    verdict, reply, summary = agent.on_observation(cut)
    for t, learner in by_hand.items():
        learner.step(cut.previous_state, cut.action, cut.state, cut.reward, t, False)
        learner.end_episode()
    for name, table in agent.learner.tables.items():
        assert np.array_equal(table, by_hand[False].tables[name]), name
    assert any(not np.array_equal(table, by_hand[True].tables[name])
               for name, table in agent.learner.tables.items())
    assert verdict == "new"
    assert summary.truncated and summary.steps == 2 and summary.final_state == cut.state
    assert summary.policy_converged is None  # no reference
    if start_state is None:
        assert reply == (cut.episode, cut.step, END_OF_EPISODE)
        assert env.answer(*reply, "a")[0] == "next_episode"
    else:
        assert (reply.episode, reply.step) == (cut.episode + 1, 0)
        assert agent.started == Obs(cut.episode + 1, 0, start_state, incarnation=4)
        assert env.answer(*reply, "a")[0] == "first_action"
    assert agent.on_observation(cut)[:2] == ("duplicate", reply)  # a re-send: alike


def test_convergence_is_unknown_until_a_reference_comes():
    mdp = balance_beam(2, rng=np.random.default_rng(0))
    env = LockStepEnv(mdp)
    agent = loop_for(TLearner, mdp, mdp.start_state)
    summaries = []
    for i in range(60000):
        if i == 2000:  # the reference comes after the spec, any time
            sol = solve(mdp, gamma=0.85)
            agent.set_reference(sol)  # (anything with optimal and check_states)
        obs = env.current
        _, reply, summary = agent.on_observation(obs)
        if summary is not None:
            summaries.append((i, summary.policy_converged))
        env.answer(*reply, "a")
    before = {c for i, c in summaries if i < 2000}
    after = [c for i, c in summaries if i >= 2000]
    assert before == {None}
    assert set(after) == {True, False} and after[-1] is True  # (after some 25,000 steps)
    agent.set_reference(None)
    assert agent.converged() is None
    agent.set_reference(sol.optimal, sol.check_states)
    assert agent.converged() is True
    with pytest.raises(ValueError, match="shape"):
        agent.set_reference(sol.optimal[1:], sol.check_states)
    with pytest.raises(ValueError, match="check states"):
        agent.set_reference(sol.optimal, [0])


@pytest.mark.parametrize("kwargs", [{"answers": False}, {"defer": True}])
@pytest.mark.parametrize("first", ["start", None])
@pytest.mark.parametrize("learner_class", [TLearner, QLearner])
def test_the_short_path_of_an_agent_that_does_not_answer_at_once_changes_nothing(
        learner_class, first, kwargs):
    """With ``on_learned`` (a T-learner with act:=false naming goals, a skill controller that
    acts when its goal came first), the next step of an episode under way takes a short
    path: the same stream into it and into the loop without it gives the same verdicts,
    replies, sends, calls of on_learned (with what the loop has learned at each, not its
    books: they are kept after), tables and
    state after each observation."""
    mdp = balance_beam(3, rng=np.random.default_rng(4))
    start = mdp.start_state if first else None
    sent = {"short": [], "every": []}
    learned = {"short": [], "every": []}
    loops = {}
    acts = np.random.default_rng(5)
    act_at = set(int(i) for i in np.nonzero(acts.random(9000) < 0.3)[0])  # acts on learning
    index = [0]

    def hook(name):
        def on_learned(obs):
            loop = loops[name]
            learned[name].append((obs, loop.current, loop.last_key, loop.last_reply,
                                  sum(float(t.sum()) for t in loop.learner.tables.values())))
            if kwargs.get("defer") and index[0] in act_at:
                loop.act_now()
        return on_learned

    for name, cls in (("short", AgentLoop), ("every", EveryCaseLoop)):
        loops[name] = cls(learner_class(mdp.n_states, mdp.n_actions,
                                        rng=np.random.default_rng(1)),
                          start_state=start, send=sent[name].append, on_learned=hook(name),
                          **kwargs)
    general = []
    every_case = loops["short"]._on_any_observation
    loops["short"]._on_any_observation = lambda obs: general.append(obs) or every_case(obs)
    env, stray_rng = LockStepEnv(mdp, max_episode_steps=5, incarnation=1), \
        np.random.default_rng(9)
    seen, outputs, stray = [], {name: [] for name in loops}, None
    for i in range(8000):
        index[0] = i
        obs = env.current
        draw = stray_rng.random()
        if draw < 0.02 and stray is not None:  # the last stray again
            obs = stray
        elif draw < 0.05 and seen:
            obs = stray = seen[int(stray_rng.integers(0, len(seen)))]
        elif draw < 0.07:
            obs = obs._replace(state=mdp.n_states + 1)
        elif draw < 0.08:
            obs = obs._replace(reward=float("nan"))
        elif draw < 0.15:
            obs = obs._replace(stamp=i)
        if i in (3000, 6000):
            env = LockStepEnv(mdp, max_episode_steps=5, incarnation=i)
            obs = env.current
            if i == 3000:
                for loop in loops.values():
                    loop.env_restarted()
        seen.append(obs)
        replies = {}
        for name, loop in loops.items():
            out = loop.on_observation(obs)
            if kwargs.get("defer") and loop.last_reply is None and i % 3 == 0:
                loop.act_now()  # its goal came later
            outputs[name].append((out, loop.started, loop._stale, loop.last_key, loop.current,
                                  loop.last_reply, loop._steps, loop._return, loop._episode,
                                  list(loop.recent.items())))
            replies[name] = loop.last_reply
        assert replies["short"] == replies["every"]
        reply = replies["short"]
        if reply is None or (reply.episode, reply.step) != env.current.key:
            # not answered (yet): the env moves on as if answered (one agent, lock-step)
            env.answer(env.current.episode, env.current.step,
                       END_OF_EPISODE if env.current.ended else 0, "agent")
        elif stray_rng.random() > 0.1:  # else lost: the env re-sends
            env.answer(reply.episode, reply.step, reply.action, "agent")
    assert outputs["short"] == outputs["every"]
    assert sent["short"] == sent["every"]
    assert learned["short"] == learned["every"] and len(learned["short"]) > 2000
    short, every = loops["short"], loops["every"]
    assert short.counts == every.counts and short.total_steps == every.total_steps
    assert len(general) < 8000 - 2000  # the short path took most steps
    for name, table in short.learner.tables.items():
        assert np.array_equal(table, every.learner.tables[name]), name
