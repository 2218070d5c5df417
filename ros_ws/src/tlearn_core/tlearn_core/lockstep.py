"""The environment side of the lock-step protocol, without ROS (the env node wraps it).

The protocol: the env announces observation (episode, step); exactly one answer with the same
(episode, step) moves it on. A non-terminal observation is answered by an action, which the
env applies; a terminal one by ``END_OF_EPISODE``, after which the env starts the next
episode, or by the first action of the next episode (episode + 1, step 0, taken from the
model's start state): the env then starts that episode and applies the action at once, one
round trip fewer per episode. Anything else (another episode or step, an action out of
range, a second agent's answer within an episode) is ignored and counted by kind, so no step
is lost or applied twice.
"""

from __future__ import annotations

from collections import Counter
from typing import NamedTuple

import numba
import numpy as np

from .models import TabularMDP, sample_outcome

NO_STATE = -1
NO_ACTION = -1
END_OF_EPISODE = -1


class Obs(NamedTuple):
    """One observation, field for field the ``tlearn_msgs/Observation`` message (with the
    header stamp in nanoseconds). A named tuple: one is made and hashed for every step."""

    episode: int
    step: int
    state: int
    reward: float = 0.0
    terminal: bool = False
    previous_state: int = NO_STATE
    action: int = NO_ACTION
    stamp: int = 0  # header stamp in ns (0: none); a re-sent observation keeps its stamp

    @property
    def key(self) -> tuple[int, int]:
        return (self.episode, self.step)


_new_tuple = tuple.__new__  # a named tuple made from a tuple of all its fields

#: Why an answer was not applied (the counter names in env_stats and logs).
IGNORED_KINDS = ("stale", "future", "out_of_range", "not_end_of_episode", "other_agent",
                 "wrong_size")


class LockStepEnv:
    """A ``TabularMDP`` behind the lock-step protocol. ``current`` is the observation that
    waits for its answer; ``counts`` counts applied steps and each kind of ignored answer."""

    def __init__(self, mdp: TabularMDP, seed: int | None = None):
        self.mdp = mdp
        self.n_actions = mdp.n_actions
        self.episode = 0
        self.counts: Counter[str] = Counter()
        self.owner = ""  # the agent that answered this episode first
        self.current = self.reset(seed)

    def reset(self, seed: int | None = None) -> Obs:
        """Start the next episode (re-seeding the model's generator if ``seed`` is given)."""
        state, _ = self.mdp.reset(seed)
        self.episode += 1
        self.counts["episodes"] += 1
        self.owner = ""
        self.current = Obs(self.episode, 0, state)
        return self.current

    def answer(self, episode: int, step: int, action: int, agent: str = "") -> tuple[str, Obs]:
        """Take one answer; returns (verdict, current observation). The verdict is
        ``"applied"``, ``"next_episode"``, ``"first_action"`` (the next episode started and
        its first action applied) or one of ``IGNORED_KINDS``."""
        cur = self.current
        if step == cur.step and episode == cur.episode and agent == self.owner \
                and not cur.terminal and 0 <= action < self.n_actions:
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
            self.current = _new_tuple(Obs, (cur.episode, step + 1, s2, reward, terminated,
                                             cur.state, action, 0))  # every step: no __new__
        elif verdict == "next_episode":
            self.reset()
        self.counts[verdict] += 1
        return verdict, self.current

    def _judge(self, episode: int, step: int, action: int, agent: str) -> str:
        if self.current.terminal and (episode, step) == (self.current.episode + 1, 0):
            if self.owner and agent != self.owner:
                return "other_agent"
            if not 0 <= action < self.n_actions:
                return "out_of_range"
            return "first_action"
        if (episode, step) != self.current.key:
            return "stale" if (episode, step) < self.current.key else "future"
        if self.owner and agent != self.owner:
            return "other_agent"
        if self.current.terminal:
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
def _answer_round(out_prob, out_next, out_reward, out_terminal, n_out, start_state, actions,
                  rng, episode, step, state, reward, terminal, previous_state, action):
    """One answer of K actions to a round, judged whole, then applied to every copy in
    place: a copy at a terminal state starts its next episode, the others take their
    action, with the outcomes drawn in copy order from one generator. Returns (verdict code,
    copies moved, episodes started); 1 (a terminal copy not answered END_OF_EPISODE) or 2 (an
    action out of range) change nothing and draw nothing."""
    k = state.shape[0]
    n_actions = n_out.shape[1]
    for c in range(k):
        if terminal[c] and actions[c] != END_OF_EPISODE:
            return 1, 0, 0
    for c in range(k):
        if not terminal[c] and not 0 <= actions[c] < n_actions:
            return 2, 0, 0
    moved = started = 0
    for c in range(k):
        if terminal[c]:
            started += 1
            episode[c] += 1
            step[c] = 0
            state[c] = start_state
            reward[c] = 0.0
            terminal[c] = False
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
    return 0, moved, started


class BatchLockStepEnv:
    """K independent copies of a ``TabularMDP`` behind one lock-step protocol: one round of
    K observations, one answer of K actions. A copy at a terminal state takes
    ``END_OF_EPISODE`` and starts its next episode; the others apply their action. An answer
    for another round, of the wrong length, or with an action out of range is ignored whole
    (counted by kind), so no copy moves twice or misses a step. The copies' outcomes come from
    the model's one generator, in copy order."""

    def __init__(self, mdp: TabularMDP, copies: int):
        if copies < 1:
            raise ValueError(f"copies must be >= 1, got {copies}")
        self.mdp = mdp
        self.copies = copies
        self.counts: Counter[str] = Counter()
        self.round = 0
        k = copies
        self.episode = np.zeros(k, dtype=np.uint32)
        self.step = np.zeros(k, dtype=np.uint32)
        self.state = np.full(k, mdp.start_state, dtype=np.int32)
        self.reward = np.zeros(k)
        self.terminal = np.ones(k, dtype=bool)  # so that the first round starts episode 1
        self.previous_state = np.full(k, NO_STATE, dtype=np.int32)
        self.action = np.full(k, NO_ACTION, dtype=np.int32)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode in every copy."""
        self.mdp.reset(seed)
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
        code, moved, started = _answer_round(
            t.out_prob, t.out_next, t.out_reward, t.out_terminal, t.n_out, self.mdp.start_state,
            actions, self.mdp.rng, self.episode, self.step, self.state, self.reward,
            self.terminal, self.previous_state, self.action)
        if code == 0:
            self.counts["applied"] += moved
            self.counts["episodes"] += started
            self.round += 1
        return _ROUND_VERDICTS[code]
