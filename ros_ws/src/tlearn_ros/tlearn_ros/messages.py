"""Messages <-> the core's types: observations, actions, goals, the env's spec and its
convergence reference, statistics (single and batch). Every header is stamped with the
node's clock (``Stamper``). docs/protocol.md says what the fields mean."""

from __future__ import annotations

import array
import operator
import time
import weakref
from typing import NamedTuple

import numpy as np
from rclpy.clock import JumpThreshold
from rclpy.node import Node
from tlearn_core.lockstep import BatchLockStepEnv, Obs
from tlearn_core.models import TabularMDP
from tlearn_msgs.msg import (
    Action,
    BatchObservation,
    ConvergenceReference,
    EnvSpec,
    EnvStats,
    EpisodeStats,
    GoalState,
    Observation,
)


class Stamper:
    """Stamps headers with a node's clock, which is ROS time: the system clock unless
    simulated time is active (``use_sim_time``), then the clock itself. Whether it is
    active comes from the clock's jump callbacks (``on_clock_change``), not from asking the
    clock at every stamp: that question costs more than the rest of a stamp, and the env
    stamps every observation."""

    def __init__(self, node: Node):
        self.clock = node.get_clock()
        self.simulated = self.clock.ros_time_is_active
        self._on_change = self.clock.create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=None, on_clock_change=True),
            post_callback=self._changed)

    def _changed(self, jump) -> None:
        self.simulated = self.clock.ros_time_is_active

    def stamp(self, msg) -> None:
        ns = self.clock.now().nanoseconds if self.simulated else time.time_ns()
        stamp = msg._header._stamp
        stamp._sec, stamp._nanosec = divmod(ns, 1_000_000_000)


#: The ``Stamper`` of each node that has stamped: kept beside the node, not in it, and gone
#: with it (a Stamper holds the node's clock, not the node).
_stampers: weakref.WeakKeyDictionary[Node, Stamper] = weakref.WeakKeyDictionary()


def stamp_now(msg, node: Node) -> None:
    """Set ``msg.header.stamp`` to the node's clock, in place (by the node's ``Stamper``)."""
    stamper = _stampers.get(node)
    if stamper is None:
        stamper = _stampers[node] = Stamper(node)
    stamper.stamp(msg)


def slots(msg_class, fields: str) -> tuple[str, ...]:
    """The slots that hold ``fields`` (space-separated) of a generated message class.

    rosidl_generator_py keeps field ``f`` in the slot ``_f``, behind a property that
    returns it or, set, stores it (checking it first if ``ROS_PYTHON_CHECK_FIELDS=1``).
    The conversions made at every lock-step step read and write the slots: an access in C
    instead of a call of Python per field. They write only values of the field's type.
    Raises ImportError naming the field if a class keeps it otherwise."""
    names = tuple(f"_{f}" for f in fields.split())
    for name in names:
        if name not in msg_class.__slots__:
            raise ImportError(f"{msg_class.__name__} has no slot {name} for its field "
                              f"{name[1:]}: not a message class of rosidl_generator_py's")
    return names


#: An Observation's fields but the header, in ``Obs``'s order; an Action's, in the order
#: ``LockStepEnv.answer`` takes them; the header's stamp.
_OBS_SLOTS = slots(Observation, "episode step state reward terminal previous_state action "
                                "truncated incarnation")
_ACTION_SLOTS = slots(Action, "episode step action agent")
slots(Observation, "header")
slots(type(Observation().header), "stamp")
slots(type(Observation().header.stamp), "sec nanosec")
#: ``(episode, step, action, agent)`` of an Action.
action_fields = operator.attrgetter(*_ACTION_SLOTS)


def obs_to_msg(obs: Obs, node: Node, msg: Observation | None = None) -> Observation:
    """``obs`` as an Observation stamped now (into ``msg`` if given: the env refills one)."""
    msg = Observation() if msg is None else msg
    stamp_now(msg, node)
    (msg._episode, msg._step, msg._state, msg._reward, msg._terminal, msg._previous_state,
     msg._action, msg._truncated, msg._incarnation) = (
        obs.episode, obs.step, obs.state, float(obs.reward), bool(obs.terminal),
        obs.previous_state, obs.action, bool(obs.truncated), obs.incarnation)
    return msg


def msg_to_obs(msg: Observation, _new=tuple.__new__,
               _fields=operator.attrgetter(*_OBS_SLOTS)) -> Obs:
    stamp = msg._header._stamp  # (the Obs made from a tuple: a learner does this every step)
    return _new(Obs, (*_fields(msg), stamp._sec * 1_000_000_000 + stamp._nanosec))


def spec_key(model: str, n: int) -> str:
    """The text that identifies an env in saved tables."""
    return f"{model} n={n}"


def spec_to_msg(mdp: TabularMDP, model: str, incarnation: int = 0,
                max_episode_steps: int | None = None) -> EnvSpec:
    """The EnvSpec of ``mdp`` named ``model``: its start distribution (``start_state`` the
    state if certain, else -1; ``accepts_first_action`` only then), ``max_episode_steps``
    (None: the model's own; 0: none), ``max_successors`` and ``incarnation``."""
    msg = EnvSpec()
    msg.incarnation = int(incarnation)
    msg.model, msg.n = model, int(mdp.n or 0)
    msg.n_states, msg.n_actions = mdp.n_states, mdp.n_actions
    msg.state_labels = list(mdp.state_labels)
    msg.start_state = int(mdp.start_state)
    msg.start_states = as_field("i", mdp.start_states)
    probabilities = getattr(mdp, "start_probabilities", None)
    if probabilities is None:
        probabilities = np.diff(mdp.start_cdf, prepend=0.0)
    msg.start_probabilities = as_field("d", probabilities)
    msg.terminal_states = list(mdp.terminal_states)
    msg.a_star = EnvSpec.NO_ACTION if mdp.a_star is None else mdp.a_star
    if max_episode_steps is None:
        max_episode_steps = mdp.max_episode_steps or 0
    msg.max_episode_steps = int(max_episode_steps)
    msg.max_successors = int(mdp.max_successors)
    msg.accepts_first_action = bool(mdp.start_certain)
    return msg


def convergence_reference(ref, incarnation: int, node: Node, skill_shift: int = 0,
                          from_episode: int = 0) -> ConvergenceReference:
    """``ref`` (a ``tlearn_core.models.reference(mdp, gamma)``: ``gamma``, ``check_states``,
    ``optimal``, ``shift``, ``to_actions``, ``alt_actions``) as the message an env latches on
    ``convergence_reference``, stamped now, for the env's world ``skill_shift`` from episode
    ``from_episode`` on (0: from the start)."""
    msg = ConvergenceReference()
    stamp_now(msg, node)
    msg.skill_shift, msg.from_episode = int(skill_shift), int(from_episode)
    optimal = np.asarray(ref.optimal, dtype=bool)
    check = np.asarray(ref.check_states, dtype=np.int64)
    msg.incarnation = int(incarnation)
    msg.gamma = float(ref.gamma)
    msg.n_actions = int(optimal.shape[1])
    msg.check_states = as_field("i", check)
    msg.optimal_actions = optimal[check].ravel().tolist()
    if ref.shift is None:
        msg.shift_state = msg.shift_to = msg.shift_alternative = -1
    else:
        msg.shift_state, msg.shift_to, msg.shift_alternative = (int(x) for x in ref.shift)
        msg.shift_to_actions = np.asarray(ref.to_actions, dtype=bool).tolist()
        msg.shift_alternative_actions = np.asarray(ref.alt_actions, dtype=bool).tolist()
    return msg


class ReceivedReference(NamedTuple):
    """A ConvergenceReference as the core takes it (``AgentLoop.set_reference``)."""

    optimal: np.ndarray  # (n_states + 1, n_actions) bool; rows not checked all True
    check_states: np.ndarray  # int64
    shift: tuple[int, int, int] | None  # (state, to, alternative)
    to_actions: np.ndarray  # (n_actions,) bool: all False without a shift
    alt_actions: np.ndarray  # (n_actions,) bool
    gamma: float


def reference_from_msg(msg: ConvergenceReference, n_states: int | None = None,
                       n_actions: int | None = None) -> ReceivedReference:
    """The reference ``msg`` carries, checked against the env's sizes (from its EnvSpec; if
    not given, the sizes the message implies). Raises ValueError, one line naming what is
    wrong, if it does not fit: lengths, states out of range, a gamma outside [0, 1]."""
    n_a = int(msg.n_actions)
    if n_actions is not None and n_a != n_actions:
        raise ValueError(f"n_actions {n_a}, but the env has {n_actions} actions")
    if n_a < 1:
        raise ValueError(f"n_actions {n_a}; at least 1 is needed")
    if not 0.0 <= msg.gamma <= 1.0:
        raise ValueError(f"gamma {msg.gamma}; allowed: 0 <= gamma <= 1")
    check = np.asarray(msg.check_states, dtype=np.int64)
    shift = (int(msg.shift_state), int(msg.shift_to), int(msg.shift_alternative))
    states = [*check.tolist(), *(x for x in shift if x != -1)]
    top = n_states if n_states is not None else max(states, default=0)
    bad = [s for s in states if not 1 <= s <= top]
    if bad:
        raise ValueError(f"state {bad[0]} is not one of the states 1..{top}")
    if len(set(check.tolist())) != check.size:
        raise ValueError("check_states lists a state twice")
    flags = np.asarray(msg.optimal_actions, dtype=bool)
    if flags.size != check.size * n_a:
        raise ValueError(f"{flags.size} optimal_actions for {check.size} check states x "
                         f"{n_a} actions (row-major: len(check_states) * n_actions)")
    optimal = np.ones((top + 1, n_a), dtype=bool)
    optimal[check] = flags.reshape(check.size, n_a)
    empty = [int(s) for s, row in zip(check, optimal[check]) if not row.any()]
    if empty:
        raise ValueError(f"no optimal action in check state {empty[0]}")
    if shift[0] == -1:
        if shift[1:] != (-1, -1):
            raise ValueError(f"shift_to {shift[1]} and shift_alternative {shift[2]} without a "
                             "shift_state (-1: none; then both -1 too)")
        to = np.zeros(n_a, dtype=bool)
        alt = to.copy()
        if any(msg.shift_to_actions) or any(msg.shift_alternative_actions):
            raise ValueError("shift actions without a shift_state")
        return ReceivedReference(optimal, check, None, to, alt, float(msg.gamma))
    if -1 in shift[1:]:
        raise ValueError(f"shift_state {shift[0]} needs shift_to and shift_alternative "
                         f"(got {shift[1]} and {shift[2]})")
    to = np.asarray(msg.shift_to_actions, dtype=bool)
    alt = np.asarray(msg.shift_alternative_actions, dtype=bool)
    if to.size != n_a or alt.size != n_a:
        raise ValueError(f"{to.size} shift_to_actions and {alt.size} "
                         f"shift_alternative_actions; {n_a} each (one per action) needed")
    return ReceivedReference(optimal, check, shift, to, alt, float(msg.gamma))


def as_field(typecode: str, values: np.ndarray) -> array.array:
    """``values`` as the array.array a numeric sequence field of that type code holds
    (``"I"`` uint32, ``"i"`` int32, ``"d"`` float64): rosidl copies it whole, where a list
    is converted element by element (no copy on our side if ``values`` is of that type)."""
    dtype = {"I": np.uint32, "i": np.int32, "d": np.float64}[typecode]
    return array.array(typecode, np.ascontiguousarray(values, dtype=dtype).tobytes())


def goal_to_msg(obs: Obs, goal: int, goal_value: float, states: np.ndarray,
                values: np.ndarray, node: Node, msg: GoalState | None = None) -> GoalState:
    """The goal of ``obs.state``, its T value, and its row of T (the observed successors
    ``states``, int32 in ascending order, and their ``values``), stamped now (into ``msg``
    if given)."""
    msg = GoalState() if msg is None else msg
    stamp_now(msg, node)
    msg.episode, msg.step, msg.state = obs.episode, obs.step, obs.state
    msg.goal_state, msg.t_value = goal, goal_value
    msg.successors = as_field("i", states)
    msg.successor_values = as_field("d", values)
    return msg


def env_stats_to_msg(copies: int, episode: int, step: int, counts, ignored_kinds,
                     node: Node, skill_shift: int = 0, skill_shifts: int = 0) -> EnvStats:
    msg = EnvStats()
    stamp_now(msg, node)
    msg.skill_shift, msg.skill_shifts = int(skill_shift), int(skill_shifts)
    msg.copies, msg.episode, msg.step = int(copies), int(episode), int(step)
    msg.applied_steps = int(counts.get("applied", 0))
    msg.episodes_started = int(counts.get("episodes", 0))
    msg.resent = int(counts.get("resent", 0))
    kinds = [k for k in ignored_kinds if counts.get(k, 0)]
    msg.ignored_kinds = kinds
    msg.ignored_counts = [int(counts[k]) for k in kinds]
    return msg


def summary_to_msg(summary, agent: str, counts, node: Node,
                   msg: EpisodeStats | None = None) -> EpisodeStats:
    """``summary`` as an EpisodeStats stamped now (into ``msg`` if given: a learner refills
    one)."""
    msg = EpisodeStats() if msg is None else msg
    stamp_now(msg, node)
    msg.agent = agent
    msg.episode, msg.steps, msg.total_steps = summary.episode, summary.steps, summary.total_steps
    msg.episode_return = float(summary.episode_return)
    msg.final_state = summary.final_state
    msg.policy_converged = converged_text(summary.policy_converged)
    msg.truncated = bool(summary.truncated)
    msg.ignored_observations = sum(counts.get(k, 0) for k in ("stale", "invalid", "no_spec",
                                                              "other_publisher"))
    msg.resent_observations = counts.get("duplicate", 0)
    return msg


def converged_text(converged: bool | None) -> str:
    """EpisodeStats.policy_converged: CONVERGED, NOT_CONVERGED or UNKNOWN (None)."""
    if converged is None:
        return EpisodeStats.UNKNOWN
    return EpisodeStats.CONVERGED if converged else EpisodeStats.NOT_CONVERGED


def batch_obs_to_msg(env: BatchLockStepEnv, node: Node) -> BatchObservation:
    msg = BatchObservation()
    stamp_now(msg, node)
    msg.incarnation = env.incarnation
    msg.round = env.round
    msg.episode = as_field("I", env.episode)
    msg.step = as_field("I", env.step)
    msg.state = as_field("i", env.state)
    msg.reward = as_field("d", env.reward)
    msg.terminal = env.terminal.tolist()
    msg.truncated = env.truncated.tolist()
    msg.previous_state = as_field("i", env.previous_state)
    msg.action = as_field("i", env.action)
    return msg


def batch_msg_fields(msg: BatchObservation) -> dict[str, np.ndarray]:
    """The per-copy arrays of a BatchObservation (rosidl hands us array.array or lists)."""
    return {"previous_state": np.asarray(msg.previous_state, dtype=np.int64),
            "action": np.asarray(msg.action, dtype=np.int64),
            "state": np.asarray(msg.state, dtype=np.int64),
            "reward": np.asarray(msg.reward, dtype=np.float64),
            "terminal": np.asarray(msg.terminal, dtype=bool),
            "truncated": np.asarray(msg.truncated, dtype=bool),
            "step": np.asarray(msg.step, dtype=np.int64),
            "episode": np.asarray(msg.episode, dtype=np.int64)}
