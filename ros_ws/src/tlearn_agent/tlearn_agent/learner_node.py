"""What the learner nodes share: a thin ROS wrapper around a core ``Learner`` and
``AgentLoop``.

Reads ``env_spec`` (latched) to size its tables, learns from ``observation``, publishes
``action`` and one ``episode_stats`` per episode, serves ``save_table`` / ``load_table``
(``.npz``, never pickled). Hyperparameters are ROS parameters declared from the core's config
dataclass (defaults, ranges, descriptions), validated as a batch, effective from the next step.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import rclpy
from rclpy.node import Node
from tlearn_core import ALGORITHMS, AgentLoop, storage
from tlearn_core.batch import BatchLearner
from tlearn_core.models import MODELS, make, solve
from tlearn_msgs.msg import Action, EnvSpec, EpisodeStats, Observation
from tlearn_msgs.srv import LoadTable, SaveTable
from tlearn_ros import fault_log, messages, parameters, qos, spinning

from .batch_learner import BatchLearnerIO

ENV_TIMEOUT = (0.1, 3600.0)  # seconds


class LearnerNode(Node):
    """Base of ``t_learner``, ``q_learner`` and ``skill_controller``."""

    learner_class: type = object
    answers_default = True
    defer = False

    def __init__(self, name: str, **kwargs):
        super().__init__(name, **kwargs)
        config_class = self.learner_class.config_class
        self.config = parameters.declare_config(self, config_class)
        self.seed = parameters.declare(self, "seed", -1, parameters.descriptor(
            "seed of the learner's random generator; -1: fresh entropy", (-1, 2**62),
            kind=int, read_only=True), "-1 .. 2^62")
        self.env_timeout = parameters.declare(self, "env_timeout", 5.0, parameters.descriptor(
            "seconds without an observation before the env is reported silent",
            ENV_TIMEOUT, dynamic=True), "0.1 .. 3600")
        self.batch = parameters.declare(self, "batch", 1, parameters.descriptor(
            "independent learners in this node, one per copy of a batch env (batch:=K on "
            "the env too); above 1 they talk on observation_batch / action_batch",
            (1, 10_000), read_only=True, kind=int), "1 .. 10000")
        if self.batch > 1 and self.learner_class.algorithm not in ALGORITHMS:
            raise parameters.StartupError(name, f"parameter batch: {name} runs one learner only")
        self.load_path = parameters.declare(self, "load_path", "", parameters.descriptor(
            "table file (.npz) to start from when the env announces itself; a missing file "
            "means a fresh start (so it can be the checkpoint_path)", read_only=True),
            "a path or empty")
        self.checkpoint_path = parameters.declare(self, "checkpoint_path", "", parameters.descriptor(
            "table file written every checkpoint_every episodes and at shutdown (atomic)",
            read_only=True), "a path or empty")
        self.checkpoint_every = parameters.declare(self, "checkpoint_every", 0, parameters.descriptor(
            "episodes between checkpoints; 0: only at shutdown", (0, 10**9), read_only=True,
            kind=int), "0 .. 1e9")
        if self.batch > 1 and (self.load_path or self.checkpoint_path):
            raise parameters.StartupError(name, "load_path and checkpoint_path are for batch:=1")
        self.executor_name = parameters.declare_executor(self)
        self.busy_wait = parameters.declare_busy_wait(self)
        self.answers = self.declare_answers()
        floats = [f.name for f in dataclasses.fields(config_class) if type(f.default) is float]
        self.add_pre_set_parameters_callback(parameters.integers_as_floats([*floats, "env_timeout"]))
        self.add_on_set_parameters_callback(parameters.config_validator(
            config_class, lambda: self.config, {"env_timeout": ENV_TIMEOUT}))
        self.add_post_set_parameters_callback(self._after_set)

        self.rng = np.random.default_rng(None if self.seed < 0 else self.seed)
        self.learner = None
        self.loop: AgentLoop | None = None
        self.spec_text = ""
        self.ignored_no_spec = 0
        self._early: Observation | None = None  # the last observation before env_spec
        self.last_obs_time = time.monotonic()
        self.env_silent = False

        self.kinds = fault_log.FaultLog(self)
        self.create_subscription(EnvSpec, "env_spec", self._on_spec, qos.LATCHED_QOS)
        if self.batch > 1:  # the batch topics only, from the start (a driver can wait on them)
            self.batch_io = BatchLearnerIO(self, self.batch)
        else:
            # one message object each, refilled: publish copies it out
            self._action_msg = Action(agent=self.get_name())
            self._stats_msg = EpisodeStats()
            self.action_pub = self.create_publisher(
                Action, "action", qos.STEP_QOS,
                event_callbacks=qos.qos_events(self, "action", self.kinds, True))
            # one report per episode, up to hundreds a second: RECORD_QOS's history of 1000
            # would not cover the seconds to the next heartbeat anyway
            self.stats_pub = self.create_publisher(EpisodeStats, "episode_stats",
                                                   qos.STEP_QOS)
            spinning.step_subscription(self, self.create_subscription(
                Observation, "observation", self._on_observation, qos.STEP_QOS,
                event_callbacks=qos.qos_events(self, "observation", self.kinds, False)))
        self.create_service(SaveTable, "save_table", self._on_save)
        self.create_service(LoadTable, "load_table", self._on_load)
        self.create_timer(1.0, self._watch_env)

    # -- hooks for the subclasses -------------------------------------------------------------

    def declare_answers(self) -> bool:
        return self.answers_default

    def after_observation(self, obs) -> None:
        """Called after each new observation was taken (the T-learner names goals here)."""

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

    # -- topics ---------------------------------------------------------------------------------

    def _on_spec(self, msg: EnvSpec) -> None:
        spec_text = messages.spec_key(msg.model, msg.n)
        # the env takes the next episode's first action as the answer to a terminal
        start_state = msg.start_state if msg.accepts_first_action else None
        if self.learner is not None and spec_text == self.spec_text \
                and (msg.n_states, msg.n_actions) == (self.learner.n_states,
                                                      self.learner.n_actions):
            self.loop.env_restarted()  # the same env again (restarted): keep learning
            self.loop.start_state = start_state
            self.get_logger().info(f"env {spec_text} (re)announced; carrying on")
            return
        if self.learner is not None:
            self.get_logger().warning(f"env changed from {self.spec_text} to {spec_text}: "
                                      "starting with fresh tables")
        optimal = check = shift = None
        if msg.model in MODELS:
            mdp = make(msg.model, msg.n)
            if (mdp.n_states, mdp.n_actions) == (msg.n_states, msg.n_actions):
                solution = solve(mdp, gamma=getattr(self.config, "gamma", 0.85))
                optimal, check = solution.optimal, solution.check_states
                if mdp.shift:
                    s, to, alt = mdp.shift
                    shift = (mdp.shift, mdp.actions_reaching(s, to),
                             mdp.actions_reaching(s, alt))
        self.spec_text = spec_text
        if self.batch > 1:
            self.learner = BatchLearner(self.learner_class.algorithm, msg.n_states,
                                        msg.n_actions, self.batch, self.config, self.rng,
                                        optimal, check, shift)
            self.loop = self.batch_io.attach(self.learner)
            self.get_logger().info(f"env {spec_text}: {self.batch} learners on "
                                   f"{self.resolve_topic_name('observation_batch')}")
            return
        self.learner = self.learner_class(msg.n_states, msg.n_actions, self.config, self.rng)
        if self.load_path:
            self._load_at_start()
        self.loop = AgentLoop(self.learner, answers=self.answers, defer=self.defer,
                              optimal=optimal, check_states=check,
                              start_state=start_state,
                              send=lambda reply: self.send(reply),  # as self.send is now
                              wants_summary=self._wants_summary)
        self.get_logger().info(f"env {spec_text}: {msg.n_states} states, {msg.n_actions} "
                               f"actions; {'answering' if self.answers else 'not answering'}")
        early, self._early = self._early, None
        if early is not None:  # it came first (its topic matched first): taken now
            self._on_observation(early)

    def saw_observation(self) -> None:
        """Note that the env is alive (for the silence warning)."""
        self.last_obs_time = time.monotonic()
        if self.env_silent:
            self.env_silent = False
            self.get_logger().info("observations again: carrying on")

    def _on_observation(self, msg: Observation) -> None:
        if self.loop is None:
            # the env's topics can match in any order: the latest observation waits for
            # env_spec, an earlier one is ignored (the env re-sends the one it waits for)
            self.saw_observation()
            if self._early is not None:
                self.ignored_no_spec += 1
            self._early = msg
            self.kinds.warn("no_spec", "observation before env_spec: the latest is kept until "
                                       "the env announces itself")
            return
        obs = messages.msg_to_obs(msg)
        verdict, _, summary = self.loop.on_observation(obs)  # the reply is sent from in there
        self.saw_observation()
        if verdict == "invalid":
            self.kinds.warn("invalid", f"ignored an invalid observation (episode {obs.episode} "
                                       f"step {obs.step}): {self.loop.problem(obs)}")
        elif verdict == "stale":
            self.kinds.warn("stale", f"ignored an old observation: episode {obs.episode} step "
                                     f"{obs.step}")
        if verdict == "new":
            self.after_observation(obs)
            if self.loop.started is not None:  # answered with the next episode's first action
                self.after_observation(self.loop.started)
        if summary is not None:
            counts = dict(self.loop.counts, no_spec=self.ignored_no_spec)
            self.stats_pub.publish(messages.summary_to_msg(summary, self.get_name(), counts, self,
                                                         self._stats_msg))
            if self.checkpoint_every and summary.episode % self.checkpoint_every == 0:
                self.checkpoint()

    def _wants_summary(self) -> bool:
        """Whether to sum up the episode that just ended: for a checkpoint, or for someone
        on ``episode_stats`` (asked once an episode: the count DDS keeps of the matched
        subscriptions). Nobody there: no convergence check, no report (a volatile topic
        keeps nothing for a subscriber yet to come)."""
        return self.checkpoint_every > 0 or self.stats_pub.get_subscription_count() > 0

    def checkpoint(self) -> bool:
        """Save the tables to ``checkpoint_path`` (atomically); False if it failed."""
        if not self.checkpoint_path or self.learner is None or self.batch > 1:
            return False
        try:
            storage.save_tables(self.checkpoint_path, self.learner, self.spec_text)
        except OSError as err:
            self.kinds.warn("checkpoint_failed", f"cannot write the checkpoint "
                                                 f"{self.checkpoint_path!r}: {err}")
            return False
        return True

    def _load_at_start(self) -> None:
        try:
            storage.load_tables(self.load_path, self.learner, self.spec_text)
        except FileNotFoundError:
            self.get_logger().info(f"no table at {self.load_path!r} yet: starting fresh")
        except (OSError, ValueError) as err:
            self.get_logger().error(f"not loading {self.load_path!r}: {err}; starting fresh")
        else:
            self.get_logger().info(f"carrying on from {self.load_path!r}")

    def destroy_node(self) -> None:
        if self.checkpoint_path and self.checkpoint():
            self.get_logger().info(f"tables saved to {self.checkpoint_path!r}")
        if rclpy.ok(context=self.context):
            if self.batch > 1:
                self.batch_io.flush_stats()  # the episodes ended since the last report
            qos.linger(self.batch_io.stats_pub if self.batch > 1 else self.stats_pub)
        super().destroy_node()

    def send(self, reply) -> None:
        """Publish ``reply`` on ``action`` (the loop calls this the moment it knows it)."""
        msg = self._action_msg  # its slots (see messages.slots): a Reply holds ints
        msg._episode, msg._step, msg._action = reply
        self.action_pub.publish(msg)

    def _watch_env(self) -> None:
        if not self.env_silent and time.monotonic() - self.last_obs_time > self.env_timeout:
            self.env_silent = True
            self.get_logger().warning(f"no observation for {self.env_timeout:g} s: is the env "
                                      "running? waiting for it")

    # -- services ---------------------------------------------------------------------------------

    def _table_service(self, response, what: str, action) -> object:
        """Run ``action()`` (a save or a load) for a service; the answer says what happened."""
        if self.batch > 1:
            response.success, response.message = False, "not available with batch > 1"
        elif self.learner is None:
            response.success, response.message = False, "no table yet: no env_spec received"
        else:
            try:
                action()
            except (OSError, ValueError) as err:
                response.success, response.message = False, f"not {what}: {err}"
            else:
                response.success, response.message = True, what
        return response

    def _on_save(self, request: SaveTable.Request, response: SaveTable.Response):
        return self._table_service(
            response, f"saved to {request.path!r}",
            lambda: storage.save_tables(request.path, self.learner, self.spec_text))

    def _on_load(self, request: LoadTable.Request, response: LoadTable.Response):
        return self._table_service(
            response, f"loaded {request.path!r}",
            lambda: storage.load_tables(request.path, self.learner, self.spec_text))
