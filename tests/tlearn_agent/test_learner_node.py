"""The learner nodes in this process (one rclpy context per test): parameter changes through
the parameter services (what ``ros2 param set`` calls), and the node's own save_table /
load_table services (``~/save_table``: ``/t_learner/save_table``). batch_learner's
parameters follow its ``algorithm``."""

from __future__ import annotations

import contextlib
import os
import shutil
import stat
import subprocess
import sys
import time

import numpy as np
import pytest
from rclpy.time import Time
from ros_helpers import ParamClient, parameter_overrides
from tlearn_core.learners import compact
from tlearn_agent.batch_learner import BatchLearnerNode
from tlearn_agent.q_learner_node import QLearnerNode
from tlearn_agent.skill_controller_node import SkillControllerNode
from tlearn_agent.t_learner_node import TLearnerNode
from tlearn_core.models import make
from tlearn_env.env_node import EnvNode
from tlearn_msgs.msg import ConvergenceReference, EnvSpec, EpisodeStats, GoalState
from tlearn_msgs.srv import LoadTable, SaveTable
from tlearn_ros import messages, qos

pytestmark = pytest.mark.timeout(30)


def announce_env(ros, probe, n=4, namespace=""):
    """Publish a balance beam's env_spec (latched) as an env would."""
    pub = probe.create_publisher(EnvSpec, f"{namespace}env_spec", qos.LATCHED_QOS)
    pub.publish(messages.spec_to_msg(make("balance_beam", n), "balance_beam"))
    return pub


def learner_with_env(ros, node_class=TLearnerNode, **params):
    node = ros.add(node_class(context=ros.context,
                              parameter_overrides=parameter_overrides(seed=1, **params)))
    probe = ros.node("probe")
    announce_env(ros, probe)
    ros.spin_until(lambda: node.learner is not None, 10.0, "the learner to read env_spec")
    return node, probe


def test_parameter_change_takes_effect_on_the_next_step(ros):
    node, probe = learner_with_env(ros)
    params = ParamClient(ros, probe, "t_learner")
    (result,) = params.set(alpha=0.3)
    assert result.successful, result.reason
    assert node.config.alpha == 0.3 and node.learner.config.alpha == 0.3
    assert params.values("alpha") == {"alpha": 0.3}

    (result,) = params.set(alpha=2.0)
    assert not result.successful
    assert "alpha" in result.reason and "0.0" in result.reason and "1.0" in result.reason, \
        result.reason
    assert node.config.alpha == 0.3 and node.learner.config.alpha == 0.3
    assert params.values("alpha") == {"alpha": 0.3}


def test_a_batch_with_one_bad_value_changes_nothing(ros):
    node, probe = learner_with_env(ros)
    params = ParamClient(ros, probe, "t_learner")
    before = node.config
    for bad in ({"alpha": 0.2, "gamma": 5.0}, {"alpha": 0.2, "kappa": "high"},
                {"alpha": 0.2, "on_policy": 1}):
        result = params.set_atomically(**bad)
        assert not result.successful, bad
        assert result.reason, bad
        assert node.config == before and node.learner.config == before, bad
        assert params.values("alpha", "gamma", "kappa") == {
            "alpha": before.alpha, "gamma": before.gamma, "kappa": before.kappa}
    result = params.set_atomically(alpha=0.2, gamma=0.9, on_policy=True)
    assert result.successful, result.reason
    assert (node.config.alpha, node.config.gamma, node.config.on_policy) == (0.2, 0.9, True)
    assert node.learner.config == node.config


def test_read_only_parameters_are_refused(ros):
    node, probe = learner_with_env(ros)
    params = ParamClient(ros, probe, "t_learner")
    for name, value in (("seed", 5), ("act", False), ("executor", "events")):
        (result,) = params.set(**{name: value})
        assert not result.successful and "read" in result.reason.lower(), (name, result.reason)
    assert node.seed == 1 and node.answers is True and node.executor_name == "single"


def test_q_learner_parameter_change(ros):
    node, probe = learner_with_env(ros, QLearnerNode)
    params = ParamClient(ros, probe, "q_learner")
    (result,) = params.set(epsilon=0.0)
    assert result.successful, result.reason
    assert node.learner.config.epsilon == 0.0
    (result,) = params.set(epsilon=-0.5)
    assert not result.successful and "epsilon" in result.reason
    assert node.learner.config.epsilon == 0.0


@pytest.mark.parametrize("algorithm,present,absent", [("dyna", "planning_steps", "kappa"),
                                                       ("td0", "gamma", "q_init")])
def test_batch_learner_declares_the_parameters_of_its_algorithm(ros, algorithm, present,
                                                                 absent):
    """``algorithm`` (read only) picks the config the K learners share: its fields are the
    node's parameters, changed as on a single learner; the single learners' table
    parameters are not there."""
    node, probe = learner_with_env(ros, BatchLearnerNode, algorithm=algorithm, batch=3)
    params = ParamClient(ros, probe, "batch_learner")
    assert node.learner.algorithm == algorithm and node.learner.copies == 3
    assert node.learner.config == node.config
    assert not node.has_parameter("load_path") and not node.has_parameter("act")
    assert node.has_parameter(present) and not node.has_parameter(absent)
    (result,) = params.set(alpha=0.25)
    assert result.successful, result.reason
    assert node.learner.config.alpha == 0.25
    (result,) = params.set(algorithm="t")
    assert not result.successful and "read" in result.reason.lower(), result.reason
    assert node.algorithm == algorithm


def test_env_timeout_change_takes_effect(ros):
    """env_timeout is a writable parameter: setting it must change when the learner reports
    a silent env (here: no env at all, so within about 1 s of a 0.2 s timeout)."""
    node, probe = learner_with_env(ros)
    params = ParamClient(ros, probe, "t_learner")
    (result,) = params.set(env_timeout=0.2)
    assert result.successful, result.reason
    ros.spin_until(lambda: node.env_silent, 3.0,
                   f"the learner to report the env silent (it uses env_timeout "
                   f"{node.env_timeout} s; the parameter is 0.2 s)")


def test_skill_controller_goal_timeout_is_read_only(ros):
    # its timer is built with the node; a change at run time is refused, not ignored
    node, probe = learner_with_env(ros, SkillControllerNode)
    params = ParamClient(ros, probe, "skill_controller")
    before = node.goal_timeout
    (result,) = params.set(goal_timeout=1.5)
    assert not result.successful
    assert "read-only" in result.reason or "read only" in result.reason, result.reason
    assert node.goal_timeout == before


def test_t_learner_knows_when_goal_state_has_listeners(ros):
    # goal_state is built only for listeners; the count comes from matched events
    node, probe = learner_with_env(ros)
    assert node.goal_listeners == 0
    sub = probe.create_subscription(GoalState, "goal_state", lambda m: None, qos.STEP_QOS)
    ros.spin_until(lambda: node.goal_listeners == 1, 10.0, "the matched event of a listener")
    probe.destroy_subscription(sub)
    ros.spin_until(lambda: node.goal_listeners == 0, 10.0, "the matched event of its leaving")


def test_stamps_follow_simulated_time(ros):
    node, _ = learner_with_env(ros)
    msg = EpisodeStats()
    messages.stamp_now(msg, node)
    assert abs(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 - time.time()) < 5.0
    clock = node.get_clock()
    clock._set_ros_time_is_active(True)  # what use_sim_time:=true does, without a /clock
    clock.set_ros_time_override(Time(seconds=42, nanoseconds=7))
    messages.stamp_now(msg, node)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (42, 7)


# -- save_table / load_table ------------------------------------------------------------------

def tables_equal(a, b) -> bool:
    """The same learned content (rows compared as wide as the widest used: ``compact``)."""
    a, b = compact(a), compact(b)
    return set(a) == set(b) and all(np.array_equal(a[k], b[k]) for k in a)


def copy_tables(learner):
    return {k: v.copy() for k, v in learner.tables.items()}


def trained_learner(ros, table_dir, **params):
    env = ros.add(EnvNode(context=ros.context,
                          parameter_overrides=parameter_overrides(n=4, seed=5)))
    learner = ros.add(TLearnerNode(context=ros.context, parameter_overrides=parameter_overrides(
        seed=5, table_dir=str(table_dir), **params)))
    stats = []
    probe = ros.node("probe")
    probe.create_subscription(EpisodeStats, "episode_stats", stats.append, qos.STEP_QOS)
    ros.spin_until(lambda: len(stats) >= 20, 20.0, "20 episodes")
    ros.remove(env)  # no more steps: the tables stay as they are
    return learner, probe


def fresh_learner(ros, probe, namespace, table_dir, n=4):
    node = ros.add(TLearnerNode(context=ros.context, namespace=namespace,
                                parameter_overrides=parameter_overrides(
                                    seed=9, table_dir=str(table_dir))))
    announce_env(ros, probe, n=n, namespace=f"{namespace}/")
    ros.spin_until(lambda: node.learner is not None, 10.0, f"{namespace}/t_learner's spec")
    return node


def test_save_then_load_into_a_fresh_learner(ros, tmp_path):
    trained, probe = trained_learner(ros, tmp_path)
    assert trained.learner.c_sa.sum() > 0
    path = tmp_path / "t_table.npz"
    save = probe.create_client(SaveTable, "/t_learner/save_table")
    response = ros.call(save, SaveTable.Request(path=str(path)))
    assert response.success, response.message
    assert path.is_file() and str(path) in response.message

    fresh = fresh_learner(ros, probe, "/fresh", tmp_path)
    assert not tables_equal(fresh.learner.tables, trained.learner.tables)
    load = probe.create_client(LoadTable, "/fresh/t_learner/load_table")
    response = ros.call(load, LoadTable.Request(path=str(path)))
    assert response.success, response.message
    assert tables_equal(fresh.learner.tables, trained.learner.tables)
    for s in range(1, 14):
        assert fresh.learner.goal_state(s) == trained.learner.goal_state(s)


def test_load_refuses_missing_garbage_and_foreign_files(ros, tmp_path):
    trained, probe = trained_learner(ros, tmp_path)
    good = tmp_path / "good.npz"
    save = probe.create_client(SaveTable, "/t_learner/save_table")
    assert ros.call(save, SaveTable.Request(path=str(good))).success

    fresh = fresh_learner(ros, probe, "/fresh", tmp_path)
    load = probe.create_client(LoadTable, "/fresh/t_learner/load_table")
    before = copy_tables(fresh.learner)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"PK\x03\x04 this is not a zip file" + bytes(range(256)))
    for path, words in ((tmp_path / "missing.npz", "no table file"),
                        (garbage, "not a readable table file")):
        response = ros.call(load, LoadTable.Request(path=str(path)))
        assert not response.success, path
        assert words in response.message and str(path) in response.message, response.message
        assert tables_equal(fresh.learner.tables, before), f"{path} changed the table"

    other = fresh_learner(ros, probe, "/other", tmp_path, n=2)  # 5 actions: the file has 9
    load_other = probe.create_client(LoadTable, "/other/t_learner/load_table")
    before = copy_tables(other.learner)
    response = ros.call(load_other, LoadTable.Request(path=str(good)))
    assert not response.success and "actions" in response.message, response.message
    assert tables_equal(other.learner.tables, before)


def test_save_refused_into_a_missing_folder(ros, tmp_path):
    trained, probe = trained_learner(ros, tmp_path)
    save = probe.create_client(SaveTable, "/t_learner/save_table")
    path = tmp_path / "no" / "such" / "table.npz"
    response = ros.call(save, SaveTable.Request(path=str(path)))
    assert not response.success and "does not exist" in response.message, response.message
    assert not path.exists()


def test_save_and_load_table_stay_inside_table_dir(ros, tmp_path):
    """Issue 17 case 6: a peer names files relative to table_dir; anything that resolves
    outside it (``../``, an absolute path, symlinks out, a device), is not a regular file or
    lacks the suffix is refused with a message and left as it was. The checkpoint_path and
    load_path given at start are allowed wherever they are."""
    tables, checkpoint = tmp_path / "tables", tmp_path / "elsewhere" / "ckpt.npz"
    tables.mkdir()
    checkpoint.parent.mkdir()
    outside = tmp_path / "outside.npz"
    outside.write_bytes(b"precious")
    (tables / "link_out.npz").symlink_to(outside)
    (tables / "dir_out").symlink_to(tmp_path)
    os.mkfifo(tables / "fifo.npz")
    (tables / "a_folder.npz").mkdir()
    readonly = tables / "readonly.npz"
    readonly.write_bytes(b"keep")
    readonly.chmod(0o444)
    trained, probe = trained_learner(ros, tables, checkpoint_path=str(checkpoint))
    save = probe.create_client(SaveTable, "/t_learner/save_table")
    refused = [("../outside.npz", "outside the table folder"), (str(outside), "outside"),
               ("link_out.npz", "outside"), ("dir_out/outside.npz", "outside"),
               ("/dev/null", "outside"), ("fifo.npz", "not a regular file"),
               ("a_folder.npz", "directory"), ("readonly.npz", "read-only"),
               ("t.txt", ".npz"), ("", "empty"), (".", "itself")]
    for path, words in refused:
        response = ros.call(save, SaveTable.Request(path=path))
        assert not response.success and words in response.message, (path, response.message)
    assert outside.read_bytes() == b"precious" and readonly.read_bytes() == b"keep"
    assert stat.S_ISFIFO((tables / "fifo.npz").stat().st_mode)
    assert sorted(p.name for p in tables.iterdir()) == sorted(
        ["link_out.npz", "dir_out", "fifo.npz", "a_folder.npz", "readonly.npz"])

    (tables / "sub").mkdir()
    for path in ("t.npz", str(tables / "absolute.npz"), "sub/t.npz", str(checkpoint)):
        response = ros.call(save, SaveTable.Request(path=path))
        assert response.success, response.message
    assert all((tables / name).is_file() for name in ("t.npz", "absolute.npz", "sub/t.npz"))
    assert checkpoint.is_file()

    fresh = fresh_learner(ros, probe, "/fresh", tables)
    load = probe.create_client(LoadTable, "/fresh/t_learner/load_table")
    shutil.copyfile(tables / "t.npz", tmp_path / "copy.npz")
    for path in ("../copy.npz", str(tmp_path / "copy.npz"), str(checkpoint)):
        response = ros.call(load, LoadTable.Request(path=path))
        assert not response.success and "outside" in response.message, response.message
    response = ros.call(load, LoadTable.Request(path="t.npz"))
    assert response.success, response.message
    assert tables_equal(fresh.learner.tables, trained.learner.tables)
    # the learner whose checkpoint_path it is may read it back
    response = ros.call(probe.create_client(LoadTable, "/t_learner/load_table"),
                        LoadTable.Request(path=str(checkpoint)))
    assert response.success, response.message


def test_t_learner_and_skill_controller_in_one_namespace_each_serve_their_own_tables(
        ros, tmp_path):
    """Issue 18: the README's decomposition (``t_learner act:=false`` and ``skill_controller``)
    in one namespace. Each node serves its own ``~/save_table`` / ``~/load_table``, so no
    name is served twice and every save writes the table of the node asked: six saves, six
    files of the right kind (namespace-relative, both served ``/skills/save_table``: the
    saves went to either node)."""
    ns = "/skills"
    overrides = dict(seed=1, table_dir=str(tmp_path))
    t = ros.add(TLearnerNode(context=ros.context, namespace=ns,
                             parameter_overrides=parameter_overrides(act=False, **overrides)))
    skill = ros.add(SkillControllerNode(context=ros.context, namespace=ns,
                                        parameter_overrides=parameter_overrides(**overrides)))
    probe = ros.node("probe")
    announce_env(ros, probe, namespace=f"{ns}/")
    ros.spin_until(lambda: t.learner is not None and skill.learner is not None, 10.0,
                   "both nodes to read env_spec")
    names = {f"{ns}/{node}/{service}" for node in ("t_learner", "skill_controller")
             for service in ("save_table", "load_table")}

    def table_services():
        return {name for name, _ in probe.get_service_names_and_types()
                if name.endswith(("/save_table", "/load_table"))}

    ros.spin_until(lambda: table_services() >= names, 10.0, f"the services {sorted(names)}")
    assert table_services() == names, table_services()

    kinds = {"t_learner": "t", "skill_controller": "skill"}
    saves = {node: probe.create_client(SaveTable, f"{ns}/{node}/save_table") for node in kinds}
    loads = {node: probe.create_client(LoadTable, f"{ns}/{node}/load_table") for node in kinds}
    for round_ in range(3):
        for node, kind in kinds.items():
            path = tmp_path / f"{node}-{round_}.npz"
            response = ros.call(saves[node], SaveTable.Request(path=path.name))
            assert response.success, response.message
            with np.load(path, allow_pickle=False) as data:
                assert data["algorithm"].item() == kind, f"{node}'s save wrote {path.name}: " \
                    f"a {data['algorithm'].item()!r} table"
    for node, other in (("t_learner", "skill_controller"), ("skill_controller", "t_learner")):
        response = ros.call(loads[node], LoadTable.Request(path=f"{node}-0.npz"))
        assert response.success, response.message
        response = ros.call(loads[node], LoadTable.Request(path=f"{other}-0.npz"))
        assert not response.success and repr(kinds[other]) in response.message, \
            response.message


def test_table_dir_defaults_to_a_per_user_folder_made_on_the_first_save(ros, tmp_path,
                                                                        monkeypatch):
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    node, probe = learner_with_env(ros)
    folder = tmp_path / "data" / "tlearn" / "tables"
    assert node.get_parameter("table_dir").value == str(folder)
    assert not folder.exists()  # nothing made before it is needed
    response = ros.call(probe.create_client(SaveTable, "/t_learner/save_table"),
                        SaveTable.Request(path="t.npz"))
    assert response.success, response.message
    assert (folder / "t.npz").is_file() and stat.S_IMODE(folder.stat().st_mode) == 0o700


def test_a_table_dir_that_is_a_file_stops_the_learner(ros, tmp_path):
    from tlearn_ros.parameters import StartupError

    (tmp_path / "file").write_text("")
    with pytest.raises(StartupError, match="table_dir.*not a folder"):
        TLearnerNode(context=ros.context, parameter_overrides=parameter_overrides(
            table_dir=str(tmp_path / "file")))


def test_stale_temporaries_of_the_checkpoint_are_removed_at_start(ros, tmp_path, capfd):
    """Issue 17 case 9: a learner killed while writing its checkpoint leaves the temporary
    file; the next start removes those of its checkpoint (only those, only dead writers')
    and says so."""
    checkpoint = tmp_path / "t.npz"
    writer = ("import os, sys\nfrom tlearn_core import storage\n"
              "with storage.atomic_write(sys.argv[1]) as f:\n"
              "    f.write(b'half a table'); f.flush(); os._exit(9)\n")
    for _ in range(2):
        subprocess.run([sys.executable, "-c", writer, str(checkpoint)], timeout=30)
    stale = sorted(p.name for p in tmp_path.iterdir())
    assert len(stale) == 2 and all(name.endswith(".tmp") for name in stale), stale
    others = [".other.npz.abcdefgh.tmp", "t.npz.tmp", ".t.npz.backup"]
    for name in others:
        (tmp_path / name).write_bytes(b"not ours")
    node = ros.add(TLearnerNode(context=ros.context, parameter_overrides=parameter_overrides(
        checkpoint_path=str(checkpoint))))
    assert node.checkpoint_path == str(checkpoint)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(others)
    err = capfd.readouterr().err
    assert "removed 2 temporary file(s)" in err and all(name in err for name in stale), err


def test_the_latest_observation_before_env_spec_is_answered_once_it_comes(ros):
    """The env's topics may match in any order. An observation that comes before env_spec
    waits for it (the latest one only; an earlier one is ignored and counted), so the loop
    starts at once rather than at the env's next re-send."""
    from tlearn_core.lockstep import Obs
    from tlearn_msgs.msg import Action

    node = ros.add(TLearnerNode(context=ros.context,
                                parameter_overrides=parameter_overrides(seed=1)))
    probe = ros.node("probe")
    actions = []
    ros.wait_matched(probe.create_subscription(Action, "action", actions.append,
                                               qos.RECORD_QOS))
    for step, state in ((0, 1), (1, 2)):  # the second one replaces the first
        previous = (1, 0) if step else (-1, -1)
        node._on_observation(messages.obs_to_msg(Obs(1, step, state, 0.0, False, *previous),
                                               probe))
    assert node.learner is None and not actions
    announce_env(ros, probe)
    ros.spin_until(lambda: actions, 10.0, "the answer to the observation held")
    assert [(a.episode, a.step) for a in actions] == [(1, 1)]
    assert node.ignored_no_spec == 1 and node.loop.counts["taken"] == 1


def learner_missing(ros, monkeypatch, reader: str):
    """A T-learner whose first reader of a latched topic (``spec_reader`` or
    ``reference_reader``) drops what it gets, retrying after 0.3 s; returns it, that first
    subscription and the list of what it dropped."""
    monkeypatch.setattr(qos, "LATCHED_RETRY", 0.3)
    node = ros.add(TLearnerNode(context=ros.context,
                                parameter_overrides=parameter_overrides(seed=1)))
    first = getattr(node, reader).sub
    missed = []
    first.callback = lambda *args: missed.append(args)  # the sample reaches no callback
    return node, first, missed


def test_a_missed_env_spec_is_subscribed_to_again_while_observations_come(ros, monkeypatch):
    """Fast DDS can leave a late-joining reader without the latched env_spec
    (eProsima/Fast-DDS#3822): the learner then sees the env's re-sent observations and
    never its env_spec. Here the first reader drops what it gets; after LATCHED_RETRY seconds
    of observations the learner subscribes again, the new reader gets the latched env_spec,
    and the observation held is answered."""
    from tlearn_core.lockstep import Obs
    from tlearn_msgs.msg import Action

    node, first, missed = learner_missing(ros, monkeypatch, "spec_reader")
    probe = ros.node("probe")
    actions = []
    ros.wait_matched(probe.create_subscription(Action, "action", actions.append,
                                               qos.RECORD_QOS))
    announce_env(ros, probe)
    ros.spin_until(lambda: missed, 10.0, "the first reader to get env_spec")
    obs = messages.obs_to_msg(Obs(1, 0, 1), probe)

    def resent() -> bool:  # the env re-sends while nobody answers
        node._on_observation(obs)
        return bool(actions)

    ros.spin_until(resent, 10.0, "the answer once env_spec was taken by a new reader")
    assert node.spec_reader.sub is not first and node.kinds.counts["spec_missed"] == 1
    assert node.learner is not None
    assert [(a.episode, a.step) for a in actions] == [(1, 0)]


def test_a_missed_env_spec_is_subscribed_to_again_while_its_publisher_is_there(ros,
                                                                              monkeypatch):
    """A paused env sends no observations: a matched env_spec publisher with nothing taken
    from it for LATCHED_RETRY seconds makes the learner subscribe again too, and it learns the
    env without an observation having come."""
    node, first, missed = learner_missing(ros, monkeypatch, "spec_reader")
    announce_env(ros, ros.node("probe"))
    ros.spin_until(lambda: node.learner is not None, 10.0, "env_spec taken by a new reader")
    assert missed and node.spec_reader.sub is not first
    assert node.kinds.counts["spec_missed"] == 1


def test_a_missed_convergence_reference_is_subscribed_to_again(ros, monkeypatch):
    """The env latches its convergence_reference too: a learner serving it whose first
    reader missed it subscribes again while the reference's publisher is there, and then
    judges convergence by it (not "unknown")."""
    node, first, missed = learner_missing(ros, monkeypatch, "reference_reader")
    probe = ros.node("probe")
    probe.create_publisher(EnvSpec, "env_spec", qos.LATCHED_QOS).publish(spec_of(3))
    probe.create_publisher(ConvergenceReference, "convergence_reference",
                           qos.LATCHED_QOS).publish(reference_msg(probe, 3))
    ros.spin_until(lambda: node.reference is not None, 10.0,
                   "the reference taken by a new reader")
    assert missed and node.reference_reader.sub is not first
    assert node.kinds.counts["reference_missed"] == 1


def test_a_restarted_envs_missed_env_spec_is_subscribed_to_again(ros, monkeypatch):
    """The env restarts in a new process (another DDS participant, a new incarnation) and
    the learner's reader misses its latched env_spec: its observations would be another
    publisher's, ignored for good. A matched env_spec publisher whose env_spec never came
    makes the learner subscribe again; it then serves the new run, and asks no more."""
    monkeypatch.setattr(qos, "LATCHED_RETRY", 0.3)
    node, probe, first_run = serving_a_known_publisher(ros)
    first = node.spec_reader.sub
    missed = []
    first.callback = lambda *args: missed.append(args)  # the sample reaches no callback
    probe.destroy_publisher(first_run)  # the first run is gone
    with another_participant("env") as restarted:
        restarted.create_publisher(EnvSpec, "env_spec", qos.LATCHED_QOS).publish(spec_of(6))
        ros.spin_until(lambda: missed, 10.0, "the first reader to get the new run's env_spec")
        ros.spin_until(lambda: node.incarnation == 6, 10.0,
                       "the new run's env_spec, taken by a new reader")
        assert node.spec_reader.sub is not first
        assert node.kinds.counts["spec_missed"] == 1
        ros.spin_for(2.5)  # two env watches more: every env_spec has come
        assert node.kinds.counts["spec_missed"] == 1 and node.incarnation == 6


def serving_a_known_publisher(ros, **params):
    """A T-learner serving run 5 of the beam, announced by a probe of this process; skips
    the test where rclpy names no publisher. Returns the learner, the probe and its env_spec
    publisher."""
    node = ros.add(TLearnerNode(context=ros.context,
                                parameter_overrides=parameter_overrides(seed=1, **params)))
    probe = ros.node("probe")
    pub = probe.create_publisher(EnvSpec, "env_spec", qos.LATCHED_QOS)
    pub.publish(spec_of(5))
    ros.spin_until(lambda: node.incarnation == 5, 10.0, "the served env's env_spec")
    if node.env_prefix is None:
        pytest.skip("this rclpy names no publisher in a message's MessageInfo")
    return node, probe, pub


@contextlib.contextmanager
def another_participant(name: str):
    """A node of another rclpy context: another DDS participant, as another process's node
    is (its publishers' GIDs have another prefix)."""
    import rclpy
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = Node(name, context=context)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


@pytest.mark.parametrize("how", ["served_env_gone", "served_env_silent", "accept_new_env",
                                 "other_env_gone"])
def test_another_env_of_the_same_model_waits_until_the_served_one_is_gone(ros, how):
    """A second env of the served model, in another process, announces itself while the
    served env is there: refused (other_env), the served env kept. Once the served env is
    gone (its env_spec publisher left the graph) or silent for env_timeout, or at once with
    accept_new_env, it is served as the env's restart, the tables kept; if it goes first,
    it is forgotten."""
    from rclpy.parameter import Parameter

    node, probe, served = serving_a_known_publisher(ros, env_timeout=60.0)
    served_prefix, tables = node.env_prefix, node.learner
    with another_participant("other_env") as other:
        other_spec = other.create_publisher(EnvSpec, "env_spec", qos.LATCHED_QOS)
        other_spec.publish(spec_of(6))
        ros.spin_until(lambda: node.kinds.counts["other_env"] == 1, 10.0,
                       "the other env to be refused")
        ros.spin_for(1.5)  # an env watch at least
        assert (node.incarnation, node.env_prefix) == (5, served_prefix)
        if how == "other_env_gone":
            other.destroy_publisher(other_spec)
            ros.spin_until(lambda: node._pending_restart is None, 5.0,
                           "the other env to be forgotten")
            assert (node.incarnation, node.env_prefix) == (5, served_prefix)
            return
        if how == "served_env_gone":
            probe.destroy_publisher(served)
        elif how == "served_env_silent":
            node.set_parameters([Parameter("env_timeout", value=0.5)])
        else:
            node.set_parameters([Parameter("accept_new_env", value=True)])
        ros.spin_until(lambda: node.incarnation == 6, 5.0, "the other env served")
        assert node.env_prefix not in (None, served_prefix)
        assert node.learner is tables, "the tables were not kept"


@pytest.mark.parametrize("other_model", [False, True])
def test_an_env_refused_stays_refused_when_the_served_env_restarts(ros, other_model):
    """Another env, of the served model (pending as the served env's restart) or of another
    (to be switched to when told), refused while the served env is there; the served env
    then restarts (a new incarnation, its own participant). The other is still what the
    learner turns to: served as the restart once the served env is gone, or switched to
    with accept_new_env."""
    from rclpy.parameter import Parameter

    node, probe, served = serving_a_known_publisher(ros, env_timeout=60.0)
    served_prefix, tables = node.env_prefix, node.learner
    with another_participant("other_env") as other:
        other_spec = other.create_publisher(EnvSpec, "env_spec", qos.LATCHED_QOS)
        other_spec.publish(spec_of(6, n=9 if other_model else 4))
        ros.spin_until(lambda: node.kinds.counts["other_env"] == 1, 10.0,
                       "the other env to be refused")
        served.publish(spec_of(7))
        ros.spin_until(lambda: node.incarnation == 7, 10.0, "the served env's restart")
        assert node.env_prefix == served_prefix and node.learner is tables
        ros.spin_for(1.5)  # an env watch at least
        if other_model:
            node.set_parameters([Parameter("accept_new_env", value=True)])
            assert node.spec_text == "balance_beam n=9", "the refused env was forgotten"
        else:
            probe.destroy_publisher(served)
            ros.spin_until(lambda: node.incarnation == 6, 5.0,
                           "the other env served as the restart")
            assert node.learner is tables, "the tables were not kept"
        assert node.env_prefix not in (None, served_prefix)


def latched_publishers(probe):
    """The env's two latched publishers, env_spec's and convergence_reference's, on
    ``probe``."""
    return (probe.create_publisher(EnvSpec, "env_spec", qos.LATCHED_QOS),
            probe.create_publisher(ConvergenceReference, "convergence_reference",
                                   qos.LATCHED_QOS))


def serving_run(ros, monkeypatch, incarnation: int):
    """A T-learner serving run ``incarnation`` of the beam, judged by that run's reference
    (retries after 0.3 s); returns it, the probe and the probe's two latched publishers."""
    monkeypatch.setattr(qos, "LATCHED_RETRY", 0.3)
    node = ros.add(TLearnerNode(context=ros.context,
                                parameter_overrides=parameter_overrides(seed=1)))
    probe = ros.node("probe")
    spec_pub, ref_pub = latched_publishers(probe)
    spec_pub.publish(spec_of(incarnation))
    ref_pub.publish(reference_msg(probe, incarnation))
    ros.spin_until(lambda: node.reference is not None, 10.0, "the served run's reference")
    return node, probe, spec_pub, ref_pub


def test_a_restarted_envs_missed_reference_is_subscribed_to_again(ros, monkeypatch):
    """The reader took the reference of the env's first run; the env restarts (a new
    incarnation) and the reader misses the new run's reference: the learner subscribes
    again while the reference's publisher is there, and judges by the new run's (the
    earlier run's reference taken does not count for it)."""
    node, probe, spec_pub, ref_pub = serving_run(ros, monkeypatch, 5)
    first = node.reference_reader.sub
    missed = []
    first.callback = lambda *args: missed.append(args)  # the sample reaches no callback
    ref_pub.publish(reference_msg(probe, 6))
    ros.spin_until(lambda: missed, 10.0, "the first reader to get the new run's reference")
    spec_pub.publish(spec_of(6))
    ros.spin_until(lambda: node.incarnation == 6, 10.0, "the restarted env's env_spec")
    ros.spin_until(lambda: node.reference is not None, 10.0,
                   "the new run's reference, taken by a new reader")
    assert node.reference_reader.sub is not first
    assert node.kinds.counts["reference_missed"] == 1


def test_a_stray_runs_reference_replaces_nothing_and_asks_nothing_again(ros, monkeypatch):
    """A reference of another run (a stray env's) after the served run's: the served run's
    is kept, so the served env announcing itself again still finds it, and the reader, which
    has what it waits for, is not made again."""
    node, probe, spec_pub, ref_pub = serving_run(ros, monkeypatch, 5)
    first = node.reference_reader.sub
    stray = ros.node("stray").create_publisher(ConvergenceReference, "convergence_reference",
                                               qos.LATCHED_QOS)
    stray.publish(reference_msg(probe, 9))
    ros.spin_until(lambda: 9 in node._references, 10.0, "the stray's reference")
    assert node.reference is not None
    spec_pub.publish(spec_of(5))  # the served run, announced again
    ros.spin_for(2.5)  # two env watches (1 s apart), a retry due after 0.3 s
    assert node.incarnation == 5 and node.reference is not None
    assert node.reference_reader.sub is first
    assert node.kinds.counts["reference_missed"] == 0


def test_an_env_spec_taken_but_refused_is_not_subscribed_to_again(ros, monkeypatch):
    """A refused env_spec (here one with no actions) was delivered: its reader works, so
    observations that go on coming do not make the learner subscribe again."""
    from tlearn_core.lockstep import Obs

    monkeypatch.setattr(qos, "LATCHED_RETRY", 0.0)
    node = ros.add(TLearnerNode(context=ros.context,
                                parameter_overrides=parameter_overrides(seed=1)))
    probe = ros.node("probe")
    bad = messages.spec_to_msg(make("balance_beam", 4), "balance_beam")
    bad.n_actions = 0
    probe.create_publisher(EnvSpec, "env_spec", qos.LATCHED_QOS).publish(bad)
    ros.spin_until(lambda: node.kinds.counts["bad_spec"], 10.0, "the env_spec refused")
    first = node.spec_reader.sub
    for _ in range(3):
        node._on_observation(messages.obs_to_msg(Obs(1, 0, 1), probe))
    assert node.spec_reader.sub is first and node.kinds.counts["spec_missed"] == 0
    assert node.learner is None


# -- check_publisher: by the publisher's GID where this rclpy's MessageInfo names it ----------

def message_info(gid: bytes | None) -> dict:
    """A MessageInfo as rclpy's take gives it: Kilted's (9.1) names the publisher, Jazzy's
    (7.1) has no ``publisher_gid`` (``gid`` None)."""
    info = {"source_timestamp": 1, "received_timestamp": 2, "publication_sequence_number": 1,
            "reception_sequence_number": None}
    if gid is not None:
        info["publisher_gid"] = {"implementation_identifier": "rmw_fastrtps_cpp", "data": gid}
    return info


ENV_GID = bytes(range(16))
OTHER_GID = bytes(range(100, 112)) + bytes(range(12, 16))  # another participant


def test_publisher_prefix_is_the_participant_part_of_the_gid_or_none():
    from tlearn_agent.learner_base import GID_PREFIX, publisher_prefix

    assert publisher_prefix(message_info(ENV_GID)) == ENV_GID[:GID_PREFIX]
    assert publisher_prefix(message_info(None)) is None  # Jazzy's rclpy: no publisher_gid
    assert publisher_prefix(None) is None  # a callback of the message alone


@pytest.mark.parametrize("names_publisher", [True, False], ids=["kilted", "jazzy"])
def test_observations_of_another_publisher_are_ignored_where_rclpy_names_it(
        ros, capfd, names_publisher):
    """The served env is the participant of its env_spec's publisher: another's step
    messages are ignored (``other_publisher``). An rclpy whose MessageInfo names no
    publisher (Jazzy's) gives the learner nothing to tell them by: it takes any and says so
    once, at the spec. Either MessageInfo, on whichever rclpy runs this."""
    node = ros.add(TLearnerNode(context=ros.context,
                                parameter_overrides=parameter_overrides(seed=1)))
    assert node.checks_publisher
    node._on_spec(spec_of(incarnation=5), message_info(ENV_GID if names_publisher else None))
    assert node.learner is not None and node.incarnation == 5
    assert node.from_served_env(message_info(ENV_GID if names_publisher else None))
    assert node.from_served_env(message_info(OTHER_GID)) is not names_publisher
    assert node.kinds.counts["other_publisher"] == (1 if names_publisher else 0)
    err = capfd.readouterr().err
    assert ("names no publisher" in err) is not names_publisher, err


# -- convergence_reference (issue 16): judged by what the env publishes -----------------------

def reference_msg(probe, incarnation: int, gamma: float = 0.85, n: int = 4):
    """The balance beam's reference as an env publishes it."""
    from tlearn_core.models import reference

    return messages.convergence_reference(reference(make("balance_beam", n), gamma),
                                          incarnation, probe)


def spec_of(incarnation: int, n: int = 4) -> EnvSpec:
    return messages.spec_to_msg(make("balance_beam", n), "balance_beam", incarnation)


@pytest.mark.parametrize("node_class", [TLearnerNode, BatchLearnerNode])
def test_a_reference_counts_only_for_the_incarnation_served(ros, node_class):
    """A reference of another run of the env is ignored (convergence stays unknown); the
    served run's own is taken whenever it comes, before or after env_spec."""
    node = ros.add(node_class(context=ros.context,
                              parameter_overrides=parameter_overrides(seed=1)))
    probe = ros.node("probe")
    spec_pub, ref_pub = latched_publishers(probe)
    ref_pub.publish(reference_msg(probe, incarnation=7))  # before the spec, another run's
    spec_pub.publish(spec_of(incarnation=5))
    ros.spin_until(lambda: node.learner is not None and 7 in node._references,
                   10.0, "the spec and the reference")
    assert node.incarnation == 5 and node.reference is None
    if node_class is BatchLearnerNode:
        assert node.learner.check_states.size == 0
    else:
        assert node.loop.converged() is None  # "unknown"

    ref_pub.publish(reference_msg(probe, incarnation=5))
    ros.spin_until(lambda: node.reference is not None, 10.0, "the served run's reference")
    expected = reference_msg(probe, incarnation=5)
    assert list(node.reference.check_states) == list(expected.check_states)
    if node_class is BatchLearnerNode:
        assert list(node.learner.check_states) == list(expected.check_states)
        assert (node.learner.shift_s, node.learner.shift_to, node.learner.shift_alt) == (1, 3, 2)
        assert node.learner.to_actions.tolist() == [
            i for i, sure in enumerate(expected.shift_to_actions) if sure]
    else:
        verdict = node.loop.converged()  # judged now: a fresh table is not optimal
        assert verdict is not None and not verdict

    spec_pub.publish(spec_of(incarnation=9))  # the env restarted: its old reference is void
    ros.spin_until(lambda: node.incarnation == 9, 10.0, "the restarted env's spec")
    assert node.reference is None


def test_a_reference_for_another_gamma_is_used_with_a_warning_once(ros, capfd):
    node, probe = learner_with_env(ros)
    ref_pub = probe.create_publisher(ConvergenceReference, "convergence_reference",
                                     qos.LATCHED_QOS)
    ref_pub.publish(reference_msg(probe, incarnation=0, gamma=0.9))
    ros.spin_until(lambda: node.reference is not None, 10.0, "the reference")
    assert node.reference.gamma == 0.9 and node.loop.converged() is not None
    ref_pub.publish(reference_msg(probe, incarnation=0, gamma=0.9))  # again: no new warning
    ros.spin_until(lambda: False, 0.5, fail=False)
    err = capfd.readouterr().err
    assert err.count("convergence judged for gamma 0.9") == 1, err


def test_a_reference_that_does_not_fit_the_env_is_refused(ros, capfd):
    node, probe = learner_with_env(ros)  # balance beam n = 4: 9 actions
    ref_pub = probe.create_publisher(ConvergenceReference, "convergence_reference",
                                     qos.LATCHED_QOS)
    ref_pub.publish(reference_msg(probe, incarnation=0, n=2))  # 5 actions
    ros.spin_until(lambda: node.kinds.counts["bad_reference"] >= 1, 10.0,
                   "the reference refused")
    assert node.reference is None and node.loop.converged() is None
    assert "refused the convergence_reference" in capfd.readouterr().err
