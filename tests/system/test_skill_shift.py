"""Skills that change (issue 19) over ROS: the env's ``skill_shift`` set through its
parameter service (what ``ros2 param set /env skill_shift 7`` sends) under a running
T-learner that had converged: env_stats count the shift, the latched convergence_reference
changes to the shifted world's, and the T-learner's reports go from "false" back to "true"
(it re-converges). Bad values of skill_shift and count_window are refused, naming them; and
load_table (and load_path at start) with a choice of tables: T only with fresh counts, also
from a table of the same model saved in a changed world."""

from __future__ import annotations

import time

import numpy as np
import pytest
from ros_helpers import ParamClient, collect, parameter_overrides, took_current
from tlearn_agent.t_learner_node import TLearnerNode
from tlearn_core import storage
from tlearn_core.learners import compact
from tlearn_env.env_node import EnvNode
from tlearn_msgs.msg import ConvergenceReference, EnvStats, EpisodeStats
from tlearn_msgs.srv import LoadTable, SaveTable
from tlearn_ros import parameters, qos

SEED = 7


def beam_row(msg, state=3):
    """The optimal actions of the reference ``msg`` at a beam state."""
    rows = np.asarray(msg.optimal_actions, dtype=bool).reshape(len(msg.check_states), -1)
    return rows[list(msg.check_states).index(state)].tolist()


@pytest.mark.timeout(120)
def test_a_skill_shift_under_a_converged_t_learner_and_it_re_converges(ros, procs,
                                                                       record_property):
    started = time.monotonic()
    procs.start("tlearn_env", "env_node", params={"n": 4, "seed": 1, "stats_period": 0.2})
    procs.start("tlearn_agent", "t_learner", params={"seed": 1})
    probe = ros.node("watcher")
    stats = collect(probe, EpisodeStats, "episode_stats")
    env_stats = collect(probe, EnvStats, "env_stats")
    references = collect(probe, ConvergenceReference, "convergence_reference",
                         qos.LATCHED_QOS)

    def alive():
        for proc in procs.started:
            assert proc.running(), f"{proc.label} died:\n{proc.log()}"
        return True

    ros.spin_until(lambda: alive() and any(m.policy_converged == EpisodeStats.CONVERGED
                                           for m in stats), 45.0, "the T-learner converged")
    converged = time.monotonic()
    # latched: a late subscriber gets it once discovery has matched it (not ordered with
    # the episode stats)
    ros.spin_until(lambda: references, 10.0, "the latched convergence_reference")
    assert references[-1].skill_shift == 0
    before = beam_row(references[-1])
    params = ParamClient(ros, probe, "/env")
    result = params.set(skill_shift=SEED)[0]
    assert result.successful, result.reason
    set_at = stats[-1].episode
    ros.spin_until(lambda: alive() and env_stats and env_stats[-1].skill_shifts == 1, 10.0,
                   "env_stats counting the shift")
    assert env_stats[-1].skill_shift == SEED
    ros.spin_until(lambda: references[-1].skill_shift == SEED, 10.0, "the shifted reference")
    after = beam_row(references[-1])
    assert after != before and sum(after) == 1 and sum(before) == 1, \
        "a* (the one optimal action on the beam) is another action after the shift"

    def reconverged():
        alive()
        later = [m.policy_converged for m in stats if m.episode > set_at]
        if EpisodeStats.NOT_CONVERGED not in later:
            return None
        return EpisodeStats.CONVERGED in later[later.index(EpisodeStats.NOT_CONVERGED):]

    ros.spin_until(reconverged, 60.0, "the T-learner judged not converged in the shifted "
                                      "world, then converged again")
    again = next(m for m in stats if m.episode > set_at and m.policy_converged == "true"
                 and any(n.policy_converged == "false" and set_at < n.episode < m.episode
                         for n in stats))
    shifted = next(m for m in stats if m.episode == set_at)
    record_property("seconds_to_converge", round(converged - started, 2))
    record_property("seconds_to_reconverge", round(time.monotonic() - converged, 2))
    print(f"\nconverged after {converged - started:.1f} s; skill_shift {SEED} set after episode "
          f"{set_at}; re-converged at episode {again.episode} "
          f"({again.total_steps - shifted.total_steps} steps after the shift) in "
          f"{time.monotonic() - converged:.1f} s")


def env_here(ros, **params):
    return ros.add(EnvNode(context=ros.context, parameter_overrides=parameter_overrides(
        **{"n": 4, "seed": 5, "stats_period": 0.1, **params})))


@pytest.mark.timeout(60)
def test_bad_skill_shift_and_count_window_values_are_refused_over_the_parameter_service(ros):
    env = env_here(ros, resend_period=60.0)
    learner = ros.add(TLearnerNode(context=ros.context,
                                   parameter_overrides=parameter_overrides(seed=5)))
    probe = ros.node("probe")
    env_params = ParamClient(ros, probe, "/env")
    for value in (-1, 2**31, 1.5, "seven", True):
        result = env_params.set(skill_shift=value)[0]
        assert not result.successful, value
        assert "skill_shift" in result.reason and "\n" not in result.reason, result.reason
    assert env_params.values("skill_shift") == {"skill_shift": 0}
    env.env.reset()
    assert env.skill_shifts == 0 and env.skill_shift == 0

    learner_params = ParamClient(ros, probe, "/t_learner")
    assert learner_params.values("count_window") == {"count_window": 0}
    for value in (-1, 1.5, "ten"):
        result = learner_params.set(count_window=value)[0]
        assert not result.successful and "count_window" in result.reason, (value, result)
    assert learner_params.set(count_window=20)[0].successful
    assert learner.config.count_window == 20


def trained_here(ros, table_dir, **learner_params):
    """An env + t_learner pair in this process after 20 episodes, the env then frozen."""
    env = env_here(ros, resend_period=0.5)
    learner = ros.add(TLearnerNode(context=ros.context, parameter_overrides=parameter_overrides(
        seed=5, table_dir=str(table_dir), **learner_params)))
    ros.spin_until(lambda: env.env.episode > 20, 20.0, "20 episodes")
    ros.remove(env)
    ros.spin_until(lambda: took_current(learner, env), 5.0,
                   "the learner to take the env's last observation")
    return learner


def save_for(learner, path, spec):
    """The learner's tables saved as if learned in the env ``spec``."""
    storage.save_tables(path, learner.learner, spec)
    return compact(learner.learner.tables)


@pytest.mark.timeout(60)
def test_load_table_with_a_choice_of_tables(ros, tmp_path):
    learner = trained_here(ros, tmp_path)
    probe = ros.node("probe")
    save = probe.create_client(SaveTable, "/t_learner/save_table")
    load = probe.create_client(LoadTable, "/t_learner/load_table")
    assert ros.call(save, SaveTable.Request(path="here.npz")).success
    saved = compact(learner.learner.tables)
    changed = tmp_path / "changed.npz"
    save_for(learner, changed, 'balance_beam {"unskilled_success":0.25} n=4')
    other = tmp_path / "other.npz"
    save_for(learner, other, "two_path n=4")

    def table_now():
        return {k: v.copy() for k, v in learner.learner.tables.items()}

    def refused(path, tables, *words):
        before = table_now()
        response = ros.call(load, LoadTable.Request(path=str(path), tables=tables))
        assert not response.success, response.message
        for word in words:
            assert word in response.message, response.message
        assert "\n" not in response.message
        after = table_now()
        assert all(np.array_equal(before[k], after[k]) for k in before), "the table changed"

    # everything: only for the env the file was saved for (as before)
    refused(changed, "", str(changed), "was saved for env", "tables='t_values'")
    refused(changed, "all", str(changed), "was saved for env")
    refused(other, "t_values", str(other), "same model and size")
    refused("here.npz", "q_values", "tables must be one of all, t_values")

    response = ros.call(load, LoadTable.Request(path=str(changed), tables="t_values"))
    assert response.success, response.message
    assert "t_values only; its counts fresh" in response.message, response.message
    tables = learner.learner.tables
    assert np.array_equal(tables["t_values"], saved["t_values"])
    assert np.array_equal(tables["succ"], saved["succ"])
    assert not tables["c_sas"].any() and not tables["c_sa"].any()

    response = ros.call(load, LoadTable.Request(path="here.npz"))
    assert response.success, response.message
    assert np.array_equal(learner.learner.c_sa, saved["c_sa"])


@pytest.mark.timeout(60)
def test_load_path_at_start_with_t_values_only(ros, tmp_path):
    source = trained_here(ros, tmp_path)
    path = tmp_path / "a.npz"
    saved = save_for(source, path, 'balance_beam {"unskilled_success":0.25} n=4')
    for node in list(ros.nodes):
        ros.remove(node)
    learner = ros.add(TLearnerNode(context=ros.context, parameter_overrides=parameter_overrides(
        seed=6, load_path=str(path), load_tables="t_values"), namespace="/b"))
    ros.add(EnvNode(context=ros.context, namespace="/b", parameter_overrides=parameter_overrides(
        n=4, seed=6, resend_period=60.0)))
    ros.spin_until(lambda: learner.learner is not None, 10.0, "the env announced")
    assert np.array_equal(learner.learner.t_values[:, :saved["t_values"].shape[1]],
                          saved["t_values"])
    assert learner.learner.c_sa.sum() <= 1  # fresh (the first step may be counted)

    with pytest.raises(parameters.StartupError, match="parameter load_tables must be one of "
                                                      "all, t_values"):
        TLearnerNode(context=ros.context, parameter_overrides=parameter_overrides(
            load_tables="q_values"))
