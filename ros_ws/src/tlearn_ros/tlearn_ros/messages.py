"""Messages <-> the core's types: observations, actions, goals, the env's spec, statistics
(single and batch). Every header is stamped with the node's clock (``Stamper``)."""

from __future__ import annotations

import array
import operator
import time
import weakref

import numpy as np
from rclpy.clock import JumpThreshold
from rclpy.node import Node
from tlearn_core.lockstep import BatchLockStepEnv, Obs
from tlearn_core.models import TabularMDP
from tlearn_msgs.msg import (
    Action,
    BatchObservation,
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
_OBS_SLOTS = slots(Observation, "episode step state reward terminal previous_state action")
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
     msg._action) = (obs.episode, obs.step, obs.state, float(obs.reward), bool(obs.terminal),
                     obs.previous_state, obs.action)
    return msg


def msg_to_obs(msg: Observation, _new=tuple.__new__,
               _fields=operator.attrgetter(*_OBS_SLOTS)) -> Obs:
    stamp = msg._header._stamp  # (the Obs made from a tuple: a learner does this every step)
    return _new(Obs, (*_fields(msg), stamp._sec * 1_000_000_000 + stamp._nanosec))


def spec_key(model: str, n: int) -> str:
    """The text that identifies an env in saved tables."""
    return f"{model} n={n}"


def spec_to_msg(mdp: TabularMDP, model: str) -> EnvSpec:
    msg = EnvSpec()
    msg.model, msg.n = model, int(mdp.n or 0)
    msg.n_states, msg.n_actions = mdp.n_states, mdp.n_actions
    msg.state_labels = list(mdp.state_labels)
    msg.start_state = mdp.start_state
    msg.terminal_states = list(mdp.terminal_states)
    msg.a_star = EnvSpec.NO_ACTION if mdp.a_star is None else mdp.a_star
    return msg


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
                     node: Node) -> EnvStats:
    msg = EnvStats()
    stamp_now(msg, node)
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
    msg.policy_converged = bool(summary.policy_converged)
    msg.ignored_observations = sum(counts.get(k, 0) for k in ("stale", "invalid", "no_spec",
                                                              "other_publisher"))
    msg.resent_observations = counts.get("duplicate", 0)
    return msg


def batch_obs_to_msg(env: BatchLockStepEnv, node: Node) -> BatchObservation:
    msg = BatchObservation()
    stamp_now(msg, node)
    msg.round = env.round
    msg.episode = as_field("I", env.episode)
    msg.step = as_field("I", env.step)
    msg.state = as_field("i", env.state)
    msg.reward = as_field("d", env.reward)
    msg.terminal = env.terminal.tolist()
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
            "step": np.asarray(msg.step, dtype=np.int64),
            "episode": np.asarray(msg.episode, dtype=np.int64)}
