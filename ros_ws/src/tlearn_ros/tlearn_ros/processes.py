"""Start the installed executables as separate processes, the way ``ros2 run`` does, without
``launch`` (which the PyPI wheels lack). Used by ``scripts/run``, the test harness and the
benchmark.

``ros2 run PKG EXE`` finds the prefix in ``AMENT_PREFIX_PATH`` whose ament index lists PKG
and runs ``<prefix>/lib/PKG/EXE``; ``executable()`` resolves it the same way, so what works
here works with the real CLI.
"""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

from ament_index_python.packages import PackageNotFoundError, get_package_prefix


def executable(package: str, name: str) -> Path:
    """``<prefix>/lib/<package>/<name>``, as ``ros2 run`` finds it; raises if missing."""
    try:
        prefix = Path(get_package_prefix(package))
    except PackageNotFoundError:
        raise FileNotFoundError(
            f"package {package!r} is not in the ament index of AMENT_PREFIX_PATH "
            f"({os.environ.get('AMENT_PREFIX_PATH', '')!r}); run scripts/setup and "
            "source scripts/env.sh") from None
    path = prefix / "lib" / package / name
    if not os.access(path, os.X_OK):
        raise FileNotFoundError(f"{package} has no executable {name!r} at {path}")
    return path


def ros_args(namespace: str = "", params: dict | None = None, name: str = "") -> list[str]:
    """``--ros-args`` for a namespace, parameters and a node-name remap."""
    args = ["--ros-args"]
    if namespace:
        args += ["-r", f"__ns:={namespace}"]
    if name:
        args += ["-r", f"__node:={name}"]
    for key, value in (params or {}).items():
        if isinstance(value, bool):
            value = "true" if value else "false"
        args += ["-p", f"{key}:={value}"]
    return args


def spawn(argv: list[str], env: dict | None = None,
          log_path: str | os.PathLike | None = None, **popen_kwargs) -> subprocess.Popen:
    """Start ``argv`` as a child process in a session of its own (a Ctrl-C to the caller's
    terminal does not reach it: the caller stops it), output to ``log_path`` or inherited.
    Discovery stays on this host unless the caller's environment says otherwise.
    ``popen_kwargs`` go to ``subprocess.Popen`` as they are (``preexec_fn``, ``cwd``...)."""
    child_env = dict(os.environ if env is None else env)
    child_env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    child_env.setdefault("PYTHONUNBUFFERED", "1")
    child_env.setdefault("PYTHONFAULTHANDLER", "1")  # a crash leaves a Python traceback
    out = open(log_path, "ab") if log_path else None  # noqa: SIM115 (closed by the child)
    try:
        return subprocess.Popen(argv, env=child_env, stdout=out,
                                stderr=subprocess.STDOUT if out else None,
                                start_new_session=True, **popen_kwargs)
    finally:
        if out:
            out.close()


def start(package: str, name: str, namespace: str = "", params: dict | None = None,
          env: dict | None = None, log_path: str | os.PathLike | None = None,
          node_name: str = "", **popen_kwargs) -> subprocess.Popen:
    """Start ``ros2 run package name --ros-args ...`` as a child process (see ``spawn``)."""
    return spawn([str(executable(package, name)), *ros_args(namespace, params, node_name)],
                 env, log_path, **popen_kwargs)


def stop(proc: subprocess.Popen, timeout: float = 5.0, group: bool = False) -> int:
    """SIGINT; after ``timeout`` seconds SIGABRT, which has a process started here write a
    Python traceback of each of its threads to its log (``PYTHONFAULTHANDLER``): where it
    hung; then SIGKILL. Returns the exit status. ``group``: each signal goes to the
    process's whole session (``spawn`` makes one a child), as Ctrl-C in a terminal does:
    for a command that starts the node as its own child (``ros2 run``, ``ros2 launch``)."""
    def send(signum: int) -> None:
        if group:
            try:
                os.killpg(proc.pid, signum)
            except ProcessLookupError:
                pass
        else:
            proc.send_signal(signum)

    if proc.poll() is None:
        send(signal.SIGINT)
        for last_resort in (signal.SIGABRT, signal.SIGKILL):
            try:
                proc.wait(timeout)
                break
            except subprocess.TimeoutExpired:
                send(last_resort)
                timeout = 2.0
        proc.wait()
    if group:  # what is left of the session once its leader is gone
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return proc.returncode

