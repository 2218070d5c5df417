"""Bad input: wrong parameters (at run time over the parameter services, and at start-up with
``-p``), bad messages on the lock-step topics, bad files for load_table / save_table. Each is
refused or ignored, says what was wrong, and changes nothing; the loop carries on.

Nodes run in this process (one rclpy context per test) where the test needs to see inside
them; the start-up cases run the installed executables.
"""

from __future__ import annotations

import errno
import io
import json
import math
import os
import pathlib
import signal
import time
import zipfile

import numpy as np
import pytest
from numpy.lib import format as npy_format
from ros_helpers import ParamClient, collect, parameter_overrides, took_current
from tlearn_core.learners import compact
from tlearn_agent.q_learner_node import QLearnerNode
from tlearn_agent.t_learner_node import TLearnerNode
from tlearn_core.models import make
from tlearn_env.env_node import EnvNode
from tlearn_msgs.msg import Action, EnvSpec, EnvStats, EpisodeStats, Observation
from tlearn_msgs.srv import LoadTable, SaveTable
from tlearn_ros import messages, processes, qos

pytestmark = pytest.mark.timeout(60)

# -- helpers ------------------------------------------------------------------------------------

def announce(probe, model="balance_beam", n=4, namespace=""):
    """Publish an env_spec (latched) as an env would; returns the publisher (keep it)."""
    pub = probe.create_publisher(EnvSpec, f"{namespace}env_spec", qos.LATCHED_QOS)
    pub.publish(messages.spec_to_msg(make(model, n), model))
    return pub


def learner_with_spec(ros, probe, node_class=TLearnerNode, namespace="", model="balance_beam",
                      n=4, **params):
    """A learner node in this process that has read an env_spec (no env runs)."""
    kwargs = {"namespace": namespace} if namespace else {}
    node = ros.add(node_class(context=ros.context, **kwargs,
                              parameter_overrides=parameter_overrides(seed=1, **params)))
    node._spec_pub = announce(probe, model, n, f"{namespace}/" if namespace else "")
    ros.spin_until(lambda: node.learner is not None, 10.0, f"{node.get_name()} to read env_spec")
    return node


def same(a, b) -> bool:
    """Equal values, NaN equal to NaN."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def tables_equal(a, b) -> bool:
    """The same learned content (rows compared as wide as the widest used: ``compact``)."""
    a, b = compact(a), compact(b)
    return set(a) == set(b) and all(
        a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]) for k in a)


def copy_tables(learner) -> dict:
    return {k: v.copy() for k, v in learner.tables.items()}


# -- parameters at run time -----------------------------------------------------------------------

# (name, bad value, words the reason must hold besides the name)
LEARNER_BAD = [
    ("alpha", 2.0, ("0.0", "1.0")),
    ("alpha", -0.5, ("0.0", "1.0")),
    ("alpha", float("nan"), ("0.0", "1.0")),
    ("alpha", float("inf"), ("0.0", "1.0")),
    ("gamma", float("-inf"), ("0.0", "1.0")),
    ("kappa", 1.5, ("0.0", "1.0")),
    ("env_timeout", float("nan"), ("0.1", "3600")),
    ("env_timeout", 0.0, ("0.1", "3600")),
    ("alpha", "0.5", ()),         # a string for a number
    ("on_policy", 1, ()),         # an integer for a bool
    ("act", False, ("read",)),    # read-only: fixed when the node is made
    ("seed", 3, ("read",)),
    ("load_path", "/tmp/x.npz", ("read",)),
    ("checkpoint_every", 2, ("read",)),
    ("batch", 2, ("read",)),
]


@pytest.mark.parametrize("name,value,words", LEARNER_BAD,
                         ids=[f"{n}={v!r}" for n, v, _ in LEARNER_BAD])
def test_learner_refuses_a_bad_parameter_and_says_which(ros, name, value, words):
    probe = ros.node("probe")
    node = learner_with_spec(ros, probe)
    params = ParamClient(ros, probe, "t_learner")
    config, learner_config = node.config, node.learner.config
    before = params.values(name)

    (result,) = params.set(**{name: value})
    assert not result.successful, f"{name}:={value!r} was accepted"
    assert name in result.reason, f"the reason does not name {name!r}: {result.reason!r}"
    for word in words:
        assert word in result.reason.lower(), f"{word!r} missing from {result.reason!r}"
    after = params.values(name)
    assert same(after[name], before[name]), (before, after)
    assert node.config == config and node.learner.config == learner_config
    assert node.env_timeout == 5.0


def test_learner_integer_for_a_float_names_the_parameter_or_is_taken_as_a_float(ros):
    """``ros2 param set /t_learner alpha 1`` sends an INTEGER. Refusing it is fine if the
    reason names the parameter; taking it as 1.0 is fine too. Refusing it with a reason that
    does not say which parameter is not."""
    probe = ros.node("probe")
    node = learner_with_spec(ros, probe)
    params = ParamClient(ros, probe, "t_learner")
    (result,) = params.set(alpha=1)
    if result.successful:
        assert params.values("alpha") == {"alpha": 1.0}
        assert isinstance(node.config.alpha, float) and node.learner.config.alpha == 1.0
        return
    assert "alpha" in result.reason, \
        f"an integer for alpha is refused without naming the parameter: {result.reason!r}"
    assert params.values("alpha") == {"alpha": 0.5} and node.config.alpha == 0.5


ENV_READ_ONLY = [("n", 8), ("n", 0), ("model", "two_path"), ("seed", 5),
                 ("resend_period", 0.1), ("batch", 4), ("executor", "events")]


def test_env_refuses_changes_to_read_only_parameters(ros):
    env = ros.add(EnvNode(context=ros.context, parameter_overrides=parameter_overrides(
        n=4, seed=3, resend_period=30.0)))
    probe = ros.node("probe")
    params = ParamClient(ros, probe, "env")
    before = params.values(*{name for name, _ in ENV_READ_ONLY})
    mdp, current = env.env.mdp, env.env.current
    for name, value in ENV_READ_ONLY:
        (result,) = params.set(**{name: value})
        assert not result.successful, f"env accepted {name}:={value!r}"
        assert name in result.reason and "read" in result.reason.lower(), (name, result.reason)
    assert params.values(*before) == before
    assert env.env.mdp is mdp and env.env.current == current and mdp.n_actions == 9
    assert env.resend_period == 30.0


BATCHES = [
    ({"alpha": 0.2, "gamma": float("nan")}, "gamma"),
    ({"alpha": 0.2, "env_timeout": -1.0}, "env_timeout"),
    ({"alpha": 0.2, "epsilon": 3.0}, "epsilon"),
    ({"alpha": 0.2, "act": False}, "act"),
    ({"env_timeout": 0.5, "kappa": float("inf")}, "kappa"),
]


@pytest.mark.parametrize("batch,bad", BATCHES, ids=[b for _, b in BATCHES])
def test_a_batch_with_one_bad_value_applies_nothing(ros, batch, bad):
    probe = ros.node("probe")
    node = learner_with_spec(ros, probe)
    params = ParamClient(ros, probe, "t_learner")
    names = sorted(set(batch) | {"alpha", "env_timeout"})
    before = params.values(*names)
    config = node.config
    result = params.set_atomically(**batch)
    assert not result.successful, batch
    assert bad in result.reason, f"the reason does not name {bad!r}: {result.reason!r}"
    after = params.values(*names)
    assert all(same(after[k], before[k]) for k in names), (before, after)
    assert node.config == config and node.learner.config == config
    assert node.env_timeout == 5.0


# -- parameters at start-up ---------------------------------------------------------------------

START_UP = [
    ("tlearn_agent", "t_learner", "alpha", "2.0", "0.0 .. 1.0"),
    ("tlearn_agent", "t_learner", "alpha", "nan", "0.0 .. 1.0"),
    ("tlearn_agent", "t_learner", "alpha", "-.inf", "0.0 .. 1.0"),
    ("tlearn_agent", "t_learner", "env_timeout", "nan", "0.1 .. 3600"),
    ("tlearn_env", "env_node", "n", "0", "1 .. 100000"),
    ("tlearn_env", "env_node", "resend_period", "inf", "0.01 .. 60"),
    ("tlearn_env", "env_node", "busy_wait", "0.5", "0 .. 0.01"),
    ("tlearn_agent", "q_learner", "busy_wait", "-0.001", "0 .. 0.01"),
    ("tlearn_env", "batch_env", "batch", "0", "1 .. 10000"),
    ("tlearn_agent", "batch_learner", "batch", "20000", "1 .. 10000"),
    # an unknown algorithm: the line names the ones there are
    ("tlearn_agent", "batch_learner", "algorithm", "sarsa", "allowed: t, q, dyna, td0"),
    # batch:=K on a single node: the line names the executable that runs K
    ("tlearn_env", "env_node", "batch", "4", "run `ros2 run tlearn_env batch_env"),
    ("tlearn_agent", "t_learner", "batch", "50", "run `ros2 run tlearn_agent batch_learner"),
    ("tlearn_agent", "q_learner", "batch", "2", "run `ros2 run tlearn_agent batch_learner"),
    ("tlearn_agent", "skill_controller", "batch", "2",
     "run `ros2 run tlearn_agent batch_learner"),
]


@pytest.mark.timeout(30)
@pytest.mark.parametrize("package,executable,name,value,allowed", START_UP,
                         ids=[f"{e}-{n}={v}" for _, e, n, v, _ in START_UP])
def test_bad_start_up_parameter_exits_with_one_line(procs, package, executable, name, value,
                                                    allowed):
    started = time.monotonic()
    proc = procs.start(package, executable, params={name: value})
    rc = proc.wait(10.0)
    elapsed = time.monotonic() - started
    log = proc.log()
    lines = [line for line in log.splitlines() if line.strip()]
    assert rc != 0, f"{executable} -p {name}:={value} exited with 0:\n{log}"
    assert elapsed < 10.0
    assert "Traceback" not in log, log
    assert len(lines) == 1, f"expected one line, got {len(lines)}:\n{log}"
    assert "cannot start" in lines[0] and f"parameter {name}" in lines[0], lines[0]
    assert allowed in lines[0], f"the allowed range {allowed!r} is not named: {lines[0]}"


# -- load_path at start-up ------------------------------------------------------------------------

def _table_file(path, model="balance_beam", n=4, spec=None):
    """A good table file of a fresh T-learner for ``model`` ``n``, as a learner saves it
    (``spec``: the env it names, default that one)."""
    from tlearn_core import storage

    mdp = make(model, n)
    cls = TLearnerNode.learner_class
    learner = cls(mdp.n_states, mdp.n_actions, cls.config_class(), np.random.default_rng(1))
    storage.save_tables(path, learner, spec or messages.spec_key(model, n))
    return path


def _one_line_exit_2(proc, path, words, timeout=15.0, info=False):
    """Exit status 2, no traceback, one line naming ``path`` and saying ``words`` (``info``:
    besides the INFO lines a node logs while it runs, such as numba compiling on a cold
    cache)."""
    rc = proc.wait(timeout)
    log = proc.log()
    lines = [line for line in log.splitlines()
             if line.strip() and not (info and line.startswith("[INFO]"))]
    assert rc == 2, f"exit status {rc}, not 2:\n{log}"
    assert "Traceback" not in log, log
    assert len(lines) == 1, f"expected one line, got {len(lines)}:\n{log}"
    line = lines[0]
    assert "cannot start" in line and "load_path" in line and str(path) in line, line
    assert words in line, f"{words!r} is not said: {line}"


LOAD_PATH_BAD = ["garbage", "truncated", "empty", "a folder"]


@pytest.mark.timeout(40)
@pytest.mark.parametrize("case", LOAD_PATH_BAD)
def test_a_load_path_that_cannot_be_read_stops_the_learner_at_start(procs, tmp_path, case):
    """Issue 18: a ``load_path`` that exists but is not a table file stops the learner before
    it learns anything (a resume must not silently start fresh), exit status 2, one line
    naming the file and why, no traceback; the file is left as it was (no checkpoint over it,
    though checkpoint_path names the same file). No env is needed to find that out."""
    path = tmp_path / "t.npz"
    if case == "garbage":
        path.write_bytes(b"PK\x03\x04 this is not a zip file" + bytes(range(256)))
    elif case == "truncated":
        good = _table_file(tmp_path / "good.npz")
        path.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    elif case == "empty":
        path.write_bytes(b"")
    else:
        path.mkdir()
    before = path.read_bytes() if path.is_file() else None
    started = time.monotonic()
    proc = procs.start("tlearn_agent", "t_learner", params={
        "seed": 1, "load_path": str(path), "checkpoint_path": str(path)})
    _one_line_exit_2(proc, path, "a folder" if case == "a folder" else
                     "not a readable table file")
    assert time.monotonic() - started < 15.0
    if before is not None:
        assert path.read_bytes() == before, "the file given as load_path was changed"


@pytest.mark.timeout(40)
@pytest.mark.parametrize("case,words,executor", [
    ("other_env", "not 'balance_beam n=4'", "single"),
    ("other_size", "actions", "single"),
    ("other_env", "not 'balance_beam n=4'", "events")])
def test_a_load_path_for_another_env_stops_the_learner_when_the_env_announces_itself(
        ros, procs, tmp_path, case, words, executor):
    """A readable table file the env's announcement shows does not fit (another env, other
    sizes): the learner stops then, exit status 2, one line naming the file and why (with
    either executor: the EventsExecutor logs a traceback for an exception out of a callback),
    and writes no checkpoint over it."""
    path = (_table_file(tmp_path / "t.npz", spec="two_path n=4") if case == "other_env"
            else _table_file(tmp_path / "t.npz", "balance_beam", 2))
    before = path.read_bytes()
    proc = procs.start("tlearn_agent", "t_learner", params={
        "seed": 1, "load_path": str(path), "checkpoint_path": str(path), "executor": executor})
    probe = ros.node("probe")
    spec_pub = announce(probe)
    deadline = time.monotonic() + 20.0
    while proc.running() and time.monotonic() < deadline:
        ros.spin_once(0.1)
    _one_line_exit_2(proc, path, words, 5.0, info=True)
    assert path.read_bytes() == before, "a checkpoint was written over the load_path"
    del spec_pub


@pytest.mark.timeout(40)
def test_a_missing_load_path_is_a_fresh_start_said_once(ros, procs, tmp_path):
    """Only a missing ``load_path`` means a fresh start (the first run of a resume whose
    load_path is its checkpoint_path), logged once; the learner runs on."""
    path = tmp_path / "t.npz"
    proc = procs.start("tlearn_agent", "t_learner", params={"seed": 1, "load_path": str(path)})
    probe = ros.node("probe")
    spec_pub = announce(probe)
    ros.spin_until(lambda: "4 actions" in proc.log() or "9 actions" in proc.log(), 20.0,
                   "the learner to take the env_spec")
    assert proc.running(), proc.log()
    fresh = [line for line in proc.log().splitlines() if "starting fresh" in line]
    assert len(fresh) == 1 and str(path) in fresh[0], proc.log()
    del spec_pub


# -- bad messages on the lock-step topics -------------------------------------------------------

def _kind_lines(text: str, kind: str) -> int:
    return sum(1 for line in text.splitlines() if f"[{kind};" in line)


def test_bad_actions_and_observations_are_ignored_counted_logged_once(ros, capfd):
    """A probe floods a running env + t_learner pair with bad answers and bad observations
    while the learner's answer to a mid-episode observation is held back (so the env's current
    observation is known and fixed): each is ignored (the env stays where it is), counted by
    kind in env_stats and EpisodeStats, logged once; then the pair carries on and no step is
    lost or applied twice."""
    env = ros.add(EnvNode(context=ros.context, parameter_overrides=parameter_overrides(
        n=4, seed=3, resend_period=1.0)))
    learner = ros.add(TLearnerNode(context=ros.context,
                                   parameter_overrides=parameter_overrides(seed=3)))
    probe = ros.node("probe")
    act_pub = probe.create_publisher(Action, "action", qos.RECORD_QOS)
    obs_pub = probe.create_publisher(Observation, "observation", qos.RECORD_QOS)
    env_stats = collect(probe, EnvStats, "env_stats", qos.RECORD_QOS)
    episode_stats = collect(probe, EpisodeStats, "episode_stats", qos.RECORD_QOS)
    ros.wait_matched(act_pub)
    ros.wait_matched(obs_pub)

    # hold back the learner's answers once it answers a mid-episode observation of episode 3+
    held = []
    real_send = learner.send

    def gated(reply):
        if held or (reply.episode >= 3 and reply.step >= 1
                    and reply.action != Action.END_OF_EPISODE):
            held.append(reply)
            return
        real_send(reply)

    learner.send = gated
    ros.spin_until(lambda: held, 20.0, "the learner to answer a mid-episode observation")
    resent = env.env.counts["resent"]
    ros.spin_until(lambda: env.env.counts["resent"] > resent, 5.0,
                   "a re-send (nothing is in flight any more)")
    cur = env.env.current
    assert cur.key == (held[0].episode, held[0].step) and not cur.terminal
    assert env.env.owner == "t_learner"
    applied, kinds_before = env.env.counts["applied"], dict(env.kinds.counts)
    taken, c_sa = learner.loop.counts["taken"], learner.learner.c_sa.copy()
    ep, st = cur.episode, cur.step

    def inject(pub, msgs, counter, kind):
        start = counter()[kind]
        for i in range(0, len(msgs), 10):
            for msg in msgs[i:i + 10]:
                pub.publish(msg)
            want = start + len(msgs[:i + 10])
            ros.spin_until(lambda: counter()[kind] >= want, 5.0,
                           f"{want - start} {kind} messages counted")
            assert env.env.current == cur, f"a {kind} answer moved the env"
        return len(msgs)

    def action(episode, step, a, agent="t_learner"):
        return Action(episode=episode, step=step, action=a, agent=agent)

    env_counts = lambda: env.env.counts  # noqa: E731
    injected = {
        "other_agent": inject(act_pub, [action(ep, st, 0, "intruder")] * 5, env_counts,
                              "other_agent"),
        "out_of_range": inject(act_pub, [action(ep, st, 99)] * 200
                               + [action(ep, st, 9), action(ep, st, -7),
                                  action(ep, st, Action.END_OF_EPISODE)],
                               env_counts, "out_of_range"),
        "stale": inject(act_pub, [action(ep, st - 1, cur.action)] * 5  # the last applied one
                        + [action(ep - 1, 0, 0)], env_counts, "stale"),
        "future": inject(act_pub, [action(ep, st + 1, 0), action(ep + 1, 0, 0),
                                   action(ep + 5, 3, 1)], env_counts, "future"),
    }
    assert env.env.owner == "t_learner", "the owner was released during the test"

    loop_counts = lambda: learner.loop.counts  # noqa: E731
    good = dict(incarnation=cur.incarnation, episode=ep, step=st + 1, state=cur.state,
                previous_state=cur.state, action=0)
    bad_obs = ([Observation(**{**good, "state": 99})] * 100
               + [Observation(**{**good, "state": 0}),
                  Observation(**{**good, "reward": float("nan")}),
                  Observation(**{**good, "reward": float("inf")}),
                  Observation(**{**good, "previous_state": 17}),
                  Observation(**{**good, "action": 9})])
    n_invalid = inject(obs_pub, bad_obs, loop_counts, "invalid")
    assert learner.loop.counts["taken"] == taken and learner.loop.last_key == cur.key
    assert np.array_equal(learner.learner.c_sa, c_sa), "an invalid observation was learned"
    assert env.env.counts["applied"] == applied

    # let the learner answer again: the pair carries on
    learner.send = real_send
    real_send(held[-1])
    ros.spin_until(lambda: env.env.counts["applied"] > applied, 5.0, "the held answer applied")
    ros.spin_until(lambda: any(m.episode >= ep + 5 for m in episode_stats), 20.0,
                   f"episode {ep + 5} to end")
    after = env.env.counts["applied"]
    report = ros.spin_until(lambda: next((m for m in env_stats if m.applied_steps > after),
                                         None), 5.0, "an env_stats of the carrying-on env")

    ros.remove(env)  # freeze the env; the learner takes what the env sent last
    ros.spin_until(lambda: took_current(learner, env), 5.0,
                   "the learner to take the env's last observation")
    ignored = dict(zip(report.ignored_kinds, report.ignored_counts))
    for kind in ("other_agent", "out_of_range", "future"):
        assert ignored.get(kind, 0) - kinds_before.get(kind, 0) == injected[kind], \
            (kind, ignored, injected)
    assert ignored["stale"] >= injected["stale"], ignored
    assert env.env.counts["applied"] == learner.loop.total_steps == learner.learner.c_sa.sum()
    assert learner.loop.counts["invalid"] == n_invalid
    last = episode_stats[-1]
    assert last.ignored_observations >= n_invalid
    assert last.ignored_observations == (learner.loop.counts["invalid"]
                                         + learner.loop.counts["stale"]), last
    assert last.total_steps <= learner.loop.total_steps

    out = capfd.readouterr()
    text = out.out + out.err
    for kind in ("other_agent", "out_of_range", "stale", "future", "invalid"):
        lines = _kind_lines(text, kind)
        assert 1 <= lines <= 2, f"{kind} was logged {lines} times (want once, at most a " \
                                f"summary more):\n{text[-4000:]}"


def test_a_stray_observation_for_another_episode_does_not_stop_the_pair(ros):
    """One observation for a later episode from some other publisher (a stray test tool, a
    second env on the wrong namespace) must not stop the loop: the env re-sends its current
    observation, and the learner must go on answering it."""
    env = ros.add(EnvNode(context=ros.context, parameter_overrides=parameter_overrides(
        n=4, seed=1, resend_period=0.1)))
    learner = ros.add(TLearnerNode(context=ros.context,
                                   parameter_overrides=parameter_overrides(seed=1)))
    probe = ros.node("stray")
    pub = probe.create_publisher(Observation, "observation", qos.STEP_QOS)
    ros.wait_matched(pub)
    ros.spin_until(lambda: env.env.episode >= 5 and env.env.current.step >= 1
                   and not env.env.current.terminal, 20.0, "episode 5 under way")
    cur = env.env.current
    pub.publish(Observation(episode=cur.episode + 100, step=0, state=1, previous_state=-1,
                            action=-1))
    episode = env.env.episode
    moved_on = ros.spin_until(lambda: env.env.episode >= episode + 3, 5.0, fail=False)
    assert moved_on, \
        f"no episode ended in 5 s after a stray observation for episode {cur.episode + 100}: " \
        f"the env waits at {env.env.current.key} (re-sent {env.env.counts['resent']} times), " \
        f"the learner took {learner.loop.last_key} and ignores the env's as stale " \
        f"(counts {dict(learner.loop.counts)})"
    ros.remove(env)
    ros.spin_until(lambda: took_current(learner, env), 5.0,
                   "the learner to take the env's last observation")
    assert env.env.counts["applied"] == learner.loop.total_steps


# -- load_table / save_table ---------------------------------------------------------------------

class _Marker:
    """Unpickling this creates ``path``: proof that a load ran pickle."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (pathlib.Path.touch, (pathlib.Path(self.path),))


def _trained(ros, table_dir):
    """An env + t_learner pair in this process after 20 episodes, the env then frozen; its
    table files are in ``table_dir``."""
    env = ros.add(EnvNode(context=ros.context, parameter_overrides=parameter_overrides(
        n=4, seed=5, resend_period=0.5)))
    learner = ros.add(TLearnerNode(context=ros.context, parameter_overrides=parameter_overrides(
        seed=5, table_dir=str(table_dir))))
    ros.spin_until(lambda: env.env.episode > 20, 20.0, "20 episodes")
    ros.remove(env)
    ros.spin_until(lambda: took_current(learner, env), 5.0,
                   "the learner to take the env's last observation")
    assert learner.learner.c_sa.sum() > 20
    return learner


def _save(ros, client, path):
    return ros.call(client, SaveTable.Request(path=str(path)))


def _saving(ros, tmp_path):
    """A trained learner, a save_table client and an empty folder for its files."""
    folder = tmp_path / "tables"
    folder.mkdir()
    learner = _trained(ros, folder)
    save = ros.node("probe").create_client(SaveTable, "/t_learner/save_table")
    return learner, save, folder


def test_load_table_refuses_bad_files_and_keeps_the_table(ros, tmp_path):
    learner = _trained(ros, tmp_path)
    probe = ros.node("probe")
    save = probe.create_client(SaveTable, "/t_learner/save_table")
    load = probe.create_client(LoadTable, "/t_learner/load_table")
    good = tmp_path / "good.npz"
    assert _save(ros, save, good).success
    arrays = dict(np.load(good, allow_pickle=False))
    assert arrays["spec"].item() == "balance_beam n=4"

    # tables saved by learners of other envs and of another algorithm
    here = {"table_dir": str(tmp_path)}
    small = learner_with_spec(ros, probe, namespace="/small", n=2, **here)
    two_path = learner_with_spec(ros, probe, namespace="/tp", model="two_path", n=4, **here)
    q = learner_with_spec(ros, probe, QLearnerNode, namespace="/q", **here)
    assert small.spec_text == "balance_beam n=2" and two_path.spec_text == "two_path n=4"
    assert q.learner.algorithm == "q"
    for node, name in (("/small/t_learner", "n2.npz"), ("/tp/t_learner", "two_path.npz"),
                       ("/q/q_learner", "q.npz")):
        response = _save(ros, probe.create_client(SaveTable, f"{node}/save_table"),
                         tmp_path / name)
        assert response.success, response.message

    def variant(name, **changes):
        path = tmp_path / name
        np.savez(path, **{**arrays, **changes})
        return path

    t = arrays["t_values"]  # by successor slot: row s holds T(s, succ[s, k]) in column k
    nan_t, inf_t = t.copy(), t.copy()
    nan_t[1, 0], inf_t[3, 1] = np.nan, np.inf  # T(1, 2) and T(3, 16)
    bad_c_sa = arrays["c_sa"].copy()
    bad_c_sa[1, 0] += 1
    negative = arrays["c_sas"].copy()
    negative[1, 0, 0] -= 1 + negative[1, 0, 0]  # C(1, a0, 2)
    no_spec = tmp_path / "no_spec.npz"
    np.savez(no_spec, **{k: v for k, v in arrays.items() if k != "spec"})
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    empty = tmp_path / "empty.npz"
    empty.write_bytes(b"")
    (tmp_path / "logs.npz").mkdir()
    marker = tmp_path / "unpickled"
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, **{**arrays, "t_values": np.array([_Marker(marker)], dtype=object)},
             allow_pickle=True)

    cases = [
        (tmp_path / "missing.npz", "no table file"),
        (tmp_path, "table folder"),  # the folder itself
        (tmp_path / "logs.npz", "directory"),
        (truncated, "not a readable table file"),
        (empty, "not a readable table file"),
        (pickled, "pickle"),
        (variant("shape.npz", t_values=np.zeros((5, 5))), "shape"),
        (variant("dtype.npz", t_values=t.astype(np.float32)), "dtype"),
        (variant("int_dtype.npz", c_sa=arrays["c_sa"].astype(np.int32)), "dtype"),
        (variant("nan.npz", t_values=nan_t), "NaN"),
        (variant("inf.npz", t_values=inf_t), "infinite"),
        (variant("counts.npz", c_sa=bad_c_sa), "c_sa"),
        (variant("negative.npz", c_sas=negative), "negative"),
        (variant("extra.npz", q_values=np.zeros((17, 9))), "tables must be"),
        (variant("spec.npz", spec=np.array("two_path n=4")), "two_path n=4"),
        (no_spec, "lacks"),
        (variant("empty_spec.npz", spec=np.array("")), "names no env"),
        (pathlib.Path("/etc/passwd"), "outside the table folder"),
        (tmp_path / "n2.npz", "5 actions"),
        (tmp_path / "two_path.npz", "6 states"),
        (tmp_path / "q.npz", "'q'"),
    ]
    before = copy_tables(learner.learner)
    assert not tables_equal(before, copy_tables(small.learner))
    for path, words in cases:
        response = ros.call(load, LoadTable.Request(path=str(path)))
        assert not response.success, f"{path.name} was loaded: {response.message}"
        assert words.lower() in response.message.lower(), (path.name, response.message)
        assert tables_equal(copy_tables(learner.learner), before), f"{path.name} changed it"
        assert learner.learner.t_values is learner.learner.tables["t_values"]
    assert not marker.exists(), "loading a table ran pickle"

    response = ros.call(load, LoadTable.Request(path=str(good)))
    assert response.success, response.message
    assert tables_equal(copy_tables(learner.learner), before)


def test_load_table_refuses_a_file_whose_header_claims_a_huge_array(ros, tmp_path):
    """A table file whose .npy header claims 10**12 elements (a corrupt or hostile file): the
    load is refused with a message, the node keeps running and its table is untouched."""
    probe = ros.node("probe")
    node = learner_with_spec(ros, probe, table_dir=str(tmp_path))
    before = copy_tables(node.learner)
    header = io.BytesIO()
    npy_format.write_array_header_1_0(
        header, {"descr": "<f8", "fortran_order": False, "shape": (10**12,)})
    path = tmp_path / "huge.npz"
    meta = {"algorithm": "t", "n_states": 16, "n_actions": 9, "spec": "balance_beam n=4"}
    with zipfile.ZipFile(path, "w") as archive:
        for name, value in {**before, **meta}.items():
            member = io.BytesIO()
            np.save(member, np.asarray(value), allow_pickle=False)
            if name == "t_values":
                member = io.BytesIO(header.getvalue() + bytes(64))
            archive.writestr(f"{name}.npy", member.getvalue())
    load = probe.create_client(LoadTable, "/t_learner/load_table")
    response = ros.call(load, LoadTable.Request(path=str(path)))
    assert not response.success and response.message, response.message
    assert tables_equal(copy_tables(node.learner), before)


def test_save_table_refuses_places_it_cannot_write(ros, tmp_path, monkeypatch):
    learner, save, folder = _saving(ros, tmp_path)
    (folder / "a_folder.npz").mkdir()
    monkeypatch.chdir(folder)
    cases = [(folder / "no" / "such" / "t.npz", "does not exist"),
             ("/proc/tlearn-test-table.npz", "outside"),  # outside table_dir
             ("/proc/self/status/t.npz", "outside"),
             ("../t.npz", "outside"),
             (folder / "a_folder.npz", "directory"),
             ("", "empty"), (".", "itself"), ("t.txt", ".npz")]
    for path, words in cases:
        response = _save(ros, save, path)
        assert not response.success, f"saved to {str(path)!r}: {response.message}"
        assert repr(str(path)) in response.message, (str(path), response.message)
        reason = response.message.split(repr(str(path)), 1)[1]
        assert words in reason and len(reason.strip(": ")) > 5, (str(path), response.message)
    assert not pathlib.Path("/proc/tlearn-test-table.npz").exists()
    assert sorted(p.name for p in folder.iterdir()) == ["a_folder.npz"], \
        f"left behind: {sorted(p.name for p in folder.iterdir())}"
    assert learner.learner.c_sa.sum() > 0


def test_a_save_that_fails_midway_keeps_the_old_file(ros, tmp_path, monkeypatch):
    learner, save, folder = _saving(ros, tmp_path)
    path = folder / "t.npz"
    assert _save(ros, save, path).success
    old = path.read_bytes()
    old_stat = path.stat()
    real_savez = np.savez
    calls = []

    def savez_then_disk_full(file, *args, **kwargs):
        calls.append(file)
        file.write(b"PK\x03\x04" + b"half of a table" * 100)
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(np, "savez", savez_then_disk_full)
    response = _save(ros, save, path)
    monkeypatch.setattr(np, "savez", real_savez)
    assert calls, "the save did not go through numpy.savez"
    assert not response.success, response.message
    assert "No space left" in response.message and str(path) in response.message, \
        response.message
    assert path.read_bytes() == old, "the old file was changed by a failed save"
    assert path.stat().st_ino == old_stat.st_ino
    assert [p.name for p in folder.iterdir()] == ["t.npz"], \
        f"left behind: {sorted(p.name for p in folder.iterdir())}"
    np.load(path, allow_pickle=False).close()

    response = _save(ros, save, path)  # and a save after the failure works
    assert response.success, response.message
    assert [p.name for p in folder.iterdir()] == ["t.npz"]
    with np.load(path, allow_pickle=False) as data:
        assert np.array_equal(data["c_sa"], learner.learner.c_sa)


# -- issue 17: start-up (misspelled parameters, bad ROS arguments, signals, sizes, sim time) ---

def _one_line(proc, timeout: float = 15.0) -> tuple[int, str]:
    """Exit status and the one line a refused start-up printed (fails on more or fewer)."""
    rc = proc.wait(timeout)
    log = proc.log()
    lines = [line for line in log.splitlines() if line.strip()]
    assert "Traceback" not in log, log
    assert len(lines) == 1, f"expected one line, got {len(lines)}:\n{log}"
    return rc, lines[0]


MISSPELLED = [
    ("tlearn_env", "env_node", "resend_perod", "resend_period"),
    ("tlearn_env", "batch_env", "bach", "batch"),
    ("tlearn_agent", "t_learner", "chekpoint_path", "checkpoint_path"),
    ("tlearn_agent", "q_learner", "chekpoint_path", "checkpoint_path"),
    ("tlearn_agent", "skill_controller", "chekpoint_path", "checkpoint_path"),
    ("tlearn_agent", "batch_learner", "algoritm", "algorithm"),
]


@pytest.mark.timeout(60)
@pytest.mark.parametrize("package,executable,name,nearest", MISSPELLED,
                         ids=[f"{e}-{n}" for _, e, n, _ in MISSPELLED])
def test_a_misspelled_parameter_stops_the_node_naming_the_nearest(procs, package, executable,
                                                                  name, nearest):
    # case 8: `-p chekpoint_path:=...` ran with no checkpoints and no word about it
    rc, line = _one_line(procs.start(package, executable, params={name: "x"}))
    assert rc == 2, line
    assert "cannot start" in line and f"no such parameter: {name}" in line, line
    assert f"nearest: {nearest}" in line, line


@pytest.mark.timeout(60)
def test_rclpys_own_parameters_are_not_refused(procs):
    # use_sim_time is declared by rclpy, not by us; a QoS override is rclpy's business
    env = procs.start("tlearn_env", "env_node", params={
        "use_sim_time": True, "qos_overrides./env_spec.publisher.depth": 3,
        "start_type_description_service": True})
    deadline = time.monotonic() + 20.0
    while "waiting for answers" not in env.log() and time.monotonic() < deadline:
        assert env.running(), env.log()
        time.sleep(0.2)
    assert "waiting for answers" in env.log(), env.log()
    assert "no such parameter" not in env.log()


@pytest.mark.timeout(60)
@pytest.mark.parametrize("rule", ["model:=", "model"])
def test_an_unparsable_ros_argument_is_one_line(domain_id, tmp_path, rule):
    # case 9: `-p model:=` gave rcl's 19-line parse error and a traceback
    log_path = tmp_path / "env_node.log"
    popen = processes.spawn([str(processes.executable("tlearn_env", "env_node")),
                             "--ros-args", "-p", rule], None, log_path)
    try:
        popen.wait(15.0)
    finally:
        processes.stop(popen)
    log = log_path.read_text()
    lines = [line for line in log.splitlines() if line.strip()]
    assert popen.returncode == 2, log
    assert len(lines) == 1, f"expected one line, got {len(lines)}:\n{log}"
    assert f"'-p {rule}'" in lines[0] and "-p name:=value" in lines[0], lines[0]


@pytest.mark.timeout(60)
def test_a_model_over_max_model_bytes_is_refused_with_the_estimate(procs):
    # case 9: n:=100000 took 2.3 GB; now the cost is stated and a limit refuses it up front
    started = time.monotonic()
    rc, line = _one_line(procs.start("tlearn_env", "env_node",
                                     params={"n": 100000, "max_model_bytes": 10**9}))
    assert time.monotonic() - started < 10.0, "the model was built before it was refused"
    assert rc == 2, line
    assert "parameter n: balance_beam n=100000 needs about 2." in line, line
    assert "max_model_bytes 1.0 GB" in line and "allowed: n up to" in line, line


# -- issue 16: a model that cannot be made is refused at start ----------------------------------

def _bad_model_cases(tmp: pathlib.Path, write: bool = True
                     ) -> list[tuple[str, dict, tuple[str, ...]]]:
    """(id, env_node parameters, words the one line must hold); the files in ``tmp``."""
    not_json = tmp / "not_json.json"
    bad_sum = tmp / "bad_sum.json"
    if write:
        not_json.write_text("P = {1: {0: [[1.0, 1, 0.0, false]]}}\n")
        bad_sum.write_text('{"P": {"1": {"0": [[0.5, 2, 1.0, true]]}, "2": {}}, "start": 1}\n')
    return [
        ("unknown_gymnasium_id", {"model": "gymnasium:NoSuchEnv-v0"},
         ("NoSuchEnv-v0", "FrozenLake-v1")),
        ("cartpole", {"model": "gymnasium:CartPole-v1"}, ("CartPole-v1", "discrete")),
        ("missing_file", {"model": str(tmp / "missing.json")}, ("missing.json",)),
        ("not_json", {"model": str(not_json)}, ("not_json.json", "JSON")),
        ("probabilities_not_summing_to_1", {"model": str(bad_sum)},
         ("bad_sum", "P[1][0]", "sum")),
        ("unknown_model", {"model": "no_such_model"}, ("no_such_model", "balance_beam")),
        ("model_kwargs_not_json", {"model": "gymnasium:FrozenLake-v1",
                                   "model_kwargs": "map_name=8x8"}, ("model_kwargs", "JSON")),
        ("model_kwargs_unknown_argument", {"model": "gymnasium:FrozenLake-v1",
                                           "model_kwargs": '{"map_size": 8}'},
         ("map_size",)),
        ("model_kwargs_a_list", {"model": "balance_beam", "model_kwargs": "[4]"},
         ("model_kwargs",)),
        ("n_for_a_gymnasium_model", {"model": "gymnasium:FrozenLake-v1", "n": 8},
         ("parameter n", "balance_beam", "model_kwargs")),
        ("n_and_model_kwargs_disagree", {"n": 4, "model_kwargs": '{"n": 5}'},
         ("parameter n", "disagree")),
    ]


BAD_MODELS = [case[0] for case in _bad_model_cases(pathlib.Path("."), write=False)]


@pytest.mark.timeout(60)
@pytest.mark.parametrize("case", BAD_MODELS)
def test_a_model_that_cannot_be_made_stops_the_env_with_one_line(ros, procs, tmp_path, case):
    """Each refused before any topic exists: one line naming the problem, exit status 2,
    and no env_spec was ever published."""
    _, params, words = next(c for c in _bad_model_cases(tmp_path) if c[0] == case)
    probe = ros.node("watcher")
    specs = collect(probe, EnvSpec, "env_spec", qos.LATCHED_QOS)
    rc, line = _one_line(procs.start("tlearn_env", "env_node", params=params), 60.0)
    assert rc == 2, line
    assert line.startswith("[env] cannot start: parameter "), line
    for word in words:
        assert word in line, f"{word!r} missing from: {line}"
    ros.spin_until(lambda: False, 0.5, fail=False)
    assert not specs and probe.count_publishers("/env_spec") == 0, "half started"


@pytest.mark.timeout(60)
def test_model_kwargs_as_the_shell_leaves_a_json_object_is_taken(procs):
    """``-p model_kwargs:='{"n": 3}'`` reaches the node as ``model_kwargs:={"n": 3}``, which
    rcl alone would read as a YAML mapping and refuse: the env takes it as its text."""
    env = procs.start("tlearn_env", "env_node", params={"model_kwargs": '{"n": 3}'})
    deadline = time.monotonic() + 30.0
    while "waiting for answers" not in env.log() and time.monotonic() < deadline:
        assert env.running(), env.log()
        time.sleep(0.2)
    assert "balance_beam n=3: 16 states, 7 actions" in env.log(), env.log()


@pytest.mark.timeout(60)
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["TERM", "INT"])
def test_a_signal_during_a_long_start_up_stops_it_promptly(procs, tmp_path, signum):
    # case 9: SIGTERM 3 s into an n:=100000 start-up took 38.6 s to take effect. A model
    # that takes long to build (an entry point of the tests that says when it is building)
    marker = tmp_path / "building"
    env_vars = dict(os.environ)
    env_vars["PYTHONPATH"] = os.pathsep.join(
        p for p in (str(pathlib.Path(__file__).resolve().parents[1] / "support"),
                    env_vars.get("PYTHONPATH")) if p)
    env = procs.start("tlearn_env", "env_node", env=env_vars, params={
        "model": "slow_model:slow", "model_kwargs": json.dumps({"marker": str(marker)})})
    deadline = time.monotonic() + 30.0
    while not marker.exists() and time.monotonic() < deadline:
        assert env.running(), env.log()
        time.sleep(0.05)
    assert marker.exists() and env.running(), env.log()
    sent = time.monotonic()
    env.signal(signum)
    rc = env.wait(60.0)
    took = time.monotonic() - sent
    log = env.log()
    assert took < 3.0, f"exit {took:.1f} s after the signal:\n{log}"
    assert rc == 0, log
    assert "Traceback" not in log, log
    assert f"stopped while starting ({signal.Signals(signum).name})" in log, log


@pytest.mark.timeout(90)
def test_sim_time_without_a_clock_still_runs_the_loop_and_says_so(ros, procs):
    # case 3: with use_sim_time and no /clock the env's timers never fired: no re-send (the
    # first observation went out before the learner listened), no env_stats, and the
    # learner's silence warning never came either
    env = procs.start("tlearn_env", "env_node", params={"use_sim_time": True, "seed": 1})
    procs.start("tlearn_agent", "t_learner", params={"use_sim_time": True, "seed": 1})
    probe = ros.node("watcher")
    stats = collect(probe, EnvStats, "env_stats")
    ros.spin_until(lambda: len(stats) >= 3 and stats[-1].applied_steps >= 100, 40.0,
                   "env_stats with 100 applied steps")
    assert stats[-1].applied_steps > stats[0].applied_steps
    assert probe.count_publishers("/clock") == 0
    deadline = time.monotonic() + 10.0
    while "nothing has come on /clock" not in env.log() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert "use_sim_time is true and nothing has come on /clock yet" in env.log(), env.log()


@pytest.mark.timeout(90)
def test_sim_time_without_a_clock_the_learner_still_reports_a_silent_env(procs):
    # case 3: the silence watch runs on steady time, not on a ROS time that stands still
    learner = procs.start("tlearn_agent", "t_learner",
                          params={"use_sim_time": True, "env_timeout": 1.0})
    deadline = time.monotonic() + 30.0
    while "no observation for 1 s" not in learner.log() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert "no observation for 1 s" in learner.log(), learner.log()
