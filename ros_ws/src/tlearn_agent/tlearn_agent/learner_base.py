"""What the learner nodes share (``LearnerNode``, the base of t_learner, q_learner and
skill_controller, and ``BatchLearnerNode``): hyperparameters as ROS parameters declared from
the core's config dataclass (defaults, ranges, descriptions), validated as a batch, effective
from the next step; ``seed``, ``env_timeout``, ``executor``, ``busy_wait``; ``env_spec``
(latched) read to size the tables; ``convergence_reference`` (latched) to judge convergence
by, each subscribed to again while the env is there without it (``qos.LatchedReader``); the
warning when the env falls silent.

A learner serves one env: the first whose ``env_spec`` it can serve (one it cannot: no
states or actions, states or a_star out of range, labels not one per state, a start
distribution that is none, or tables over ``max_table_bytes``, is refused, kind
``bad_spec``). Another env announcing itself later is refused (kind ``other_env``) unless
``accept_new_env`` is true: then the tables are saved aside first (``save_aside``). An env
of the same model from another DDS participant is the served env's restart once the served
one is gone (its env_spec publisher left the graph) or silent for ``env_timeout``: until
then it is refused too (``other_env``), and served as the restart, tables kept, at the
next env watch after that (at once with ``accept_new_env``; where rclpy names no publisher,
Jazzy's, always at once). Step
messages from publishers of another DDS participant than the served env's ``env_spec`` are
ignored (kind ``other_publisher``; ``check_publisher``; where rclpy names a message's
publisher: not Jazzy's), and so are those of another incarnation than its ``env_spec``'s
(kind ``other_incarnation``).

Convergence is judged only against what the env publishes on ``convergence_reference``
(its model's optimal actions at the states that matter): the learner knows no model. A
reference of another incarnation than the env served is ignored; one that does not fit the
env's sizes is refused (kind ``bad_reference``). Without one, ``policy_converged`` is
"unknown"."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from rclpy.node import Node
from tlearn_core import learners, sizes
from tlearn_msgs.msg import ConvergenceReference, EnvSpec
from tlearn_ros import fault_log, messages, parameters, qos, spinning

ENV_TIMEOUT = (0.1, 3600.0)  # seconds
#: Default of ``max_table_bytes``: a fixed 2 GiB, whatever the machine has.
MAX_TABLE_BYTES = 2 * 2**30
#: Bytes of a DDS GUID prefix: the part of a publisher's GID that all the writers of one
#: DDS participant (one ROS context: one env process) share.
GID_PREFIX = 12
#: The runs of the env whose convergence_reference a learner keeps besides the served run's
#: (the newest): a restarted env's can come before its env_spec.
REFERENCES_KEPT = 4


def publisher_prefix(info) -> bytes | None:
    """The participant part of the GID of the publisher of a message (its MessageInfo);
    None without info, or from an rclpy whose MessageInfo names no publisher (no
    ``publisher_gid``: Jazzy's 7.1): then the publisher cannot be checked."""
    gid = None if info is None else info.get("publisher_gid")
    return None if gid is None else bytes(gid["data"][:GID_PREFIX])


class LearnerBase(Node):
    """Base of the learner nodes. A subclass says what it learns with (``declare_learner``:
    its config class) and, once the env announced itself, starts learning
    (``start_learning``) or carries on after a restart of the same env (``env_restarted``);
    it calls ``saw_observation`` for each observation that comes."""

    def __init__(self, name: str, **kwargs):
        super().__init__(name, **kwargs)
        # the first step may compile the learning code for tens of seconds: said in the log
        learners.say_compiling_with(self.get_logger().info)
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
                "relay env_spec too). Not with executor events, nor on an rclpy that names "
                "no publisher in a message's MessageInfo (Jazzy's): no publisher known there",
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
                "bytes the tables of an env may take (estimated from its env_spec); an "
                "env_spec that needs more is refused (default a fixed 2 GiB)", (1, 2**62),
                kind=int, read_only=True), "1 .. 2^62")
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
        #: the GID prefixes of the publishers an env_spec came from (served, refused or not)
        self._spec_from: set[bytes] = set()
        #: the last env_spec refused because another env is served, with its GID prefix
        self._refused: tuple[EnvSpec, bytes | None] | None = None
        #: the last env_spec of the served env's model from another participant, refused
        #: while the served env is there, with its GID prefix: served as its restart after
        self._pending_restart: tuple[EnvSpec, bytes] | None = None
        #: the incarnation of the env served (0: none yet)
        self.incarnation = 0
        #: the last convergence_reference received of each run of the env (the newest
        #: REFERENCES_KEPT runs), by incarnation: one is applied once its run is served
        self._references: dict[int, ConvergenceReference] = {}
        #: the reference judged by (a ``Reference``-like object; None: unknown)
        self.reference = None
        self._gamma_warned: set[tuple[float, float]] = set()
        self.last_obs_time = time.monotonic()
        self.env_silent = False
        self.kinds = fault_log.FaultLog(self)
        # an env_spec taken counts, served or not
        self.spec_reader = qos.LatchedReader(self, EnvSpec, "env_spec", self._on_spec,
                                             self.kinds, "spec_missed",
                                             with_info=self.checks_publisher)
        # only the served run's reference counts as taken: a restarted env's own is waited
        # for (and subscribed to again if missed) even when another run's was taken before
        self.reference_reader = qos.LatchedReader(
            self, ConvergenceReference, "convergence_reference", self._on_reference,
            self.kinds, "reference_missed", wanted=self._of_served_run)
        spinning.steady_timer(self, 1.0, self._watch_env)
        self._finished = False

    def finish(self) -> None:
        """The node's last work before the middleware takes it down (``last_work``: the last
        checkpoint, the last reports), once: ``node_main.run`` calls it before it destroys
        the nodes, ``destroy_node`` in any case."""
        if not self._finished:
            self._finished = True
            self.last_work()

    def destroy_node(self) -> None:
        self.finish()
        super().destroy_node()

    # -- for the subclasses -------------------------------------------------------------------

    def last_work(self) -> None:
        """What ``finish`` does (nothing here)."""

    def declare_learner(self) -> type:
        """Declare what chooses the learner (if anything); returns its config class."""
        raise NotImplementedError

    def start_learning(self, msg: EnvSpec) -> None:
        """Make ``self.learner`` (fresh tables) for the env ``msg`` announces (the
        convergence reference comes apart: ``use_reference``)."""
        raise NotImplementedError

    def use_reference(self, reference) -> None:
        """Judge convergence by ``reference`` from now on (a ``tlearn_core.models.Reference``
        -like object: ``gamma``, ``optimal``, ``check_states``, ``shift``, ``to_actions``,
        ``alt_actions``), or by nothing (None: "unknown")."""
        raise NotImplementedError

    def env_restarted(self, msg: EnvSpec) -> None:
        """The same env announced itself again (it restarted): keep the tables."""
        raise NotImplementedError

    def table_bytes(self, n_states: int, n_actions: int, successors: int | None = None) -> int:
        """Bytes of the tables ``start_learning`` would allocate for this env
        (``successors``: the most distinct next states of a state, None: unknown)."""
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
        yet, or no publisher known); counts and warns (kind ``other_publisher``) if not."""
        prefix = publisher_prefix(info)
        if prefix is None or self.env_prefix is None or prefix == self.env_prefix:
            return True
        self.kinds.warn("other_publisher", f"ignored a message from a publisher other than the "
                                           f"env served ({self.spec_text}); a relay between "
                                           "them? relay env_spec too, or start the learner "
                                           "with check_publisher:=false")
        return False

    def from_served_run(self, incarnation: int) -> bool:
        """Whether a step message of ``incarnation`` comes from the run of the env served
        (its env_spec's incarnation); counts and warns (kind ``other_incarnation``) if not:
        a stray, or a restarted env whose env_spec has not come yet (it re-sends)."""
        if incarnation == self.incarnation:
            return True
        self.kinds.warn("other_incarnation", f"ignored a message of incarnation {incarnation}: "
                                             f"the env served ({self.spec_text}) is "
                                             f"incarnation {self.incarnation}; another run "
                                             "takes its env_spec first")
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
                if self.accept_new_env:
                    self._take_pending_restart()
        names = {f.name for f in dataclasses.fields(self.config)}
        changes = {p.name: p.value for p in params if p.name in names}
        if changes:
            self.config = dataclasses.replace(self.config, **changes)
            if self.learner is not None:
                self.learner.with_config(self.config)
            self.get_logger().info(f"from the next step on: {changes}")
            if "gamma" in changes:
                self._check_gamma()

    # -- env_spec and the env's silence ---------------------------------------------------------

    def _on_spec(self, msg: EnvSpec, info=None) -> None:
        prefix = publisher_prefix(info)
        if prefix is not None:
            self._spec_from.add(prefix)
        spec_text = messages.spec_key(msg.model, msg.n)
        problem = self.spec_problem(msg)
        if problem:
            self.kinds.warn("bad_spec", f"refused the env_spec of {spec_text!r}: {problem}; "
                                        "waiting for an env this learner can serve")
            return
        if self.learner is not None and spec_text == self.spec_text \
                and (msg.n_states, msg.n_actions) == (self.learner.n_states,
                                                      self.learner.n_actions):
            if prefix == self.env_prefix and msg.incarnation == self.incarnation != 0:
                return  # the served run's announcement again (a reader made again gets it)
            if self._served_env_stays(prefix):
                self._pending_restart = (msg, prefix)
                self.kinds.warn(
                    "other_env", f"another env of {spec_text} announced itself from another "
                    f"process while the env served is there: still serving that one, "
                    f"ignoring the other; it is served as the env's restart, with the tables "
                    f"learned, once the env served is gone or silent for env_timeout (or at "
                    f"once: ros2 param set {self.get_fully_qualified_name()} accept_new_env "
                    f"true)")
                return
            self._restarted(msg, prefix)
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

    def _restarted(self, msg: EnvSpec, prefix: bytes | None) -> None:
        """The env served restarted as ``msg`` announces: carry on with the tables. An env
        refused earlier (``_refused``, ``_pending_restart``) stays refused, still to be served
        when told or when the served one goes, unless it was this participant's."""
        self.env_prefix = prefix  # a restarted env has publishers of a new participant
        if self._refused is not None and self._refused[1] == prefix:
            self._refused = None
        if self._pending_restart is not None and self._pending_restart[1] == prefix:
            self._pending_restart = None
        self._set_incarnation(msg.incarnation)
        self.env_restarted(msg)
        self.get_logger().info(f"env {self.spec_text} (re)announced; carrying on")

    def _env_spec_prefixes(self) -> set[bytes]:
        """The GID prefixes of the env_spec publishers in the graph now."""
        return {bytes(p.endpoint_gid)[:GID_PREFIX]
                for p in self.get_publishers_info_by_topic("env_spec")}

    def _served_env_stays(self, prefix: bytes | None) -> bool:
        """Whether an env_spec of the served model from publisher ``prefix`` is refused for
        now: it is another participant's, while the served env is in the graph and not
        silent (and ``accept_new_env`` is false). Without publisher GIDs, never."""
        if prefix is None or self.env_prefix is None or prefix == self.env_prefix \
                or self.accept_new_env or self.env_silent:
            return False
        return self.env_prefix in self._env_spec_prefixes()

    def _take_pending_restart(self) -> None:
        """Serve the env refused as a restart (``_pending_restart``) once the served env is
        gone or silent; drop it if it is gone itself."""
        if self._pending_restart is None:
            return
        msg, prefix = self._pending_restart
        if prefix not in self._env_spec_prefixes():
            self._pending_restart = None
            self.get_logger().info(f"the other env of {self.spec_text} is gone: still serving "
                                   "the env served")
        elif not self._served_env_stays(prefix):
            self._restarted(msg, prefix)

    def _serve(self, msg: EnvSpec, prefix: bytes | None) -> None:
        self.spec_text = messages.spec_key(msg.model, msg.n)
        self.env_prefix = prefix
        self._refused = self._pending_restart = None
        if not self.checks_publisher:
            why = "events executor" if self.executor_name == "events" else "check_publisher false"
            self.get_logger().info(f"{why}: observations from any publisher are taken")
        elif prefix is None:
            self.get_logger().info("this rclpy names no publisher in a message's MessageInfo "
                                   "(no publisher_gid): observations from any publisher are "
                                   "taken")
        self.reference = None
        self.incarnation = int(msg.incarnation)  # (an observation held may be taken now)
        self.start_learning(msg)
        self._set_incarnation(msg.incarnation)

    def _switch_to_refused(self) -> None:
        """Serve the env last refused (``accept_new_env`` is true), the tables of the one
        served saved aside first; if that save fails, or that env is gone, stay."""
        msg, prefix = self._refused
        new = messages.spec_key(msg.model, msg.n)
        self._refused = None
        if prefix is not None and prefix not in self._env_spec_prefixes():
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
        actions, states or a_star out of range, labels not one per state, a start
        distribution that is none, or tables larger than ``max_table_bytes``."""
        n_s, n_a = msg.n_states, msg.n_actions
        if n_s < 1 or n_a < 1:
            return f"{n_s} states and {n_a} actions; at least 1 of each is needed"
        if msg.start_state != -1 and not 1 <= msg.start_state <= n_s:
            return (f"start state {msg.start_state} is neither one of the states 1 .. {n_s} "
                    "nor -1 (an uncertain start)")
        if msg.accepts_first_action and msg.start_state == -1:
            return "accepts_first_action with no certain start state (start_state -1)"
        starts, probs = list(msg.start_states), list(msg.start_probabilities)
        if len(starts) != len(probs):
            return f"{len(starts)} start states but {len(probs)} start probabilities"
        if [s for s in starts if not 1 <= s <= n_s]:
            return (f"start states {[s for s in starts if not 1 <= s <= n_s][:5]} are not "
                    f"among the states 1 .. {n_s}")
        if probs and not (all(math.isfinite(p) and p >= 0.0 for p in probs)
                          and abs(math.fsum(probs) - 1.0) <= 1e-6):
            return "the start probabilities are not a distribution (>= 0, summing to 1)"
        outside = [s for s in msg.terminal_states if not 1 <= s <= n_s]
        if outside:
            return f"terminal states {outside[:5]} are not among the states 1 .. {n_s}"
        if msg.a_star != EnvSpec.NO_ACTION and not 0 <= msg.a_star < n_a:
            return f"a_star {msg.a_star} is neither an action 0 .. {n_a - 1} nor -1 (none)"
        if len(msg.state_labels) != n_s:
            return f"{len(msg.state_labels)} state labels for {n_s} states"
        need = self.table_bytes(n_s, n_a, int(msg.max_successors) or None)
        if need > self.max_table_bytes:
            return (f"its tables would take {sizes.describe(need)}, more than "
                    f"max_table_bytes {sizes.describe(self.max_table_bytes)}")
        return ""

    # -- convergence_reference --------------------------------------------------------------------

    def _on_reference(self, msg: ConvergenceReference) -> None:
        """A reference (latched: also one published before this learner started): kept
        by its run, and applied if it is the served env's. Another run's (a restarted env's
        before its env_spec, a stray env's) does not replace the served run's."""
        self._references.pop(msg.incarnation, None)
        self._references[msg.incarnation] = msg  # the newest last
        for old in [i for i in self._references if i != self.incarnation][:-REFERENCES_KEPT]:
            del self._references[old]
        if self.learner is not None and msg.incarnation == self.incarnation:
            self._apply_reference()

    def _of_served_run(self, msg: ConvergenceReference) -> bool:
        return msg.incarnation == self.incarnation

    def _set_incarnation(self, incarnation: int) -> None:
        """The env served is this run of it: its reference applies (if it came already);
        a reference of another run does not (convergence is unknown until its own comes)."""
        self.incarnation = int(incarnation)
        if self.incarnation in self._references:
            self.reference_reader.taken = True
            self._apply_reference()
            return
        self.reference_reader.rearm()  # this run's own is to come: missed, it is asked again
        if self.reference is not None:
            self.reference = None
            self.use_reference(None)

    def _apply_reference(self) -> None:
        msg = self._references[self.incarnation]
        try:
            reference = messages.reference_from_msg(msg, self.learner.n_states,
                                                    self.learner.n_actions)
            self.use_reference(reference)
        except ValueError as err:
            self.kinds.warn("bad_reference", f"refused the convergence_reference of "
                                             f"{self.spec_text}: {err}; policy_converged "
                                             "stays unknown")
            self.reference = None
            self.use_reference(None)
            return
        self.reference = reference
        self.get_logger().info(f"convergence judged against the env's reference: "
                               f"{len(reference.check_states)} check states, gamma "
                               f"{reference.gamma:g}")
        self._check_gamma()

    def _check_gamma(self) -> None:
        """Warn (once for each pair) if the reference is for another discount than this
        learner's: its greedy policy may be optimal for its own and still differ."""
        own = getattr(self.config, "gamma", None)
        if self.reference is None or own is None or own == self.reference.gamma:
            return
        pair = (float(self.reference.gamma), float(own))
        if pair not in self._gamma_warned:
            self._gamma_warned.add(pair)
            self.get_logger().warning(
                f"convergence judged for gamma {self.reference.gamma:g} (the env's "
                f"reference_gamma), this learner's gamma is {own:g}")

    def _spec_unheard(self) -> bool:
        """Whether an env_spec publisher is matched whose env_spec never came, while the
        served env's publisher is known: a restarted env's, say, whose latched env_spec the
        reader missed (its observations are then another publisher's, ignored). Without
        publisher GIDs (Jazzy's MessageInfo), never."""
        if self.env_prefix is None:
            return False
        return bool(self._env_spec_prefixes() - self._spec_from)

    def saw_observation(self) -> None:
        """Note that the env is alive (for the silence warning)."""
        self.last_obs_time = time.monotonic()
        if self.env_silent:
            self.env_silent = False
            self.get_logger().info("observations again: carrying on")

    def _watch_env(self) -> None:
        if self.spec_reader.taken and self._spec_unheard():
            self.spec_reader.rearm()  # asked again if nothing comes from it meanwhile
        self.spec_reader.watch()
        if self.learner is not None:  # the env served latches its reference too
            self.reference_reader.watch()
        if not self.env_silent and time.monotonic() - self.last_obs_time > self.env_timeout:
            self.env_silent = True
            self.get_logger().warning(f"no observation for {self.env_timeout:g} s: is the env "
                                      "running? waiting for it")
        self._take_pending_restart()
