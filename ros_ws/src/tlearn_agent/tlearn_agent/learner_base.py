"""What the learner nodes share (``LearnerNode``, the base of t_learner, q_learner and
skill_controller, and ``BatchLearnerNode``): hyperparameters as ROS parameters declared from
the core's config dataclass (defaults, ranges, descriptions), validated as a batch, effective
from the next step; ``seed``, ``env_timeout``, ``executor``, ``busy_wait``; ``env_spec``
(latched) read to size the tables, with the convergence reference of a known model; the
warning when the env falls silent."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from rclpy.node import Node
from tlearn_core.models import MODELS, make, solve
from tlearn_msgs.msg import EnvSpec
from tlearn_ros import fault_log, messages, parameters, qos

ENV_TIMEOUT = (0.1, 3600.0)  # seconds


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
        self.busy_wait = parameters.declare_busy_wait(self)
        floats = [f.name for f in dataclasses.fields(config_class) if type(f.default) is float]
        self.add_pre_set_parameters_callback(
            parameters.integers_as_floats([*floats, "env_timeout"]))
        self.add_on_set_parameters_callback(parameters.config_validator(
            config_class, lambda: self.config, {"env_timeout": ENV_TIMEOUT}))
        self.add_post_set_parameters_callback(self._after_set)

        self.rng = np.random.default_rng(None if self.seed < 0 else self.seed)
        self.learner = None
        self.spec_text = ""
        self.last_obs_time = time.monotonic()
        self.env_silent = False
        self.kinds = fault_log.FaultLog(self)
        self.create_subscription(EnvSpec, "env_spec", self._on_spec, qos.LATCHED_QOS)
        self.create_timer(1.0, self._watch_env)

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

    # -- parameters ---------------------------------------------------------------------------

    def _after_set(self, params) -> None:
        for p in params:
            if p.name == "env_timeout":
                self.env_timeout = p.value
        names = {f.name for f in dataclasses.fields(self.config)}
        changes = {p.name: p.value for p in params if p.name in names}
        if changes:
            self.config = dataclasses.replace(self.config, **changes)
            if self.learner is not None:
                self.learner.with_config(self.config)
            self.get_logger().info(f"from the next step on: {changes}")

    # -- env_spec and the env's silence ---------------------------------------------------------

    def _on_spec(self, msg: EnvSpec) -> None:
        spec_text = messages.spec_key(msg.model, msg.n)
        if self.learner is not None and spec_text == self.spec_text \
                and (msg.n_states, msg.n_actions) == (self.learner.n_states,
                                                      self.learner.n_actions):
            self.env_restarted(msg)
            self.get_logger().info(f"env {spec_text} (re)announced; carrying on")
            return
        if self.learner is not None:
            self.get_logger().warning(f"env changed from {self.spec_text} to {spec_text}: "
                                      "starting with fresh tables")
        self.spec_text = spec_text
        self.start_learning(msg, *self.convergence_reference(msg))

    def convergence_reference(self, msg: EnvSpec) -> tuple:
        """(optimal, check_states, shift) of the announced env if it is a known model of
        that size (from ``solve`` with this learner's gamma), else Nones: no convergence or
        behaviour-shift flag then."""
        if msg.model not in MODELS:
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
