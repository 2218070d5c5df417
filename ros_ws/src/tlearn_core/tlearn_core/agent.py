"""The agent side of the lock-step protocol, without ROS (the learner nodes wrap it).

``AgentLoop.on_observation`` takes each observation once: it learns from the transition the
observation carries (previous_state --action--> state, reward), answers with an action (at
the end of an episode, terminal or truncated by the env's step limit, ``END_OF_EPISODE`` or
the first action of the next episode where the env takes that), and keeps the statistics of
the episode. An observation is identified by (incarnation, episode, step), never by its
stamp: a repeated one (the env re-sends when an answer is late or lost) gets the same answer
again and is not learned twice; one with other content under an identity taken is invalid;
an older one is ignored; one of a new incarnation comes from a restarted env (its numbers
start afresh). docs/protocol.md describes this for env authors.
"""

from __future__ import annotations

import math
from collections import Counter, OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .learners import Learner, policy_converged
from .lockstep import END_OF_EPISODE, NO_ACTION, NO_STATE, Obs


class Reply(NamedTuple):
    """An answer to observation (episode, step)."""

    episode: int
    step: int
    action: int


@dataclass(frozen=True)
class EpisodeSummary:
    """What an agent saw of one episode, field for field ``tlearn_msgs/EpisodeStats``."""

    episode: int
    steps: int
    total_steps: int
    episode_return: float
    final_state: int
    policy_converged: bool | None  # None: unknown (no convergence reference)
    truncated: bool = False  # the episode was cut by the env's step limit


_new_tuple = tuple.__new__  # a named tuple made from a tuple, without its __new__'s frame

#: How many observations taken lately an agent remembers, to know them when re-sent.
RECENT = 32

#: Why an observation was not taken (counter names).
OBS_IGNORED = ("duplicate", "stale", "invalid")


class AgentLoop:
    """Drive a ``Learner`` from observations.

    Arguments:
        learner: any ``Learner``.
        answers: whether this agent answers observations at all (a T-learner with
            ``act:=false`` only learns and names goals; another node answers).
        defer: choose the action only when ``act_now()`` is called (the skill controller
            waits for the goal state of the same step).
        start_state: if the env takes the first action of the next episode as the answer
            to a terminal observation (``EnvSpec.accepts_first_action``), the state every
            episode starts in; then a terminal observation is answered that way (``started``
            is the next episode's start observation, taken as if received). An agent that
            does not answer at once (with ``on_learned``) begins the next episode there
            too and hands ``started`` to ``on_learned``: a T-learner with act:=false names
            the goal of the start state, a skill controller chooses the first action at
            ``act_now``, which answers the terminal observation with it. None: answer with
            ``END_OF_EPISODE``.
        optimal, check_states: the convergence reference (``tlearn_core.models.reference``
            of the env's model, or what the env published), to report whether the policy
            has converged; ``None``: unknown (``set_reference`` may give it later).
        send: called with each reply the moment it is known (a learner node publishes it
            there), before the rest of the step's work: on a lock-step link the env waits
            for nothing else. The replies are returned all the same.
        wants_summary: asked at each episode's end, after the answer went, whether to sum
            the episode up (its convergence check is a compiled call over the check states);
            a learner node with nobody to report to says no. None: always.
        on_learned: for an agent that does not answer at once (``answers`` false, or
            ``defer``): called with each new observation whose episode goes on, the moment
            it is learned from, before the books are kept (what a step's answer is to the
            others: a T-learner with act:=false names its goal there, a skill controller
            whose goal came first acts there with ``act_now``). With it, the next step of
            the episode under way takes a short path as an answered one does. None: no
            call, every observation of such an agent takes the general path.
        learning_can_wait: with ``on_learned``, asked on the short path with each
            observation: whether what ``on_learned`` does for it cannot depend on learning
            from it; then ``on_learned`` is called first and the learning follows, the
            answer on its way sooner (a T-learner with act:=false: its goal for a state
            that the transition does not write, ``TLearner.learning_keeps_goal_row``).
            None: the learning always comes first.
    """

    def __init__(self, learner: Learner, answers: bool = True, defer: bool = False,
                 optimal: np.ndarray | None = None, check_states=None,
                 start_state: int | None = None,
                 send: Callable[[Reply], None] | None = None,
                 wants_summary: Callable[[], bool] | None = None,
                 on_learned: Callable[[Obs], None] | None = None,
                 learning_can_wait: Callable[[Obs], bool] | None = None):
        self.learner = learner
        self.start_state = start_state
        self.started: Obs | None = None  # the next episode's start, begun at a terminal
        self.answers = answers
        self.defer = defer
        self.optimal = self.check_states = None
        self.set_reference(optimal, check_states)
        self.send = send
        self.wants_summary = wants_summary
        self.on_learned = on_learned
        self.learning_can_wait = learning_can_wait
        self._n_states, self._n_actions = learner.n_states, learner.n_actions
        self.counts: Counter[str] = Counter()
        self.last_key: tuple[int, int] = (0, -1)
        self.last_reply: Reply | None = None
        self.current: Obs | None = None
        #: the terminal (or truncated) observation a deferred first action of ``started``
        #: will answer too (``act_now``)
        self._opened_by: Obs | None = None
        # the observations taken lately by identity (incarnation, episode, step), with the
        # answer each got: a re-sent one is known by its identity, whatever happened to the
        # ordering since (a stray, an env restart), and must have the same content
        self.recent: OrderedDict[tuple[int, int, int], tuple[Obs, Reply | None]] = \
            OrderedDict()
        self._stale: Obs | None = None
        self._ended: tuple | None = None  # the episode an end ended, until summed up
        self._incarnation = 0  # of the observations taken (0: none given)
        self._retired: set[int] = set()  # incarnations of envs that were restarted since
        self.total_steps = 0
        self._episode = 0
        self._steps = 0
        self._return = 0.0

    def env_restarted(self) -> None:
        """A (new) env announced itself: its episode and step numbers start afresh (also
        known, without this call, from a new incarnation in its observations)."""
        self.last_key = (0, -1)
        self._stale = None

    def set_reference(self, optimal, check_states=None) -> None:
        """Judge convergence from now on against ``optimal`` ((n_states + 1, n_actions)
        bool: the optimal actions of each state) in ``check_states``; ``optimal`` may also
        be a reference with those two attributes (``tlearn_ros.messages.reference_from_msg``'s
        or ``tlearn_core.models.reference``'s). None: unknown (``policy_converged`` None).
        May come at any time (an env's reference may arrive after its spec)."""
        if optimal is not None and check_states is None and hasattr(optimal, "check_states"):
            optimal, check_states = optimal.optimal, optimal.check_states
        if optimal is None:
            self.optimal = self.check_states = None
            return
        optimal = np.ascontiguousarray(optimal, dtype=np.bool_)
        rows = (self.learner.n_states + 1, self.learner.n_actions)
        if optimal.shape != rows:
            raise ValueError(f"the optimal actions have shape {optimal.shape}; allowed: {rows} "
                             "(n_states + 1, n_actions)")
        if check_states is None:
            raise ValueError("optimal actions without check_states")
        check_states = np.ascontiguousarray(check_states, dtype=np.int64)
        if check_states.ndim != 1 or not np.all((check_states >= 1)
                                                & (check_states <= self.learner.n_states)):
            raise ValueError(f"check states must be states 1..{self.learner.n_states}")
        self.optimal, self.check_states = optimal, check_states

    def problem(self, obs: Obs) -> str | None:
        """Why ``obs`` cannot be a valid observation for this learner, or None: a number out
        of range, or other content under the identity of an observation taken."""
        n_states, n_actions = self.learner.n_states, self.learner.n_actions
        if not 1 <= obs.state <= n_states:
            return f"state {obs.state} is out of range 1..{n_states}"
        if not math.isfinite(obs.reward):
            return f"reward {obs.reward} is not a finite number"
        if obs.step > 0:
            if not 1 <= obs.previous_state <= n_states:
                return f"previous_state {obs.previous_state} is out of range 1..{n_states}"
            if not 0 <= obs.action < n_actions:
                return f"action {obs.action} is out of range 0..{n_actions - 1}"
        taken = self.recent.get((obs.incarnation, obs.episode, obs.step))
        if taken is not None and taken[0][:9] != obs[:9]:
            return (f"other content than the observation taken under the same identity "
                    f"(incarnation {obs.incarnation} episode {obs.episode} step {obs.step}): "
                    f"{_content(obs)} now, {_content(taken[0])} then")
        return None

    def classify(self, obs: Obs) -> str:
        """``"new"``, ``"duplicate"`` (its identity taken before, with the same content:
        answered alike, not learned again), ``"stale"`` or ``"invalid"`` (see ``problem``).

        An observation of another incarnation than the last one taken comes from a
        restarted env (new), unless that incarnation was replaced already (stale). Within
        one, an observation older than the last one taken is stale, unless it comes again:
        only the env re-sends, and only the observation it waits for, so then it is the
        env's current one and the newer one was a stray (from another publisher, say)."""
        if self.problem(obs):
            return "invalid"
        if (obs.incarnation, obs.episode, obs.step) in self.recent:
            return "duplicate"
        if obs.incarnation != self._incarnation:
            return "stale" if obs.incarnation in self._retired else "new"
        restarted = obs.step == 0 and obs.episode != self.last_key[0]
        stale = self._stale
        if obs.key > self.last_key or restarted or (stale is not None
                                                    and obs[:9] == stale[:9]):
            return "new"
        return "stale"

    def on_observation(self, obs: Obs) -> tuple[str, Reply | None, EpisodeSummary | None]:
        """Take one observation: (verdict, reply or None, summary if it ended an episode and
        ``wants_summary`` did not say no).
        With ``send``, the reply is handed to it as soon as it is known, before the books are
        kept: the env works on it while this agent finishes."""
        episode, step, state, reward, terminal, previous_state, action, truncated, \
            incarnation, _ = obs
        ident = (incarnation, episode, step)
        answering = self.answers and not self.defer
        if not (step > 0 and episode == self._episode and incarnation == self._incarnation
                and (answering or self.on_learned is not None)
                and (episode, step) > self.last_key and 1 <= state <= self._n_states
                and 1 <= previous_state <= self._n_states and 0 <= action < self._n_actions
                and -math.inf < reward < math.inf and ident not in self.recent):
            return self._on_any_observation(obs)
        # the next step of the episode under way, valid: on a short path, what
        # _on_any_observation does for it, without the other cases (a test checks that both
        # give the same verdicts, replies, counts and tables)
        if not answering:  # learned from, handed to on_learned, answered later (or never)
            if terminal or truncated:
                return self._on_any_observation(obs)
            self.started = self._opened_by = None
            self.last_key = (episode, step)
            self.last_reply = None
            self.current = obs
            can_wait = self.learning_can_wait
            if can_wait is not None and can_wait(obs):
                self.on_learned(obs)  # its goal named first: the learning cannot change it
                self.learner.step(previous_state, action, state, reward, False, False)
            else:
                self.learner.step(previous_state, action, state, reward, False, False)
                self.on_learned(obs)
            self._remember(ident, obs, self.last_reply)  # (an act_now in there answered it)
            self._steps += 1
            self.total_steps += 1
            self._return += reward
            self.counts["taken"] += 1
            self._stale = None
            return "new", self.last_reply, None
        if not (terminal or truncated):  # the common case, first
            self.started = None
            self.last_key = (episode, step)
            self.current = obs
            self.last_reply = reply = _new_tuple(Reply, (episode, step, self.learner.step(
                previous_state, action, state, reward, False, True)))
            if self.send is not None:
                self.send(reply)
            self._remember(ident, obs, reply)
            self._steps += 1
            self.total_steps += 1
            self._return += reward
            self.counts["taken"] += 1
            self._stale = None
            return "new", reply, None
        if truncated or self.start_state is None:
            return self._on_any_observation(obs)  # answered END_OF_EPISODE, or truncated
        # the episode's end, answered with the next one's first action: the learning and
        # the choice in one call, the answer sent, then the books
        self.started = started = _new_tuple(Obs, (episode + 1, 0, self.start_state, 0.0,
                                                  False, NO_STATE, NO_ACTION, False,
                                                  incarnation, 0))
        self.last_reply = reply = _new_tuple(Reply, (episode + 1, 0, self.learner.end_and_start(
            previous_state, action, state, reward, self.start_state)))
        if self.send is not None:
            self.send(reply)
        self._ended = (episode, self._steps + 1, self.total_steps + 1, self._return + reward,
                       False)
        self.total_steps += 1
        self._episode, self._steps, self._return = episode + 1, 0, 0.0
        self.last_key = (episode + 1, 0)
        self.current = started
        self._remember((incarnation, episode + 1, 0), started, reply)
        self._remember(ident, obs, reply)
        self.counts["taken"] += 1
        self._stale = None
        return "new", reply, self._summary(obs)

    def _on_any_observation(self, obs: Obs) -> tuple[str, Reply | None,
                                                      EpisodeSummary | None]:
        """``on_observation`` for every case (the common one included)."""
        verdict = self.classify(obs)
        if verdict != "new":
            self.counts[verdict] += 1
            if verdict == "stale":
                self._stale = obs
            if verdict != "duplicate":
                return verdict, None, None
            reply = self.recent[obs.incarnation, obs.episode, obs.step][1]
            if reply is not None and self.send is not None:
                self.send(reply)
            return verdict, reply, None
        self.started = self._opened_by = None
        ended = obs.terminal or obs.truncated
        answering = self.answers and not self.defer
        self._take(obs, answering)
        if not (ended or answering) and self.on_learned is not None:
            self.on_learned(obs)  # (an act_now in there answers and remembers the reply)
        if ended and self.start_state is not None and (answering
                                                       or self.on_learned is not None):
            # the first action of the next episode (the env starts every episode in
            # start_state): the env starts it and applies the action, a round trip saved.
            # Chosen at once, or handed to on_learned (a goal named for the start state; a
            # deferred first action, chosen at act_now, which answers obs too)
            self.started = Obs(obs.episode + 1, 0, self.start_state,
                               incarnation=obs.incarnation)
            self._take(self.started, answering)
            if not answering:
                self._opened_by = obs if self.answers else None
                self.on_learned(self.started)
            if self.answers:
                self._remember(obs.identity, obs, self.last_reply)
        elif ended and self.answers:
            self._answer(obs, END_OF_EPISODE)
            self._remember(obs.identity, obs, self.last_reply)
        self.counts["taken"] += 1
        self._stale = None
        return verdict, self.last_reply, self._summary(obs) if ended else None

    def _take(self, obs: Obs, act: bool) -> None:
        """Learn from the transition ``obs`` carries and make it the current observation;
        with ``act`` one whose episode goes on is answered at once (its action chosen in the
        same compiled call as the learning), the books kept after. A truncated transition is
        learned as a non-terminal one (the learner bootstraps from its state), then the
        episode ends."""
        if obs.incarnation != self._incarnation:  # a restarted env: its numbers start afresh
            if self._incarnation:
                self._retired.add(self._incarnation)
            self._incarnation = obs.incarnation
            self._episode = -1
        if obs.episode != self._episode:  # a new episode (or one joined midway)
            if self._steps:
                self.learner.end_episode()  # the last one was cut short (a reset)
            self._episode, self._steps, self._return = obs.episode, 0, 0.0
        self.last_key = obs.key
        self.last_reply = None
        self.current = obs
        ended = obs.terminal or obs.truncated
        act = act and not ended
        if obs.step > 0:
            action = self.learner.step(obs.previous_state, obs.action, obs.state, obs.reward,
                                       obs.terminal, act)
        elif act:
            action = self.learner.select_action(obs.state)
        if act:
            self._answer(obs, action)
        self._remember(obs.identity, obs, self.last_reply)
        if obs.step > 0:
            self._steps += 1
            self.total_steps += 1
            self._return += obs.reward
        if ended:
            self.learner.end_episode()
            self._ended = (obs.episode, self._steps, self.total_steps, self._return,
                           bool(obs.truncated and not obs.terminal))  # (terminal wins)
            self._steps = 0

    def _summary(self, obs: Obs) -> EpisodeSummary | None:
        """The summary of the episode ``obs`` ended (terminal or truncated; after its answer
        went), or None if ``wants_summary`` says no."""
        if self.wants_summary is not None and not self.wants_summary():
            return None
        episode, steps, total_steps, episode_return, truncated = self._ended
        return EpisodeSummary(episode, steps, total_steps, episode_return, obs.state,
                              self.converged(), truncated)

    def _answer(self, obs: Obs, action: int) -> None:
        self.last_reply = Reply(obs.episode, obs.step, action)
        if self.send is not None:
            self.send(self.last_reply)

    def act_now(self) -> Reply | None:
        """Choose, remember (and with ``send``, send) the action for the current
        observation, once; None if it was answered already or ends its episode."""
        obs = self.current
        if obs is None or obs.terminal or obs.truncated or self.last_reply is not None:
            return None
        self._answer(obs, self.learner.select_action(obs.state))
        self._remember(obs.identity, obs, self.last_reply)
        opened_by, self._opened_by = self._opened_by, None
        if opened_by is not None:  # the episode's end it begins answered with it too
            self._remember(opened_by.identity, opened_by, self.last_reply)
        return self.last_reply

    def _remember(self, ident: tuple[int, int, int], obs: Obs, reply: Reply | None) -> None:
        recent = self.recent
        recent[ident] = (obs, reply)
        recent.move_to_end(ident)
        while len(recent) > RECENT:
            recent.popitem(last=False)

    def converged(self) -> bool | None:
        """Whether the greedy policy is optimal in every check state of the reference;
        None without one (unknown)."""
        if self.optimal is None:
            return None
        return policy_converged(self.learner, self.optimal, self.check_states)


def _content(obs: Obs) -> str:
    """An observation's content, for a message."""
    text = f"state {obs.state} reward {obs.reward:g}"
    if obs.step > 0:
        text += f" from state {obs.previous_state} by action {obs.action}"
    return text + (" terminal" if obs.terminal else "") + (" truncated" if obs.truncated else "")
