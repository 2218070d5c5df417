"""What the learner nodes share (``LearnerNode``, the base of t_learner, q_learner and
skill_controller, and ``BatchLearnerNode``): hyperparameters as ROS parameters declared from
the core's config dataclass (defaults, ranges, descriptions), validated as a batch, effective
from the next step; ``seed``, ``env_timeout``, ``executor``, ``busy_wait``; ``env_spec``
(latched) read to size the tables, with the convergence reference of a known model; the
warning when the env falls silent.

A learner serves one env: the first whose ``env_spec`` it can serve (one it cannot: no
states or actions, states or a_star out of range, labels not one per state, or tables and
reference model over ``max_table_bytes``, is refused, kind ``bad_spec``). Another env
announcing itself later is refused (kind ``other_env``) unless ``accept_new_env`` is true:
then the tables are saved aside first (``save_aside``). Step messages from publishers of
another DDS participant than the served env's ``env_spec`` are ignored (kind
``other_publisher``; ``check_publisher``)."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from rclpy.node import Node
from tlearn_core import sizes
from tlearn_core.models import MODELS, make, solve
from tlearn_msgs.msg import EnvSpec
from tlearn_ros import fault_log, messages, parameters, qos, spinning

ENV_TIMEOUT = (0.1, 3600.0)  # seconds
#: Default of ``max_table_bytes``: a fixed 2 GiB, whatever the machine has.
MAX_TABLE_BYTES = 2 * 2**30
#: Bytes of a DDS GUID prefix: the part of a publisher's GID that all the writers of one
#: DDS participant (one ROS context: one env process) share.
GID_PREFIX = 12


def publisher_prefix(info) -> bytes:
    """The participant part of the GID of the publisher of a message (its MessageInfo)."""
    return bytes(info["publisher_gid"]["data"][:GID_PREFIX])


class LearnerBase(Node):
    """Base of the learner nodes. A subclass says what it learns with (``declare_learner``:
    its config class) and, once the env announced itself, starts learning
    (``start_learning``) or carries on after a restart of the same env (``env_restarted``);
    it calls ``saw_observation`` for each observation that comes."""

    def __init__(self, name: str, **kwargs):
        super().__init__(name, **kwargs)
        config_class = self.declare_learner()
        self.config = parameters.declare_config(self, config_class)
        self.seed = parameters.declare(self, "seed", -1, parameters.descriptor(
            "seed of the learner's random generator; -1: fresh entropy", (-1, 2**62),
            kind=int, read_only=True), "-1 .. 2^62")
        self.env_timeout = parameters.declare(self, "env_timeout", 5.0, parameters.descriptor(
            "seconds without an observation before the env is reported silent",
            ENV_TIMEOUT, dynamic=True), "0.1 .. 3600")
        self.executor_name = parameters.declare_executor(self)
        check_publisher = parameters.declare(
            self, "check_publisher", True, parameters.descriptor(
                "take observations only from the env whose env_spec was accepted (its DDS "
                "participant), ignoring and counting others (kind other_publisher); false: "
                "from any publisher (a relay or bridge between env and learner that does not "
                "relay env_spec too). Not with executor events (no publisher known there)",
                read_only=True), "true or false")
        #: whether step messages come with their MessageInfo, to tell the served env's from
        #: others': not with the events executor (this rclpy's fails on such callbacks)
        self.checks_publisher = check_publisher and self.executor_name != "events"
        self.busy_wait = parameters.declare_busy_wait(self)
        self.accept_new_env = parameters.declare(
            self, "accept_new_env", False, parameters.descriptor(
                "true: a different env announcing itself is served instead of the one served "
                "(the tables learned are saved aside first, see save_aside); false: it is "
                "refused and the env served stays (set it true to switch to the last one "
                "refused)"), "true or false")
        self.max_table_bytes = parameters.declare(
            self, "max_table_bytes", MAX_TABLE_BYTES, parameters.descriptor(
                "bytes the tables of an env, with the reference model of a known model built "
                "to judge convergence, may take; an env_spec that needs more is refused "
                "(default a fixed 2 GiB)", (1, 2**62), kind=int, read_only=True),
            "1 .. 2^62")
        floats = [f.name for f in dataclasses.fields(config_class) if type(f.default) is float]
        self.add_pre_set_parameters_callback(
            parameters.integers_as_floats([*floats, "env_timeout"]))
        self.add_on_set_parameters_callback(parameters.config_validator(
            config_class, lambda: self.config, {"env_timeout": ENV_TIMEOUT}))
        self.add_post_set_parameters_callback(self._after_set)

        self.rng = np.random.default_rng(None if self.seed < 0 else self.seed)
        self.learner = None
        self.spec_text = ""
        #: the served env: GID prefix of its publishers (None: none served yet)
        self.env_prefix: bytes | None = None
        #: the last env_spec refused because another env is served, with its GID prefix
        self._refused: tuple[EnvSpec, bytes | None] | None = None
        self.last_obs_time = time.monotonic()
        self.env_silent = False
        self.kinds = fault_log.FaultLog(self)
        self.create_subscription(EnvSpec, "env_spec", self.step_callback(self._on_spec),
                                 qos.LATCHED_QOS)
        spinning.steady_timer(self, 1.0, self._watch_env)

    # -- for the subclasses -------------------------------------------------------------------

    def declare_learner(self) -> type:
        """Declare what chooses the learner (if anything); returns its config class."""
        raise NotImplementedError

    def start_learning(self, msg: EnvSpec, optimal, check_states, shift) -> None:
        """Make ``self.learner`` (fresh tables) for the env ``msg`` announces; ``optimal``,
        ``check_states`` and ``shift`` are its convergence reference (None: unknown model)."""
        raise NotImplementedError

    def env_restarted(self, msg: EnvSpec) -> None:
        """The same env announced itself again (it restarted): keep the tables."""
        raise NotImplementedError

    def table_bytes(self, n_states: int, n_actions: int) -> int:
        """Bytes of the tables ``start_learning`` would allocate for this env."""
        raise NotImplementedError

    def save_aside(self) -> str | None:
        """Save the tables, before they are replaced by another env's, to a new file (one
        that overwrites nothing); returns its path, or None if this node keeps no tables on
        disk. Raises OSError or ValueError if the save failed."""
        return None

    def step_callback(self, callback):
        """The callback for a step subscription: ``callback(msg, info)`` if the publisher is
        checked (``checks_publisher``), else one of the message alone that calls
        ``callback(msg, None)``."""
        if self.checks_publisher:
            return lambda msg, info: callback(msg, info)
        return lambda msg: callback(msg, None)

    def from_served_env(self, info) -> bool:
        """Whether a message (its MessageInfo) comes from the env served (any if none is
        yet, or no info); counts and warns (kind ``other_publisher``) if not."""
        if info is None or self.env_prefix is None or publisher_prefix(info) == self.env_prefix:
            return True
        self.kinds.warn("other_publisher", f"ignored a message from a publisher other than the "
                                           f"env served ({self.spec_text}); a relay between "
                                           "them? relay env_spec too, or start the learner "
                                           "with check_publisher:=false")
        return False

    # -- parameters ---------------------------------------------------------------------------

    def _after_set(self, params) -> None:
        for p in params:
            if p.name == "env_timeout":
                self.env_timeout = p.value
            elif p.name == "accept_new_env":
                self.accept_new_env = bool(p.value)
                if self.accept_new_env and self._refused is not None:
                    self._switch_to_refused()
        names = {f.name for f in dataclasses.fields(self.config)}
        changes = {p.name: p.value for p in params if p.name in names}
        if changes:
            self.config = dataclasses.replace(self.config, **changes)
            if self.learner is not None:
                self.learner.with_config(self.config)
            self.get_logger().info(f"from the next step on: {changes}")

    # -- env_spec and the env's silence ---------------------------------------------------------

    def _on_spec(self, msg: EnvSpec, info) -> None:
        prefix = None if info is None else publisher_prefix(info)
        spec_text = messages.spec_key(msg.model, msg.n)
        problem = self.spec_problem(msg)
        if problem:
            self.kinds.warn("bad_spec", f"refused the env_spec of {spec_text!r}: {problem}; "
                                        "waiting for an env this learner can serve")
            return
        if self.learner is not None and spec_text == self.spec_text \
                and (msg.n_states, msg.n_actions) == (self.learner.n_states,
                                                      self.learner.n_actions):
            self.env_prefix = prefix  # a restarted env has publishers of a new participant
            self._refused = None
            self.env_restarted(msg)
            self.get_logger().info(f"env {spec_text} (re)announced; carrying on")
            return
        if self.learner is not None:
            self._refused = (msg, prefix)
            if not self.accept_new_env:
                self.kinds.warn(
                    "other_env", f"another env announced itself: {spec_text} "
                    f"({msg.n_states} states, {msg.n_actions} actions); still serving "
                    f"{self.spec_text} with the tables learned, ignoring the other. To switch "
                    f"(the tables saved aside first): ros2 param set "
                    f"{self.get_fully_qualified_name()} accept_new_env true")
                return
            self._switch_to_refused()
            return
        self._serve(msg, prefix)

    def _serve(self, msg: EnvSpec, prefix: bytes) -> None:
        self.spec_text = messages.spec_key(msg.model, msg.n)
        self.env_prefix = prefix
        self._refused = None
        if not self.checks_publisher:
            why = "events executor" if self.executor_name == "events" else "check_publisher false"
            self.get_logger().info(f"{why}: observations from any publisher are taken")
        self.start_learning(msg, *self.convergence_reference(msg))

    def _switch_to_refused(self) -> None:
        """Serve the env last refused (``accept_new_env`` is true), the tables of the one
        served saved aside first; if that save fails, or that env is gone, stay."""
        msg, prefix = self._refused
        new = messages.spec_key(msg.model, msg.n)
        self._refused = None
        present = {bytes(p.endpoint_gid)[:GID_PREFIX]
                   for p in self.get_publishers_info_by_topic("env_spec")}
        if prefix is not None and prefix not in present:
            self.get_logger().warning(f"the env {new} is gone: still serving {self.spec_text}")
            return
        try:
            path = self.save_aside()
        except (OSError, ValueError) as err:
            self.get_logger().error(f"not switching from {self.spec_text} to {new}: cannot save "
                                    f"the tables learned aside: {err}")
            return
        kept = f"its tables saved aside to {path!r}" if path else "its tables dropped"
        self.get_logger().warning(f"accept_new_env: switching from {self.spec_text} to {new}, "
                                  f"{kept}")
        self._serve(msg, prefix)

    def spec_problem(self, msg: EnvSpec) -> str:
        """What makes ``msg`` an env this learner cannot serve (empty: nothing): no states or
        actions, states or a_star out of range, labels not one per state, or tables (with
        the reference model of a known model) larger than ``max_table_bytes``."""
        n_s, n_a = msg.n_states, msg.n_actions
        if n_s < 1 or n_a < 1:
            return f"{n_s} states and {n_a} actions; at least 1 of each is needed"
        if not 1 <= msg.start_state <= n_s:
            return f"start state {msg.start_state} is not one of the states 1 .. {n_s}"
        outside = [s for s in msg.terminal_states if not 1 <= s <= n_s]
        if outside:
            return f"terminal states {outside[:5]} are not among the states 1 .. {n_s}"
        if msg.a_star != EnvSpec.NO_ACTION and not 0 <= msg.a_star < n_a:
            return f"a_star {msg.a_star} is neither an action 0 .. {n_a - 1} nor -1 (none)"
        if len(msg.state_labels) != n_s:
            return f"{len(msg.state_labels)} state labels for {n_s} states"
        need = self.table_bytes(n_s, n_a) + self.reference_bytes(msg)
        if need > self.max_table_bytes:
            return (f"its tables (with the reference model) would take {sizes.describe(need)}, "
                    f"more than max_table_bytes {sizes.describe(self.max_table_bytes)}")
        return ""

    @staticmethod
    def _reference_shape(msg: EnvSpec):
        """The shape of the known model ``msg`` names, if it has the sizes ``msg`` says
        (None: no reference model is built for it)."""
        if msg.model not in MODELS or msg.model not in sizes.SHAPES or msg.n < 1:
            return None
        shape = sizes.model_shape(msg.model, int(msg.n))
        if (shape.n_states, shape.n_actions) != (msg.n_states, msg.n_actions):
            return None
        return shape

    def reference_bytes(self, msg: EnvSpec) -> int:
        """Bytes of building the reference model ``convergence_reference`` would build (0 if
        none): the model and its solution (value, Q and T# tables)."""
        shape = self._reference_shape(msg)
        if shape is None:
            return 0
        rows = shape.n_states + 1
        return sizes.mdp_bytes(shape) + 4 * rows * shape.n_actions * 8 + 2 * rows * rows * 8

    def convergence_reference(self, msg: EnvSpec) -> tuple:
        """(optimal, check_states, shift) of the announced env if it is a known model of
        that size (from ``solve`` with this learner's gamma), else Nones: no convergence or
        behaviour-shift flag then."""
        if self._reference_shape(msg) is None:  # (not built just to find it has other sizes)
            return None, None, None
        mdp = make(msg.model, msg.n)
        if (mdp.n_states, mdp.n_actions) != (msg.n_states, msg.n_actions):
            return None, None, None
        solution = solve(mdp, gamma=getattr(self.config, "gamma", 0.85))
        shift = None
        if mdp.shift:
            s, to, alt = mdp.shift
            shift = (mdp.shift, mdp.actions_reaching(s, to), mdp.actions_reaching(s, alt))
        return solution.optimal, solution.check_states, shift

    def saw_observation(self) -> None:
        """Note that the env is alive (for the silence warning)."""
        self.last_obs_time = time.monotonic()
        if self.env_silent:
            self.env_silent = False
            self.get_logger().info("observations again: carrying on")

    def _watch_env(self) -> None:
        if not self.env_silent and time.monotonic() - self.last_obs_time > self.env_timeout:
            self.env_silent = True
            self.get_logger().warning(f"no observation for {self.env_timeout:g} s: is the env "
                                      "running? waiting for it")
