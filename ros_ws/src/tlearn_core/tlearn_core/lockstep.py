"""The environment side of the lock-step protocol, without ROS (the env node wraps it).
docs/protocol.md describes the protocol for env authors.

The protocol: the env announces observation (incarnation, episode, step); exactly one answer
with the same (episode, step) moves it on. A non-terminal observation is answered by an
action, which the env applies; a terminal one, or one truncated by the step limit
(``max_episode_steps``), by ``END_OF_EPISODE``, after which the env starts the next episode,
or, if the model's start is certain, by the first action of the next episode (episode + 1,
step 0, taken from the start state): the env then starts that episode and applies the action
at once, one round trip fewer per episode. Anything else (another episode or step, an
action out of range, an action for a truncated step, a second agent's answer within an
episode) is ignored and counted by kind, so no step is lost or applied twice. Observations
are identified by (incarnation, episode, step), never by their stamp.
"""

from __future__ import annotations

from collections import Counter
from typing import NamedTuple

import numba
import numpy as np

from .models import TabularMDP, draw_start, sample_outcome

NO_STATE = -1
NO_ACTION = -1
END_OF_EPISODE = -1


class Obs(NamedTuple):
    """One observation, field for field the ``tlearn_msgs/Observation`` message (with the
    header stamp in nanoseconds). A named tuple: one is made for every step.

    ``(incarnation, episode, step)`` identifies it (``identity``); the stamp does not (a
    re-sent observation may carry a fresh one). ``truncated``: the episode was cut here by
    the env's step limit (the state is not terminal; answered as a terminal one)."""

    episode: int
    step: int
    state: int
    reward: float = 0.0
    terminal: bool = False
    previous_state: int = NO_STATE
    action: int = NO_ACTION
    truncated: bool = False
    incarnation: int = 0  # the env's run (0: not given)
    stamp: int = 0  # header stamp in ns (0: none); identifies nothing

    @property
    def key(self) -> tuple[int, int]:
        return (self.episode, self.step)

    @property
    def identity(self) -> tuple[int, int, int]:
        return (self.incarnation, self.episode, self.step)

    @property
    def ended(self) -> bool:
        """The episode ends here (terminal or truncated): answered with END_OF_EPISODE."""
        return self.terminal or self.truncated


_new_tuple = tuple.__new__  # a named tuple made from a tuple of all its fields

#: Why an answer was not applied (the counter names in env_stats and logs).
IGNORED_KINDS = ("stale", "future", "out_of_range", "not_end_of_episode", "other_agent",
                 "wrong_size")


def step_limit(max_episode_steps: int | None) -> int:
    """``max_episode_steps`` as the step count that truncates (0 or None: none, a count
    no episode reaches)."""
    if max_episode_steps is None or max_episode_steps == 0:
        return 2**62
    if isinstance(max_episode_steps, bool) or max_episode_steps < 0 \
            or int(max_episode_steps) != max_episode_steps:
        raise ValueError(f"max_episode_steps must be a whole number >= 0 (0: no limit), got "
                         f"{max_episode_steps!r}")
    return int(max_episode_steps)


class LockStepEnv:
    """A ``TabularMDP`` behind the lock-step protocol. ``current`` is the observation that
    waits for its answer; ``counts`` counts applied steps and each kind of ignored answer.

    ``max_episode_steps`` (0: none): the observation after that many steps of an episode
    that did not end is truncated. ``incarnation``: this run's number, carried by every
    observation. The next episode's first action is taken as an answer only if the model's
    start is certain (``mdp.start_certain``)."""

    def __init__(self, mdp: TabularMDP, seed: int | None = None, max_episode_steps: int = 0,
                 incarnation: int = 0):
        self.mdp = mdp
        self.n_actions = mdp.n_actions
        self.max_episode_steps = int(max_episode_steps or 0)
        self._limit = step_limit(max_episode_steps)
        self.incarnation = int(incarnation)
        self.first_action = bool(mdp.start_certain)
        self.episode = 0
        self.counts: Counter[str] = Counter()
        self.owner = ""  # the agent that answered this episode first
        self.current = self.reset(seed)

    def reset(self, seed: int | None = None) -> Obs:
        """Start the next episode (re-seeding the model's generator if ``seed`` is given),
        in the start state ``mdp.reset()`` draws."""
        state, _ = self.mdp.reset(seed)
        self.episode += 1
        self.counts["episodes"] += 1
        self.owner = ""
        self.current = Obs(self.episode, 0, state, 0.0, False, NO_STATE, NO_ACTION, False,
                           self.incarnation)
        return self.current

    def answer(self, episode: int, step: int, action: int, agent: str = "") -> tuple[str, Obs]:
        """Take one answer; returns (verdict, current observation). The verdict is
        ``"applied"``, ``"next_episode"``, ``"first_action"`` (the next episode started and
        its first action applied) or one of ``IGNORED_KINDS``."""
        cur = self.current
        if step == cur.step and episode == cur.episode and agent == self.owner \
                and not (cur.terminal or cur.truncated) and 0 <= action < self.n_actions:
            verdict = "applied"  # the common case, first: the owner's action for this step
        else:
            verdict = self._judge(episode, step, action, agent)
        if verdict == "first_action":
            self.reset()
            self.counts["next_episode"] += 1
            verdict = self.answer(self.episode, 0, action, agent)[0]  # makes agent the owner
            self.counts["first_action"] += 1
            return "first_action", self.current
        if verdict == "applied":
            s2, reward, terminated, _ = self.mdp.advance(action)
            step += 1
            self.current = _new_tuple(Obs, (  # every step: no __new__
                cur.episode, step, s2, reward, terminated, cur.state, action,
                step >= self._limit and not terminated, self.incarnation, 0))
        elif verdict == "next_episode":
            self.reset()
        self.counts[verdict] += 1
        return verdict, self.current

    def _judge(self, episode: int, step: int, action: int, agent: str) -> str:
        ended = self.current.terminal or self.current.truncated
        if ended and self.first_action and (episode, step) == (self.current.episode + 1, 0):
            if self.owner and agent != self.owner:
                return "other_agent"
            if not 0 <= action < self.n_actions:
                return "out_of_range"
            return "first_action"
        if (episode, step) != self.current.key:
            return "stale" if (episode, step) < self.current.key else "future"
        if self.owner and agent != self.owner:
            return "other_agent"
        if ended:  # (a truncated step's action is never applied)
            if action != END_OF_EPISODE:
                return "not_end_of_episode"
            return "next_episode"
        if not 0 <= action < self.n_actions:
            return "out_of_range"
        self.owner = agent
        return "applied"

    def release_owner(self) -> None:
        """Let any agent answer (the node calls this when the owner has gone silent)."""
        self.owner = ""


#: ``_answer_round``'s verdicts, by its return code.
_ROUND_VERDICTS = ("applied", "not_end_of_episode", "out_of_range")


@numba.njit(cache=True, nogil=True)
def _answer_round(out_prob, out_next, out_reward, out_terminal, n_out, start_states, start_cdf,
                  limit, actions, rng, episode, step, state, reward, terminal, truncated,
                  previous_state, action):
    """One answer of K actions to a round, judged whole, then applied to every copy in
    place: a copy whose episode ended (terminal or truncated at ``limit`` steps) starts its
    next episode (its start drawn by ``draw_start``), the others take their action, with the
    draws made in copy order from one generator. Returns (verdict code, copies moved,
    episodes started); 1 (an ended copy not answered END_OF_EPISODE) or 2 (an action out of
    range) change nothing and draw nothing."""
    k = state.shape[0]
    n_actions = n_out.shape[1]
    for c in range(k):
        if (terminal[c] or truncated[c]) and actions[c] != END_OF_EPISODE:
            return 1, 0, 0
    for c in range(k):
        if not (terminal[c] or truncated[c]) and not 0 <= actions[c] < n_actions:
            return 2, 0, 0
    moved = started = 0
    for c in range(k):
        if terminal[c] or truncated[c]:
            started += 1
            episode[c] += 1
            step[c] = 0
            state[c] = draw_start(start_states, start_cdf, rng)
            reward[c] = 0.0
            terminal[c] = False
            truncated[c] = False
            previous_state[c] = NO_STATE
            action[c] = NO_ACTION
        else:
            s, a = state[c], actions[c]
            o = sample_outcome(out_prob, n_out, s, a, rng)
            moved += 1
            previous_state[c] = s
            action[c] = a
            state[c] = out_next[s, a, o]
            reward[c] = out_reward[s, a, o]
            terminal[c] = out_terminal[s, a, o]
            step[c] += 1
            truncated[c] = step[c] >= limit and not terminal[c]
    return 0, moved, started


class BatchLockStepEnv:
    """K independent copies of a ``TabularMDP`` behind one lock-step protocol: one round of
    K observations, one answer of K actions. A copy whose episode ended (at a terminal
    state, or truncated after ``max_episode_steps`` steps; 0: no limit) takes
    ``END_OF_EPISODE`` and starts its next episode; the others apply their action. An answer
    for another round, of the wrong length, or with an action out of range is ignored whole
    (counted by kind), so no copy moves twice or misses a step. The copies' outcomes and
    starts come from the model's one generator, in copy order. ``incarnation``: this run's
    number (for the BatchObservation)."""

    def __init__(self, mdp: TabularMDP, copies: int, max_episode_steps: int = 0,
                 incarnation: int = 0):
        if copies < 1:
            raise ValueError(f"copies must be >= 1, got {copies}")
        self.mdp = mdp
        self.copies = copies
        self.max_episode_steps = int(max_episode_steps or 0)
        self._limit = step_limit(max_episode_steps)
        self.incarnation = int(incarnation)
        self.counts: Counter[str] = Counter()
        self.round = 0
        k = copies
        self.episode = np.zeros(k, dtype=np.uint32)
        self.step = np.zeros(k, dtype=np.uint32)
        self.state = np.full(k, mdp.start_states[0], dtype=np.int32)
        self.reward = np.zeros(k)
        self.terminal = np.ones(k, dtype=bool)  # so that the first round starts episode 1
        self.truncated = np.zeros(k, dtype=bool)
        self.previous_state = np.full(k, NO_STATE, dtype=np.int32)
        self.action = np.full(k, NO_ACTION, dtype=np.int32)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode in every copy (re-seeding the model's generator if ``seed``
        is given)."""
        if seed is not None:
            self.mdp.rng = np.random.default_rng(seed)  # (as mdp.reset(seed), without its draw)
        self.terminal[:] = True
        self._apply(np.full(self.copies, END_OF_EPISODE, dtype=np.int64))

    def answer(self, round_: int, actions, agent: str = "") -> str:
        """Take one answer: ``"applied"`` or why not (stale, future, wrong_size,
        out_of_range, not_end_of_episode)."""
        if round_ != self.round:
            verdict = "stale" if round_ < self.round else "future"
        else:
            actions = np.asarray(actions)
            if actions.shape != (self.copies,):
                verdict = "wrong_size"
            elif actions.dtype.kind not in "iu":
                # a number that is not an integer names no action (nor END_OF_EPISODE)
                integral = actions.dtype.kind == "f" and np.all(np.isfinite(actions)) \
                    and np.all(actions == np.floor(actions))
                verdict = self._apply(actions.astype(np.int64)) if integral else "out_of_range"
            else:
                verdict = self._apply(actions.astype(np.int64, copy=False))
        if verdict != "applied":
            self.counts[verdict] += 1
        return verdict

    def _apply(self, actions: np.ndarray) -> str:
        """Judge ``actions`` (int64, one per copy) and, if valid, apply them: one compiled
        call (``_answer_round``)."""
        t = self.mdp.table
        mdp = self.mdp
        code, moved, started = _answer_round(
            t.out_prob, t.out_next, t.out_reward, t.out_terminal, t.n_out, mdp.start_states,
            mdp.start_cdf, self._limit, actions, mdp.rng, self.episode, self.step, self.state,
            self.reward, self.terminal, self.truncated, self.previous_state, self.action)
        if code == 0:
            self.counts["applied"] += moved
            self.counts["episodes"] += started
            self.round += 1
        return _ROUND_VERDICTS[code]
