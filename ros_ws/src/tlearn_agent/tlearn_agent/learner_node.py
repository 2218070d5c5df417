"""What the single learner nodes share (t_learner, q_learner, skill_controller): a thin ROS
wrapper around a core ``Learner`` and ``AgentLoop``.

Reads ``env_spec`` (latched) to size its tables, learns from ``observation``, publishes
``action`` and one ``episode_stats`` per episode, serves its own ``~/save_table`` /
``~/load_table`` (``.npz``, never pickled: ``/t_learner/save_table``, so t_learner and
skill_controller in one namespace do not share a name). A ``load_path`` that exists but is no
table file for the env stops the node at start (exit status 2, one line); only a missing one
is a fresh start; ``load_tables`` (as ``~/load_table``'s ``tables``) picks what it loads:
everything, or the value table alone (``storage.PARTS``: T with fresh counts, Q), which also
loads from a table of the same model saved in a changed world. Hyperparameters are ROS
parameters declared from the core's config dataclass (defaults, ranges, descriptions),
validated as a batch, effective from the next step (see ``learner_base``). One learner: K
learners in one node are ``batch_learner``'s job.
"""

from __future__ import annotations

import re
import time
import zipfile
from pathlib import Path

import rclpy
from tlearn_core import ALGORITHMS, AgentLoop, sizes, storage
from tlearn_msgs.msg import Action, EnvSpec, EpisodeStats, Observation
from tlearn_msgs.srv import LoadTable, SaveTable
from tlearn_ros import messages, parameters, qos, spinning

from .learner_base import LearnerBase


class LearnerNode(LearnerBase):
    """Base of ``t_learner``, ``q_learner`` and ``skill_controller``."""

    learner_class: type = object
    answers_default = True
    defer = False
    #: Set in ``__init__``; a node whose start-up was refused (rclpy still destroys it) has
    #: neither a checkpoint to write nor reports to linger for.
    checkpoint_path = ""
    stats_pub = None
    exit_status = 0

    def __init__(self, name: str, **kwargs):
        super().__init__(name, **kwargs)
        self.table_dir = Path(parameters.declare(
            self, "table_dir", str(storage.default_table_dir()), parameters.descriptor(
                "the only folder save_table writes to and load_table reads from (.npz "
                "regular files; a request's path is taken relative to it; created when "
                "first saved to)", read_only=True), "a folder")).expanduser().absolute()
        if self.table_dir.exists() and not self.table_dir.is_dir():
            raise parameters.StartupError(self.get_name(), f"parameter table_dir: "
                                          f"{str(self.table_dir)!r} is not a folder")
        self.load_path = parameters.declare(self, "load_path", "", parameters.descriptor(
            "table file (.npz) to start from when the env announces itself; a missing file "
            "means a fresh start (so it can be the checkpoint_path), one that cannot be read "
            "or does not fit the env stops the node (exit status 2); may be anywhere (given "
            "at start, it is allowed outside table_dir, and load_table may read it too)",
            read_only=True), "a path or empty")
        choices = storage.table_choices(self.learner_class.algorithm)
        self.load_choice = parameters.declare(self, "load_tables", storage.ALL,
                                              parameters.descriptor(
            "what load_path loads: all (everything, only from a table of the env it was "
            f"saved for), or {' / '.join(choices[1:]) or 'nothing else here'} alone (the "
            "rest fresh; also from a table of the same model and size saved in a changed "
            "world: other model_kwargs)", read_only=True), " or ".join(choices))
        try:
            self.load_choice = storage.check_choice(self.learner_class.algorithm,
                                                    self.load_choice)
        except ValueError as err:
            raise parameters.StartupError(self.get_name(), f"parameter load_{err}") from None
        #: the StartupError that stops the node once it runs (its load_path did not fit the
        #: env announced): ``node_main.run`` ends the spin and reports it (one line, status 2)
        self.refusals: list[parameters.StartupError] = []
        if self.load_path:
            self._check_load_path()
        #: whether the load_path is still to be loaded: at the first env only (a switch to
        #: another env later, accept_new_env, starts that env's tables fresh)
        self._load_pending = bool(self.load_path)
        self.checkpoint_path = parameters.declare(
            self, "checkpoint_path", "", parameters.descriptor(
                "table file written every checkpoint_every episodes and at shutdown (atomic); "
                "may be anywhere (given at start, it is allowed outside table_dir, and "
                "save_table / load_table may name it too); a save that fails at shutdown is "
                "logged as an error and the exit status is 1", read_only=True),
            "a path or empty")
        self.checkpoint_every = parameters.declare(
            self, "checkpoint_every", 0, parameters.descriptor(
                "episodes between checkpoints; 0: only at shutdown", (0, 10**9),
                read_only=True, kind=int), "0 .. 1e9")
        #: 1 once a save at shutdown failed: the exit status ``node_main.run`` returns
        self.exit_status = 0
        if self.checkpoint_path:
            removed = storage.remove_stale_temporaries(self.checkpoint_path)
            if removed:
                self.get_logger().info(
                    f"removed {len(removed)} temporary file(s) left by an interrupted "
                    f"checkpoint beside {self.checkpoint_path!r}: {', '.join(removed)}")
        self.answers = self.declare_answers()
        self.loop: AgentLoop | None = None
        self.ignored_no_spec = 0
        #: the last observation before env_spec, with its MessageInfo
        self._early: tuple[Observation, dict | None] | None = None

        # one message object each, refilled: publish copies it out
        self._action_msg = Action(agent=self.get_name())
        self._stats_msg = EpisodeStats()
        self.action_pub = self.create_publisher(
            Action, "action", qos.STEP_QOS,
            event_callbacks=qos.qos_events(self, "action", self.kinds, True))
        # one report per episode while someone listens, the last STATS_KEPT of them kept for
        # a subscriber yet to come (transient local)
        self.stats_pub = self.create_publisher(EpisodeStats, "episode_stats", qos.STATS_QOS)
        # with each message's MessageInfo: only the served env's publisher is listened to
        spinning.step_subscription(self, self.create_subscription(
            Observation, "observation", self.step_callback(self._on_observation),
            qos.STEP_QOS, event_callbacks=qos.qos_events(self, "observation", self.kinds,
                                                         False)))
        # the node's own (private) names: two learners in one namespace do not share them
        self.create_service(SaveTable, "~/save_table", self._on_save)
        self.create_service(LoadTable, "~/load_table", self._on_load)

    # -- hooks for the subclasses -------------------------------------------------------------

    def declare_answers(self) -> bool:
        return self.answers_default

    def after_observation(self, obs) -> None:
        """Called after each new observation was taken (the T-learner names goals here)."""

    #: For a node that does not answer at once (a T-learner with act:=false, the skill
    #: controller): a method called with each new observation whose episode goes on, the
    #: moment it is learned from, before the loop keeps its books (``AgentLoop``'s
    #: ``on_learned``): where such a node does what the others wait for. None: nothing.
    on_learned = None
    #: With ``on_learned``: ``AgentLoop``'s ``learning_can_wait`` (None: learn first).
    learning_can_wait = None

    # -- the learner ----------------------------------------------------------------------------

    def declare_learner(self) -> type:
        """``batch`` is 1 here; any other value stops the node, naming ``batch_learner``."""
        name, algorithm = self.get_name(), self.learner_class.algorithm
        try:
            parameters.declare(self, "batch", 1, parameters.descriptor(
                "learners in this node: always 1 here (K learners: the batch_learner "
                "executable)", (1, 1), read_only=True, kind=int), "1")
        except parameters.StartupError:
            if algorithm not in ALGORITHMS:  # no batch form of this one: the ones there are
                algorithm = "|".join(ALGORITHMS)
            raise parameters.StartupError(
                name, f"parameter batch: {name} runs one learner; for K learners run "
                f"`ros2 run tlearn_agent batch_learner --ros-args -p algorithm:={algorithm} "
                "-p batch:=K` with batch_env") from None
        return self.learner_class.config_class

    @staticmethod
    def _start_state(msg: EnvSpec):
        # the env takes the next episode's first action as the answer to a terminal
        return msg.start_state if msg.accepts_first_action else None

    def _serve(self, msg: EnvSpec, prefix: bytes) -> None:
        """Serve the env ``msg`` announces, unless the node was refused (its load_path does
        not fit): then it serves nothing and ``node_main.run`` stops it."""
        if self.refusals:
            return
        try:
            super()._serve(msg, prefix)
        except parameters.StartupError as err:
            self.refusals.append(err)

    def env_restarted(self, msg: EnvSpec) -> None:
        self.loop.env_restarted()
        self.loop.start_state = self._start_state(msg)

    def start_learning(self, msg: EnvSpec) -> None:
        learner = self.learner_class(msg.n_states, msg.n_actions, self.config, self.rng)
        if self._load_pending:
            self._load_pending = False
            self._load_at_start(learner)  # a file that does not fit: StartupError, no learner
        self.learner = learner
        self.loop = AgentLoop(self.learner, answers=self.answers, defer=self.defer,
                              start_state=self._start_state(msg),
                              send=lambda reply: self.send(reply),  # as self.send is now
                              wants_summary=self._wants_summary,
                              on_learned=self.on_learned,
                              learning_can_wait=self.learning_can_wait)
        self.get_logger().info(f"env {self.spec_text}: {msg.n_states} states, "
                               f"{msg.n_actions} actions; "
                               f"{'answering' if self.answers else 'not answering'}")
        early, self._early = self._early, None
        if early is not None and self.from_served_env(early[1]):
            self._on_observation(*early)  # it came first (its topic matched first): taken now

    def use_reference(self, reference) -> None:
        self.loop.set_reference(reference)

    def table_bytes(self, n_states: int, n_actions: int, successors: int | None = None) -> int:
        if successors:
            return sizes.table_bytes(n_states, n_actions, self.learner_class.algorithm,
                                     successors=successors)
        return sizes.table_bytes(n_states, n_actions, self.learner_class.algorithm)

    def save_aside(self) -> str | None:
        """Save the tables to a new file in ``table_dir``: ``<checkpoint name or node
        name>.<env>.<time>.npz`` (a counter added if that exists)."""
        if self.learner is None:
            return None
        stem = Path(self.checkpoint_path).name if self.checkpoint_path else self.get_name()
        stem = stem.removesuffix(".npz")[:100]
        env = re.sub(r"[^A-Za-z0-9_=.-]+", "_", self.spec_text)[:60]
        base = f"{stem}.{env}.{time.strftime('%Y%m%dT%H%M%S')}"
        self.table_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
        path, count = self.table_dir / f"{base}.npz", 1
        while path.exists():
            path, count = self.table_dir / f"{base}-{count}.npz", count + 1
        storage.save_tables(path, self.learner, self.spec_text)
        return str(path)

    # -- topics ---------------------------------------------------------------------------------

    def _on_observation(self, msg: Observation, info: dict | None = None) -> None:
        """An observation, with its MessageInfo (None: taken as the served env's)."""
        if info is not None and not self.from_served_env(info):
            return
        if self.loop is None:
            if self.refusals:
                return  # stopping: its load_path did not fit the env
            # the env's topics can match in any order: the latest observation waits for
            # env_spec, an earlier one is ignored (the env re-sends the one it waits for)
            self.saw_observation()
            self.spec_reader.awaiting()  # a sign env_spec should have come
            if self._early is not None:
                self.ignored_no_spec += 1
            self._early = (msg, info)
            self.kinds.warn("no_spec", "observation before env_spec: the latest is kept until "
                                       "the env announces itself")
            return
        if msg._incarnation != self.incarnation and not self.from_served_run(msg._incarnation):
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
            counts = dict(self.loop.counts, no_spec=self.ignored_no_spec,
                          other_publisher=self.kinds.counts["other_publisher"]
                          + self.kinds.counts["other_incarnation"])
            self.stats_pub.publish(messages.summary_to_msg(summary, self.get_name(), counts, self,
                                                         self._stats_msg))
            if self.checkpoint_every and summary.episode % self.checkpoint_every == 0:
                self.checkpoint()

    def _wants_summary(self) -> bool:
        """Whether to sum up the episode that just ended: for a checkpoint, or for someone
        on ``episode_stats`` (asked once an episode: the count DDS keeps of the matched
        subscriptions). Nobody there: no convergence check, no report; summing up every
        episode regardless cost the lock-step loop 2-3.5 us a step on the beam (n = 4)."""
        return self.checkpoint_every > 0 or self.stats_pub.get_subscription_count() > 0

    def checkpoint(self) -> bool:
        """Save the tables to ``checkpoint_path`` (atomically); False if it failed (warned,
        rate-limited: a full disk fails every checkpoint)."""
        problem = self._save_checkpoint()
        if problem:
            self.kinds.warn("checkpoint_failed", problem)
        return problem is None

    def _save_checkpoint(self) -> str | None:
        """Save to ``checkpoint_path``; what went wrong, or None (saved, or nothing to
        save)."""
        if not self.checkpoint_path or self.learner is None:
            return None
        try:
            storage.save_tables(self.checkpoint_path, self.learner, self.spec_text)
        except (OSError, ValueError) as err:
            return f"cannot write the checkpoint {self.checkpoint_path!r}: {err}"
        return None

    def _load_path_refused(self, why: str) -> parameters.StartupError:
        return parameters.StartupError(
            self.get_name(), f"parameter load_path: {why}; not starting fresh over it (fix or "
            "move the file; a missing file means a fresh start)")

    def _check_load_path(self) -> None:
        """At construction, before any env: a ``load_path`` that exists but cannot be read
        or is not a table archive at all (a folder, garbage, a truncated or empty file) stops
        the node (``StartupError``). Whether it fits the env is known once the env announces
        itself (``_load_at_start``)."""
        path = Path(self.load_path)
        if not path.exists():
            return  # a fresh start, said when the env announces itself
        if path.is_dir():
            raise self._load_path_refused(f"{str(path)!r} is a folder, not a table file")
        if not path.is_file():
            raise self._load_path_refused(f"{str(path)!r} is not a regular file")
        try:
            with zipfile.ZipFile(path):
                pass
        except OSError as err:
            raise self._load_path_refused(
                f"{str(path)!r} cannot be read ({err.strerror or err})") from None
        except (zipfile.BadZipFile, EOFError, ValueError) as err:
            raise self._load_path_refused(
                f"{str(path)!r} is not a readable table file ({err})") from None

    def _load_at_start(self, learner) -> None:
        """Load ``load_path`` into ``learner`` (the first env's); a missing file is a fresh
        start (logged), one that cannot be read or does not fit this env stops the node
        (``StartupError``: the node was not started with the tables it was told to resume)."""
        try:
            storage.load_tables(self.load_path, learner, self.spec_text, self.load_choice)
        except FileNotFoundError:
            self.get_logger().info(f"no table at {self.load_path!r} yet: starting fresh")
        except (OSError, ValueError) as err:
            why = str(err)
            if not why.startswith(repr(str(self.load_path))):
                why = f"{self.load_path!r}: {why}"
            raise self._load_path_refused(why) from None
        else:
            self.get_logger().info(f"carrying on from {self.load_path!r}"
                                   + _loaded(learner.algorithm, self.load_choice))

    def last_work(self) -> None:
        if self.checkpoint_path and self.learner is not None:
            # the last word: logged whatever the rate limit of the warnings, and the exit
            # status says it
            problem = self._save_checkpoint()
            if problem:
                self.exit_status = 1
                self.get_logger().error(f"{problem}; the tables learned since the last "
                                        "checkpoint are lost (exit status 1)")
            else:
                self.get_logger().info(f"tables saved to {self.checkpoint_path!r}")
        if self.stats_pub is not None and rclpy.ok(context=self.context):
            qos.linger(self.stats_pub)

    def send(self, reply) -> None:
        """Publish ``reply`` on ``action`` (the loop calls this the moment it knows it)."""
        msg = self._action_msg  # its slots (see messages.slots): a Reply holds ints
        msg._episode, msg._step, msg._action = reply
        self.action_pub.publish(msg)

    # -- services ---------------------------------------------------------------------------------

    def _table_service(self, response, what: str, action) -> object:
        """Run ``action()`` (a save or a load) for a service; the answer says what happened."""
        if self.learner is None:
            response.success, response.message = False, "no table yet: no env_spec received"
        else:
            try:
                action()
            except (OSError, ValueError) as err:
                response.success, response.message = False, f"not {what}: {err}"
            else:
                response.success, response.message = True, what
        return response

    def _table_file(self, request: str, writing: bool):
        """The file a service request names: under ``table_dir`` (made if missing, for a
        save), or the checkpoint_path (and, to read, the load_path) given at start;
        ValueError naming what is wrong otherwise (see ``storage.table_path``)."""
        allowed = [self.checkpoint_path] + ([] if writing else [self.load_path])
        if writing and not self.table_dir.is_dir():
            self.table_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
        return storage.table_path(self.table_dir, request, writing, allowed)

    def _on_save(self, request: SaveTable.Request, response: SaveTable.Response):
        return self._table_service(
            response, f"saved to {request.path!r}",
            lambda: storage.save_tables(self._table_file(request.path, True), self.learner,
                                        self.spec_text))

    def _on_load(self, request: LoadTable.Request, response: LoadTable.Response):
        algorithm = self.learner_class.algorithm
        try:  # a bad choice is said before the file is looked at
            choice = storage.check_choice(algorithm, request.tables)
        except ValueError as err:
            response.success, response.message = False, f"not loaded: {err}"
            return response
        return self._table_service(
            response, f"loaded {request.path!r}{_loaded(algorithm, choice)}",
            lambda: storage.load_tables(self._table_file(request.path, False), self.learner,
                                        self.spec_text, choice))


def _loaded(algorithm: str, choice: str) -> str:
    """What a load of ``choice`` took, for its log line or answer (nothing for all)."""
    if choice == storage.ALL:
        return ""
    fresh = {"t": "its counts", "dyna": "its model", "td0": "its model"}.get(algorithm)
    return f" ({choice} only" + (f"; {fresh} fresh)" if fresh else ")")
