"""What the env nodes share (``env_node`` and ``batch_env``, both node ``env``): the model
and its parameters, ``env_spec`` and ``convergence_reference`` (both latched), ``env_stats``
every ``stats_period`` seconds, the re-send of the current observation when no answer comes
within ``resend_period`` seconds, and ``paused``.

The model is any reference ``tlearn_core.models.make_model`` takes (a built-in by name,
``gymnasium:<id>``, a ``.json`` or ``.npz`` file, ``package.module:function``) with
``model_kwargs`` (a JSON object); ``n`` is a shorthand for the built-ins' ``{"n": N}``. A model
that cannot be made, or is over ``max_model_bytes``, stops the start-up with one line (exit
status 2) before any topic exists.

``skill_shift`` (a seed; 0: none) permutes the model's actions (``models.skill_shift``: the
same transitions made by other actions, the report's "strong wind"). Given at start, the env
runs in the shifted world from the first episode. ``env_node`` takes a change while it runs
(``ros2 param set /env skill_shift 7``) from the next episode on (an episode running finishes
in the old world), logs it once, counts it in ``env_stats`` and republishes the latched
``convergence_reference`` for the new world; 0 restores the original. ``env_spec`` stays as at
start (the states, the actions and their numbers do not change). A value the model cannot
take is refused with one line naming ``skill_shift``, nothing changed."""

from __future__ import annotations

import json
import secrets
import time

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from tlearn_core import models, sizes
from tlearn_core.lockstep import IGNORED_KINDS
from tlearn_core.models.shifts import MAX_SEED, check_seed
from tlearn_msgs.msg import ConvergenceReference, EnvSpec, EnvStats
from tlearn_ros import fault_log, messages, parameters, qos, spinning

MAX_MODEL_BYTES = 2**31  # 2 GiB
MODEL_BYTES = (1, 2**62)
#: From this estimated size on, the env says that it is building the model (it takes seconds).
LARGE_MODEL_BYTES = 10**8
#: ``n``'s default: the size of a built-in when neither ``n`` nor ``model_kwargs`` say one.
N_DEFAULT = 50
N_RANGE = (1, 100_000)
#: ``max_episode_steps``: -1 the model's own limit (Gymnasium's spec; none for the built-ins),
#: 0 none, above 0 this many steps.
STEP_LIMIT = (-1, 2**32 - 1)
REFERENCE_GAMMA = (0.0, 1.0)
#: ``skill_shift``: a seed of ``models.skill_shift``, 0 none.
SKILL_SHIFT = (0, MAX_SEED)


def draw_incarnation() -> int:
    """A random non-zero uint32 naming this run of the env (fresh entropy, whatever the seed:
    a restarted env draws another)."""
    return 1 + secrets.randbelow(2**32 - 1)


def built_bytes(mdp) -> int:
    """Bytes a built model takes (its compiled table and its table ``P``, costed as
    ``sizes.mdp_bytes`` does, without the dense probabilities it no longer keeps)."""
    t = mdp.table
    pairs, width = t.n_out.size, t.out_prob.shape[-1]
    outcomes = int(t.n_out.sum())
    return (pairs * width * (8 + 8 + 8 + 1) + pairs * 8
            + mdp.n_states * mdp.n_actions * sizes.PAIR_BYTES + outcomes * sizes.OUTCOME_BYTES)


class EnvBase(Node):
    """Base of ``EnvNode`` and ``BatchEnvNode``. A subclass declares ``batch``
    (``declare_copies``), makes ``self.env`` from ``self.mdp`` (with ``self.incarnation`` and
    ``self.max_episode_steps``) and its topics, publishes the first observation, and says
    how to re-send the current one (``resend``, also what ``no_answer`` does unless
    overridden) and where copy 0 is (``progress``)."""

    #: Whether the env takes the next episode's first action as the answer to a terminal
    #: (only where the start state is certain).
    accepts_first_action = True
    #: Whether ``skill_shift`` may change while the env runs (else only at start: refused).
    shifts_mid_run = True

    def __init__(self, **kwargs):
        super().__init__("env", **kwargs)
        self.copies = self.declare_copies()
        built_ins = ", ".join(sorted(models.MODELS))
        model = parameters.declare(self, "model", "balance_beam", parameters.descriptor(
            f"the MDP: a built-in ({built_ins}), gymnasium:<id> (a toy_text env with a P "
            "table), a P table file (.json or .npz) or package.module:function",
            read_only=True), f"{built_ins}, gymnasium:<id>, FILE.json, FILE.npz or "
            "package.module:function")
        kwargs_text = parameters.declare(self, "model_kwargs", "{}", parameters.descriptor(
            "the model's arguments as a JSON object, e.g. '{\"n\": 50}' for a built-in or "
            "'{\"map_name\": \"8x8\", \"is_slippery\": false}' for gymnasium:FrozenLake-v1",
            read_only=True), "a JSON object")
        n = parameters.declare(self, "n", N_DEFAULT, parameters.descriptor(
            f"size of a built-in model ({built_ins}), the same as model_kwargs '{{\"n\": N}}'; "
            "other models take their arguments in model_kwargs", N_RANGE, read_only=True,
            kind=int), f"{N_RANGE[0]} .. {N_RANGE[1]}")
        seed = parameters.declare(self, "seed", -1, parameters.descriptor(
            "seed of the env's random generator; -1: fresh entropy", (-1, 2**62), kind=int,
            read_only=True), "-1 .. 2^62")
        step_limit = parameters.declare(self, "max_episode_steps", -1, parameters.descriptor(
            "steps after which an episode is cut (truncated, not terminal): -1 the model's own "
            "limit (Gymnasium's spec; none for the built-ins), 0 none", STEP_LIMIT,
            read_only=True, kind=int), "-1 .. 2^32-1")
        reference_gamma = parameters.declare(
            self, "reference_gamma", 0.85, parameters.descriptor(
                "discount of the optimal policy published on convergence_reference (learners "
                "judge convergence by it)", REFERENCE_GAMMA, read_only=True), "0.0 .. 1.0")
        skill_shift = parameters.declare(self, "skill_shift", 0, parameters.descriptor(
            "a seed of a permutation of the model's actions (the same transitions made by "
            "other actions); 0: none. " + (
                "Set while running, it applies from the next episode on; 0 restores the model"
                if self.shifts_mid_run else "Only at start here (batch_env: its copies start "
                "their episodes in different rounds; a shift mid-run: env_node)"),
            SKILL_SHIFT, kind=int, dynamic=True), f"{SKILL_SHIFT[0]} .. 2^31-1 (0: none)")
        self.resend_period = parameters.declare(self, "resend_period", 0.5, parameters.descriptor(
            "seconds without an answer before the current observation is sent again",
            (0.01, 60.0), read_only=True), "0.01 .. 60")
        self.executor_name = parameters.declare_executor(self)
        self.busy_wait = parameters.declare_busy_wait(self)
        self.paused = parameters.declare(self, "paused", False, parameters.descriptor(
            "hold the loop: while true no observation is published or re-sent (an answer "
            "to the one out is still applied); set false, the current one goes out at once"),
            "true or false")
        stats_period = parameters.declare(self, "stats_period", 1.0, parameters.descriptor(
            "seconds between env_stats reports", (0.01, 3600.0), read_only=True),
            "0.01 .. 3600")
        max_model_bytes = parameters.declare(
            self, "max_model_bytes", MAX_MODEL_BYTES, parameters.descriptor(
                "bytes the model may take (for a built-in an estimate from its table sizes, "
                "made before building it; for the others measured from the model built); a "
                "larger model is refused at start; default 2^31 (2 GiB)",
                MODEL_BYTES, read_only=True, kind=int), "1 .. 2^62")
        self.add_on_set_parameters_callback(self._validate)
        self.add_post_set_parameters_callback(self._after_set)
        parameters.check_overrides(self)  # all declared: a misspelled one stops us here
        self.model = model
        self.model_kwargs = self._parse_kwargs(model, kwargs_text, n)
        self.n = self.model_kwargs.get("n", 0) if model in models.MODELS else 0
        self._check_size(max_model_bytes)
        #: the model as made (skill_shift 0); ``self.mdp`` is the world at start
        self.base_mdp = self._make(np.random.default_rng(None if seed < 0 else seed))
        self.mdp = self.base_mdp
        self._check_built_size(max_model_bytes)
        self.reference_gamma = reference_gamma
        #: the skill_shift of the world the current episode runs in; how many were applied
        self.skill_shift, self.skill_shifts = 0, 0
        #: the episode the last skill_shift applied from (0: none since the start)
        self.shifted_from = 0
        #: (seed, model, reference) of a skill_shift the parameter callback checked
        self._checked_shift: tuple | None = None
        try:
            skill_shift = check_seed(skill_shift)
        except models.ModelError as err:
            raise parameters.StartupError(self.get_name(), f"parameter {err}") from None
        if skill_shift:
            try:
                self.mdp = models.skill_shift(self.base_mdp, skill_shift)
            except models.ModelError as err:
                raise parameters.StartupError(self.get_name(),
                                              f"parameter {err}") from None
            self.skill_shift = skill_shift
        if step_limit < 0:
            step_limit = self.mdp.max_episode_steps or 0
        #: the step limit of an episode (0: none)
        self.max_episode_steps = int(step_limit)
        try:
            self.reference = models.reference(self.mdp, reference_gamma)
        except (ValueError, ArithmeticError) as err:
            raise parameters.StartupError(self.get_name(), f"parameter reference_gamma: "
                                          f"cannot solve {self.model_text} for gamma "
                                          f"{reference_gamma:g}: {err}") from None
        self.incarnation = draw_incarnation()
        self.accepts_first_action = self.accepts_first_action and bool(self.mdp.start_certain)
        self.kinds = fault_log.FaultLog(self)
        self.spec = messages.spec_to_msg(self.mdp, self.model_text, self.incarnation,
                                         self.max_episode_steps)
        self.spec.accepts_first_action = self.accepts_first_action
        self.spec_pub = self.create_publisher(EnvSpec, "env_spec", qos.LATCHED_QOS)
        self.spec_pub.publish(self.spec)
        self.reference_pub = self.create_publisher(ConvergenceReference,
                                                   "convergence_reference", qos.LATCHED_QOS)
        self.publish_reference()
        self.stats_pub = self.create_publisher(EnvStats, "env_stats", qos.STEP_QOS)
        self.last_sent = time.monotonic()
        # the timers that rest while the env is paused: nothing to report or re-send then;
        # on steady time, so that they run with use_sim_time and no /clock too
        self.pause_timers = [
            spinning.steady_timer(self, stats_period, self._publish_stats),
            spinning.steady_timer(self, self.resend_period / 2, self._on_timer)]
        self._rest_timers()
        spinning.steady_timer(self, 1.0, self._watch_clock)

    @property
    def model_text(self) -> str:
        """The model as env_spec names it: the reference, with the arguments that are not
        the built-ins' ``n`` (``n`` is a field of its own) as compact JSON."""
        rest = {k: v for k, v in self.model_kwargs.items()
                if not (k == "n" and self.model in models.MODELS)}
        return self.model + (f" {json.dumps(rest, sort_keys=True, separators=(',', ':'))}"
                             if rest else "")

    def describe_model(self) -> str:
        """The model for a log line: its name and size, states and actions."""
        size = f" n={self.n}" if self.n else ""
        return (f"{self.model_text}{size}: {self.mdp.n_states} states, {self.mdp.n_actions} "
                "actions")

    def publish_reference(self) -> None:
        """Latch the convergence reference of the world the env runs in now."""
        self.reference_pub.publish(messages.convergence_reference(
            self.reference, self.incarnation, self, self.skill_shift, self.shifted_from))

    # -- for the subclasses -------------------------------------------------------------------

    def declare_copies(self) -> int:
        """Declare the read-only ``batch`` parameter; returns the number of env copies."""
        raise NotImplementedError

    def resend(self) -> None:
        """Publish the current observation again (no answer came, or the pause ended)."""
        raise NotImplementedError

    def no_answer(self) -> None:
        """No answer came within ``resend_period``: re-send (a subclass may do more)."""
        self.resend()

    def progress(self) -> tuple[int, int]:
        """(episode, step) of copy 0, for ``env_stats``."""
        raise NotImplementedError

    def shift_next_episode(self, seed: int, mdp, reference) -> None:
        """Run the next episode in ``mdp`` (the model shifted by ``seed``; the model itself
        for 0), judged by ``reference`` (only where ``shifts_mid_run``)."""
        raise NotImplementedError

    def shift_applied(self, seed: int, mdp, reference, episode: int) -> None:
        """The subclass started ``episode`` in the world of ``seed``: count it, log it once
        and republish the convergence reference for it."""
        self.mdp, self.reference, self.skill_shift = mdp, reference, seed
        self.skill_shifts += 1
        self.shifted_from = episode
        where = (f"actions permuted by seed {seed}" if seed else "the model's own actions")
        a_star = "" if mdp.a_star is None else f", a* is action {mdp.a_star}"
        self.get_logger().info(f"skill_shift {seed} applied from episode {episode}: {where}"
                               f"{a_star}; convergence_reference republished")
        self.publish_reference()

    # -- shared -------------------------------------------------------------------------------

    def _parse_kwargs(self, model: str, text: str, n: int) -> dict:
        """``model_kwargs`` as a dict, with ``n`` merged in for a built-in; one line naming
        the problem if it is not a JSON object, or ``n`` is given where it means nothing."""
        try:
            kwargs = models.parse_model_kwargs(text)
        except models.ModelError as err:
            raise parameters.StartupError(self.get_name(), f"parameter {err}") from None
        if model in models.MODELS:
            if "n" in kwargs and n != N_DEFAULT and kwargs["n"] != n:
                raise parameters.StartupError(
                    self.get_name(), f"parameter n: {n} and model_kwargs' n {kwargs['n']!r} "
                    "disagree; allowed: one of them, or both the same")
            kwargs.setdefault("n", n)
        elif n != N_DEFAULT:
            raise parameters.StartupError(
                self.get_name(), f"parameter n: only for the built-in models "
                f"({', '.join(sorted(models.MODELS))}); {model} takes its arguments in "
                "model_kwargs")
        return kwargs

    def _make(self, rng):
        """The model; one line naming what is wrong if it cannot be made."""
        try:
            return models.make_model(self.model, self.model_kwargs, rng=rng)
        except models.ModelError as err:
            raise parameters.StartupError(self.get_name(), f"parameter model: {err}") from None

    def _check_size(self, limit: int) -> None:
        """Refuse a built-in whose estimated size is over ``limit`` bytes (naming the
        estimate, the limit and the largest ``n`` that fits) before building it; say so
        before building a large one. Other models are measured once built."""
        n = self.model_kwargs.get("n")
        if self.model not in sizes.SHAPES or isinstance(n, bool) or not isinstance(n, int) \
                or n < 1:
            return  # not known before it is built (or a bad n: make_model says so)
        need = sizes.model_bytes(self.model, n)
        if need > limit:
            fits = sizes.largest_n(self.model, limit, n)
            raise parameters.StartupError(
                self.get_name(), f"parameter n: {self.model} n={n} needs about "
                f"{sizes.describe(need)}, over max_model_bytes {sizes.describe(limit)}; "
                + (f"allowed: n up to {fits} for {self.model}, or a larger max_model_bytes"
                   if fits else "allowed: a larger max_model_bytes"))
        if need >= LARGE_MODEL_BYTES:
            self.get_logger().info(f"building {self.model} n={n}: about "
                                   f"{sizes.describe(need)}, this takes a while")

    def _check_built_size(self, limit: int) -> None:
        """Refuse a model (not a built-in: those were checked before) that takes more than
        ``limit`` bytes, measured from its tables."""
        if self.model in sizes.SHAPES:
            return
        need = built_bytes(self.mdp)
        if need > limit:
            raise parameters.StartupError(
                self.get_name(), f"parameter max_model_bytes: {self.model_text} "
                f"({self.mdp.n_states} states, {self.mdp.n_actions} actions) takes about "
                f"{sizes.describe(need)}, over max_model_bytes {sizes.describe(limit)}; "
                "allowed: a larger max_model_bytes or a smaller model")

    def _watch_clock(self) -> None:
        """With use_sim_time on, say (rate-limited) while no /clock has come: the stamps
        stay at zero until one does; the loop itself runs on steady time and carries on."""
        clock = self.get_clock()
        if clock.ros_time_is_active and clock.now().nanoseconds == 0:
            self.kinds.warn("no_clock", "use_sim_time is true and nothing has come on "
                                        "/clock yet: message stamps stay at 0 until a clock "
                                        "is published; the loop carries on in wall time")

    def _publish_stats(self) -> None:
        counts = dict(self.env.counts, incompatible_qos=self.kinds.counts["incompatible_qos"])
        self.stats_pub.publish(messages.env_stats_to_msg(
            self.copies, *self.progress(), counts, (*IGNORED_KINDS, "incompatible_qos"),
            self, self.skill_shift, self.skill_shifts))

    def _shifted(self, seed: int):
        """(model, reference) of the world of ``seed``, or ``ModelError`` / ``ValueError``
        with one line if the model cannot take it."""
        mdp = models.skill_shift(self.base_mdp, seed)
        if mdp is self.base_mdp and self.skill_shift == 0:
            return mdp, self.reference
        try:
            return mdp, models.reference(mdp, self.reference_gamma)
        except (ValueError, ArithmeticError) as err:
            raise ValueError(f"skill_shift {seed}: cannot solve the shifted {self.model_text} "
                             f"for gamma {self.reference_gamma:g}: {err}") from None

    def _validate(self, params) -> SetParametersResult:
        """Refuse a ``skill_shift`` the model cannot take (one line naming it; nothing
        changes); keep the world it makes for ``_after_set``."""
        for p in params:
            if p.name != "skill_shift":
                continue
            if not self.shifts_mid_run:
                return SetParametersResult(successful=False, reason=(
                    f"skill_shift: {self.get_name()} (batch_env) takes it only at start "
                    "(-p skill_shift:=SEED): its copies start their episodes in different "
                    "rounds; for a shift mid-run use env_node"))
            try:
                seed = check_seed(p.value)
                self._checked_shift = (seed, *self._shifted(seed))
            except (models.ModelError, ValueError) as err:
                return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    def _rest_timers(self) -> None:
        """While paused, the stats and re-send timers rest (a paused env wakes for nothing)."""
        if self.paused:
            for timer in self.pause_timers:
                timer.cancel()

    def _after_set(self, params) -> None:
        for p in params:
            if p.name == "skill_shift" and self._checked_shift is not None \
                    and self._checked_shift[0] == p.value:
                checked, self._checked_shift = self._checked_shift, None
                self.shift_next_episode(*checked)
            if p.name == "paused" and p.value != self.paused:
                self.paused = p.value
                self.get_logger().info("paused" if p.value else "carrying on")
                if p.value:  # the figures as the loop stops; none while it is held
                    self._publish_stats()
                    self._rest_timers()
                else:
                    for timer in self.pause_timers:
                        timer.reset()
                    self.resend()  # what the pause held back goes out now

    def _on_timer(self) -> None:
        if self.paused or time.monotonic() - self.last_sent < self.resend_period:
            return
        self.env.counts["resent"] += 1
        self.no_answer()
