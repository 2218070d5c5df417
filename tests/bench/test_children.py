"""The processes the benchmark starts: pinned from outside (every thread of a node on the
CPU given, the node itself knowing nothing of it), timed through ``node_main.run``'s
``waiter_class`` with ``--profile``, and every one of them stopped however the bench ends."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from bench import children

ROOT = Path(__file__).resolve().parents[2]


def _threads_cpus(pid: int) -> dict[int, str]:
    """Each thread of ``pid``: the CPUs it may run on (as /proc writes them)."""
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        for line in (task / "status").read_text().splitlines():
            if line.startswith("Cpus_allowed_list:"):
                out[int(task.name)] = line.split(":", 1)[1].strip()
    return out


def _wait_for(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while not (value := predicate()):
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(0.1)
    return value


@pytest.mark.timeout(60)
@pytest.mark.parametrize("timed", [False, True], ids=["executable", "profiled"])
def test_a_pinned_node_has_every_thread_on_its_cpu(tmp_path, domain_id, timed):
    cpu = max(os.sched_getaffinity(0))  # the last CPU this test may use
    log = tmp_path / "env.log"
    (tmp_path / "times").mkdir()
    proc = children.start_node("tlearn_env", "env_node", "/pinned", {"n": 2}, log, cpu,
                               tmp_path / "times" if timed else None)
    try:
        # until the node is up: numpy's and the middleware's threads started
        _wait_for(lambda: "waiting for answers" in log.read_text() or proc.poll() is not None,
                  30.0, "env_node to start")
        assert proc.poll() is None, log.read_text()
        threads = _threads_cpus(proc.pid)
        assert len(threads) >= 5, f"expected numpy's and the middleware's threads: {threads}"
        assert set(threads.values()) == {str(cpu)}, threads
    finally:
        children.stop([proc])
    assert proc.returncode == 0, log.read_text()
    if timed:  # the waiter's close() wrote what it timed as the node stopped
        written = list((tmp_path / "times").glob("env-*.json"))
        assert len(written) == 1 and '"node": "/pinned/env"' in written[0].read_text()


@pytest.mark.timeout(30)
def test_an_unpinned_child_may_run_where_the_bench_may(tmp_path):
    proc = children.start_module("bench.profiled_node", [], "", tmp_path / "usage.log")
    assert proc.wait(20.0) == 2  # no arguments: its usage, and nothing runs
    assert "usage: python -m bench.profiled_node" in (tmp_path / "usage.log").read_text()
    assert children.started()[-1].cpu is None


@pytest.mark.parametrize("cpu", [99999, -1, "0"])
def test_a_cpu_the_bench_may_not_use_is_refused_with_a_message(tmp_path, cpu):
    before = len(children.started())
    allowed = ",".join(map(str, sorted(os.sched_getaffinity(0))))
    with pytest.raises(ValueError, match=f"give one of {allowed} "):
        children.start_node("tlearn_env", "env_node", "", {}, tmp_path / "env.log", cpu)
    assert len(children.started()) == before  # nothing started


@pytest.mark.parametrize("spec", ["tlearn_env.env_node", "tlearn_env.env_node:Nope",
                                  "no_such_module:EnvNode"])
def test_profiled_node_names_a_bad_class_and_how_to_name_one(spec, capsys, tmp_path):
    from bench import profiled_node

    assert profiled_node.main([str(tmp_path), spec]) == 2
    err = capsys.readouterr().err
    assert spec in err and "MODULE:CLASS" in err


def _bench(tmp_path: Path, *args: str) -> subprocess.Popen:
    # TMPDIR: the bench's folder of node logs goes under the test's, removed with it
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
           "TMPDIR": str(tmp_path)}
    return subprocess.Popen([sys.executable, "-m", "bench.bench", *args], cwd=tmp_path,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)


def _alive(procs: dict[int, psutil.Process]) -> list[str]:
    out = []
    for proc in procs.values():
        try:
            if proc.is_running() and proc.status() != psutil.STATUS_ZOMBIE:
                out.append(f"{proc.pid} {_cmdline(proc)}")
        except psutil.NoSuchProcess:
            pass
    return out


@pytest.mark.timeout(240)
@pytest.mark.parametrize("signum,moment", [(signal.SIGINT, "rounds"),
                                           (signal.SIGINT, "start"),
                                           (signal.SIGTERM, "batched")])
def test_the_bench_stops_every_process_it_started_when_stopped(tmp_path, domain_id, signum,
                                                               moment):
    """SIGINT (Ctrl-C) or SIGTERM to the bench, while it starts its processes, during its
    rounds or in the batched measurement: it exits, and none of the processes it started
    (psutil sees them as its children while it runs) is left."""
    bench = _bench(tmp_path, "--seconds", "0.3", "--repeat", "2", "--skip-reproduce")
    seen: dict[int, psutil.Process] = {}
    try:
        first = bench.stdout.readline()
        logs = Path(re.search(r"node logs in (\S+)\)", first).group(1))
        assert logs.parent == tmp_path, first  # (TMPDIR): removed with the test's folder

        def look() -> int:
            for child in psutil.Process(bench.pid).children(recursive=True):
                seen.setdefault(child.pid, child)
            return len(seen)

        if moment == "start":
            _wait_for(lambda: look() >= 3, 60.0, "the bench to start its first processes")
        elif moment == "rounds":  # the pairs paused: the rounds have begun
            _wait_for(lambda: look() >= 11 and "paused" in _read(logs / "env_t.log"), 180.0,
                      "the bench's rounds")
            time.sleep(1.0)
        else:
            _wait_for(lambda: look() and any(
                "batch:=50" in _cmdline(p) for p in _live_children(bench.pid)),
                180.0, "the batched measurement")
            time.sleep(1.0)
        look()
        assert bench.poll() is None, bench.stdout.read()
        os.kill(bench.pid, signum)
        rc = bench.wait(60.0)
        output = first + bench.stdout.read()
    finally:
        if bench.poll() is None:
            bench.kill()
            bench.wait()
    assert rc == 128 + signum, output
    assert "Traceback" not in output, output
    assert _alive(seen) == [], output


def _read(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except FileNotFoundError:
        return ""


def _cmdline(proc: psutil.Process) -> str:
    try:
        return " ".join(proc.cmdline())
    except psutil.Error:  # ended meanwhile, or a zombie
        return ""


def _live_children(pid: int) -> list[psutil.Process]:
    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []
