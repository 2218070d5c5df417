"""The processes the benchmark starts: the nodes (their installed executables, or run with
their steps timed), the ping-pong's sides and the goal_state listener. Each can be pinned to
one CPU before it runs, and every one is stopped, by process id, on every way out of the
bench (``stop``).

Pinning (and, where asked, the SCHED_BATCH scheduling policy) is set in the child between
fork and exec, so the process starts on its CPU and every thread it starts (numpy's, the
middleware's, rclpy's) inherits it. In the same place
the child asks the kernel for SIGTERM should the bench die without stopping it (SIGKILL,
a crash): nothing it started outlives it.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from tlearn_ros import processes

#: The class of the node each executable runs, for running it with its steps timed
#: (``bench.profiled_node``).
NODE_CLASSES = {
    "env_node": "tlearn_env.env_node:EnvNode",
    "t_learner": "tlearn_agent.t_learner_node:TLearnerNode",
    "q_learner": "tlearn_agent.q_learner_node:QLearnerNode",
    "skill_controller": "tlearn_agent.skill_controller_node:SkillControllerNode",
}

#: The repository root: ``python -m bench...`` children import the bench from there.
ROOT = Path(__file__).resolve().parents[1]

_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}
_PR_SET_PDEATHSIG = 1  # prctl(2): the signal a process gets when its parent dies
_libc = ctypes.CDLL(None, use_errno=True)


@dataclass
class Child:
    """A process the bench started: its Popen, what it is, the CPU it was pinned to."""

    proc: subprocess.Popen
    label: str
    cpu: int | None


_children: list[Child] = []


def started() -> list[Child]:
    """Every process started here so far, in order (stopped or not)."""
    return list(_children)


def check_cpu(cpu: int | None) -> None:
    """Raise ValueError, naming the CPUs allowed, unless ``cpu`` is None or one of them."""
    allowed = os.sched_getaffinity(0)
    if cpu is not None and (not isinstance(cpu, int) or cpu not in allowed):
        raise ValueError(f"cannot pin a process to CPU {cpu!r}: give one of "
                         f"{','.join(map(str, sorted(allowed)))} (the CPUs the bench may use)")


def _in_child(cpu: int | None, batch: bool = False):
    """What the child runs between fork and exec (see the module docstring)."""
    parent = os.getpid()

    def place() -> None:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)  # blocked by _start
        _libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != parent:  # the bench died before the line above
            os._exit(1)
        if cpu is not None:
            os.sched_setaffinity(0, {cpu})
        if batch:  # woken, it does not preempt the process running on its CPU
            os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))

    return place


def _start(label: str, cpu: int | None, spawn, batch: bool = False) -> subprocess.Popen:
    """``spawn(preexec_fn)`` with SIGINT and SIGTERM held until the process is on the list:
    a Ctrl-C at any moment finds every process started in it. ``batch``: it runs under the
    SCHED_BATCH scheduling policy."""
    check_cpu(cpu)
    signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
    try:
        proc = spawn(_in_child(cpu, batch))
        _children.append(Child(proc, label, cpu))
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)
    return proc


def start_node(package: str, executable: str, namespace: str, params: dict, log_path: Path,
               cpu: int | None = None, step_times: Path | None = None,
               batch: bool = False) -> subprocess.Popen:
    """Start a node as ``ros2 run package executable`` would, or, with ``step_times`` (a
    directory), its node class through ``bench.profiled_node``, which times its steps and
    writes their medians there as the node stops. ``batch``: under SCHED_BATCH."""
    label = f"{namespace}/{executable}"
    if step_times is None:
        return _start(label, cpu, lambda place: processes.start(
            package, executable, namespace, params, log_path=log_path, preexec_fn=place),
            batch)
    argv = [sys.executable, "-m", "bench.profiled_node", str(step_times),
            NODE_CLASSES[executable], *processes.ros_args(namespace, params)]
    return _start(label, cpu, lambda place: processes.spawn(
        argv, _with_bench(), log_path, preexec_fn=place), batch)


def start_composed(executables: list[str], namespace: str, params: dict, log_path: Path,
                   cpu: int | None = None) -> subprocess.Popen:
    """Start ``ros2 run tlearn_agent composed EXECUTABLES --ros-args ...``: the nodes of
    ``executables`` in one process (``params``: its ``-p`` rules, ``NODE:name`` ones too)."""
    argv = [str(processes.executable("tlearn_agent", "composed")), *executables,
            *processes.ros_args(namespace, params)]
    return _start(f"{namespace}/composed {' '.join(executables)}", cpu,
                  lambda place: processes.spawn(argv, None, log_path, preexec_fn=place))


def start_module(module: str, args: list[str], namespace: str, log_path: Path,
                 cpu: int | None = None, batch: bool = False) -> subprocess.Popen:
    """Start ``python -m module args --ros-args -r __ns:=namespace`` (a bench module);
    ``batch``: under SCHED_BATCH."""
    argv = [sys.executable, "-m", module, *args, *processes.ros_args(namespace)]
    return _start(f"{namespace}/{module} {' '.join(args)}", cpu, lambda place: processes.spawn(
        argv, _with_bench(), log_path, preexec_fn=place), batch)


def _with_bench() -> dict:
    """This environment, with the repository root on PYTHONPATH (for ``bench``)."""
    path = os.environ.get("PYTHONPATH", "")
    return {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{path}" if path else str(ROOT)}


def stop(procs=None) -> None:
    """Stop ``procs`` (Popens; by default every process started here): SIGINT to all of
    them at once, then ``processes.stop`` each, which escalates for one that hangs."""
    targets = [child.proc for child in _children] if procs is None else list(procs)
    for proc in targets:
        if proc.poll() is None:
            try:
                proc.send_signal(signal.SIGINT)
            except ProcessLookupError:  # ended meanwhile
                pass
    for proc in targets:
        processes.stop(proc)
