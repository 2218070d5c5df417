"""The bench's measurements in one process: our own code per step (the nodes' callbacks,
no transport), the compiled trial loop, and the 101-action reproduction."""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import rclpy
from rclpy.signals import SignalHandlerOptions
from rclpy.parameter import Parameter
from tlearn_agent.q_learner_node import QLearnerNode
from tlearn_agent.skill_controller_node import SkillControllerNode
from tlearn_agent.t_learner_node import TLearnerNode
from tlearn_core import run_trial
from tlearn_core.experiment import reproduce
from tlearn_core.models import balance_beam, make_model, reference, solve
from tlearn_env.env_node import EnvNode


def callback_costs(n: int, steps: int = 20_000) -> dict[str, float]:
    """Microseconds a step of our own code: the env node's answer callback and each
    learner node's observation callback, in one process with no transport between them
    (each message handed to the other's callback; publishing to topics nobody subscribes
    to). Medians of 5 blocks of ``steps // 5`` steps."""
    out = {}
    for name, learner_class in (("t_learner", TLearnerNode), ("q_learner", QLearnerNode)):
        context = rclpy.Context()
        rclpy.init(context=context, args=["--ros-args", "-p", f"n:={n}", "-p", "seed:=1",
                                          "--log-level", "warn"],
                   signal_handler_options=SignalHandlerOptions.NO)
        env, learner = EnvNode(context=context), learner_class(context=context)
        try:
            learner._on_spec(env.spec, None)  # None: no MessageInfo, taken as the env served
            last = {}
            for key, pub in (("obs", env.obs_pub), ("action", learner.action_pub)):
                def keep(msg, key=key, publish=pub.publish):
                    last[key] = msg
                    publish(msg)
                pub.publish = keep
            env._publish(resend=True)
            blocks = {"env": [], name: []}
            for _ in range(5):
                spent = {"env": 0.0, name: 0.0}
                for _ in range(steps // 5):
                    t0 = time.perf_counter()
                    learner._on_observation(last["obs"])
                    t1 = time.perf_counter()
                    env._on_action(last["action"])
                    spent[name] += t1 - t0
                    spent["env"] += time.perf_counter() - t1
                for key, total in spent.items():
                    blocks[key].append(total / (steps // 5) * 1e6)
            out[name] = float(np.median(blocks[name]))
            out.setdefault("env", float(np.median(blocks["env"])))
        finally:
            learner.destroy_node()
            env.destroy_node()
            rclpy.try_shutdown(context=context)
    return out


def handoff_callback_costs(n: int, steps: int = 20_000) -> dict[str, float]:
    """Microseconds a step of our own code in the goal-state hand-off: the env node's
    answer callback, the act:=false T-learner's observation callback (it names the goal)
    and the skill controller's observation and goal callbacks (it answers), in one process
    with no transport, each message handed to the next callback in the order the hand-off
    takes them (the observation to the T-learner, then to the controller, the goal to the
    controller, its action to the env). Medians of 5 blocks of ``steps // 5`` steps; by
    the key of the figure (``handoff_env``, ``handoff_t_learner``, ``skill_controller``)."""
    context = rclpy.Context()
    rclpy.init(context=context, args=["--ros-args", "-p", f"n:={n}", "-p", "seed:=1",
                                      "--log-level", "warn"],
               signal_handler_options=SignalHandlerOptions.NO)
    env = EnvNode(context=context)
    goals = TLearnerNode(context=context, parameter_overrides=[Parameter("act", value=False)])
    skill = SkillControllerNode(context=context)
    try:
        for node in (goals, skill):
            node._on_spec(env.spec, None)  # None: no MessageInfo, taken as the env served
        goals.goal_listeners = 1  # the controller listens (no transport: not matched)
        last = {}
        for key, pub in (("obs", env.obs_pub), ("goal", goals.goal_pub),
                         ("action", skill.action_pub)):
            def keep(msg, key=key, publish=pub.publish):
                last[key] = msg
                publish(msg)
            pub.publish = keep
        env._publish(resend=True)
        names = ("handoff_env", "handoff_t_learner", "skill_controller")
        blocks = {name: [] for name in names}
        for _ in range(5):
            spent = dict.fromkeys(names, 0.0)
            for _ in range(steps // 5):
                t0 = time.perf_counter()
                goals._on_observation(last["obs"])
                t1 = time.perf_counter()
                skill._on_observation(last["obs"])
                skill._on_goal(last["goal"])
                t2 = time.perf_counter()
                env._on_action(last["action"])
                spent["handoff_t_learner"] += t1 - t0
                spent["skill_controller"] += t2 - t1
                spent["handoff_env"] += time.perf_counter() - t2
            for key, total in spent.items():
                blocks[key].append(total / (steps // 5) * 1e6)
        return {name: float(np.median(times)) for name, times in blocks.items()}
    finally:
        for node in (skill, goals, env):
            node.destroy_node()
        rclpy.try_shutdown(context=context)


#: The models T's compiled loop is also timed on (beside the beam's 101 actions), by the key
#: of the figure: Gymnasium's Taxi (500 states, a start distribution, a 200-step limit) and
#: the tests' 100 x 100 gridworld (10,000 states; tests/support/gridworld.py).
CORE_MODELS = {"t_taxi": "gymnasium:Taxi-v4", "t_gridworld": "gridworld:gridworld"}
_SUPPORT = str(Path(__file__).resolve().parents[1] / "tests" / "support")


def _rate(algorithm: str, mdp, solution, seconds: float) -> float:
    run_trial(algorithm, mdp, solution, seed=0, max_steps=10)  # compile
    steps, spent, seed = 0, 0.0, 0
    while spent < seconds:
        r = run_trial(algorithm, mdp, solution, seed=seed, max_steps=200_000)
        steps, spent, seed = steps + r.steps, spent + r.seconds, seed + 1
    return steps / spent


def core_speed(seconds: float) -> dict[str, float]:
    """Steps a second of the compiled trial loop, per learner, on 101 actions of the beam;
    and T's on each model of ``CORE_MODELS`` (keys ``t_taxi``, ``t_gridworld``)."""
    mdp = balance_beam(50)
    solution = solve(mdp)
    share = seconds / (4 + len(CORE_MODELS))
    out = {algorithm: _rate(algorithm, mdp, solution, share)
           for algorithm in ("t", "q", "dyna", "td0")}
    if _SUPPORT not in sys.path:
        sys.path.append(_SUPPORT)  # the gridworld's entry point lives with the tests
    for key, model in CORE_MODELS.items():
        mdp = make_model(model)
        out[key] = _rate("t", mdp, reference(mdp), share)
    return out


def reproduce_seconds() -> float:
    with tempfile.TemporaryDirectory() as out:
        start = time.monotonic()
        reproduce.main(["--actions", "101", "--trials", "50", "--out", out, "--no-figures"])
        return time.monotonic() - start


#: ``scripts/reproduce``'s work that ``reproduce_one_worker_seconds`` times (the issue's
#: figure: 101 actions, 50 trials of T and Q, one worker, no figures).
ONE_WORKER = ("--actions", "101", "--trials", "50", "--algorithms", "t,q", "--workers", "1",
              "--no-figures")


def reproduce_one_worker_seconds() -> float:
    """Wall seconds of ``scripts/reproduce`` on ``ONE_WORKER``'s work as a command (its own
    process: the start-up, imports and cached compiled code counted, as a user waits)."""
    import subprocess

    with tempfile.TemporaryDirectory() as out:
        start = time.monotonic()
        done = subprocess.run([sys.executable, "-m", "tlearn_agent.reproduce", *ONE_WORKER,
                               "--out", out], stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True, timeout=600)
        seconds = time.monotonic() - start
    if done.returncode != 0:
        raise RuntimeError(f"scripts/reproduce {' '.join(ONE_WORKER)} exited with "
                           f"{done.returncode}: {done.stderr.strip().splitlines()[-1:]}")
    return seconds
