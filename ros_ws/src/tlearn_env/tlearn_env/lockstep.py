"""The environment side of the lock-step protocol, without ROS (the env node wraps it).

The protocol: the env announces observation (episode, step); exactly one answer with the same
(episode, step) moves it on. A non-terminal observation is answered by an action, which the
env applies; a terminal one by ``END_OF_EPISODE``, after which the env starts the next
episode. Anything else (another episode or step, an action out of range, a second agent's
answer within an episode) is ignored and counted by kind, so no step is lost or applied twice.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

from .models import TabularMDP

NO_STATE = -1
NO_ACTION = -1
END_OF_EPISODE = -1


@dataclass(frozen=True)
class Obs:
    """One observation, field for field the ``tlearn_msgs/Observation`` message."""

    episode: int
    step: int
    state: int
    reward: float = 0.0
    terminal: bool = False
    previous_state: int = NO_STATE
    action: int = NO_ACTION

    @property
    def key(self) -> tuple[int, int]:
        return (self.episode, self.step)


#: Why an answer was not applied (the counter names in diagnostics and logs).
IGNORED_KINDS = ("stale", "future", "out_of_range", "not_end_of_episode", "other_agent")


class LockStepEnv:
    """A ``TabularMDP`` behind the lock-step protocol. ``current`` is the observation that
    waits for its answer; ``counts`` counts applied steps and each kind of ignored answer."""

    def __init__(self, mdp: TabularMDP, seed: int | None = None):
        self.mdp = mdp
        self.episode = 0
        self.counts: Counter[str] = Counter()
        self.owner = ""  # the agent that answered this episode first
        self.current = self.reset(seed)

    def reset(self, seed: int | None = None) -> Obs:
        """Start the next episode (re-seeding the model's generator if ``seed`` is given)."""
        state, _ = self.mdp.reset(seed)
        self.episode += 1
        self.owner = ""
        self.current = Obs(self.episode, 0, state)
        return self.current

    def answer(self, episode: int, step: int, action: int, agent: str = "") -> tuple[str, Obs]:
        """Take one answer; returns (verdict, current observation). The verdict is
        ``"applied"``, ``"next_episode"`` or one of ``IGNORED_KINDS``."""
        verdict = self._judge(episode, step, action, agent)
        if verdict == "applied":
            s = self.current.state
            s2, reward, terminated, _, _ = self.mdp.step(action)
            self.current = Obs(self.episode, self.current.step + 1, s2, reward, terminated,
                               s, action)
        elif verdict == "next_episode":
            self.reset()
        self.counts[verdict] += 1
        return verdict, self.current

    def _judge(self, episode: int, step: int, action: int, agent: str) -> str:
        if (episode, step) != self.current.key:
            return "stale" if (episode, step) < self.current.key else "future"
        if self.owner and agent != self.owner:
            return "other_agent"
        if self.current.terminal:
            if action != END_OF_EPISODE:
                return "not_end_of_episode"
            return "next_episode"
        if not 0 <= action < self.mdp.n_actions:
            return "out_of_range"
        self.owner = agent
        return "applied"

    def release_owner(self) -> None:
        """Let any agent answer (the node calls this when the owner has gone silent)."""
        self.owner = ""
