"""``scripts/run`` (``tlearn_agent.side_by_side``) stopped by Ctrl-C or SIGTERM mid-run: it
stops both pairs, prints its table, writes what it measured and exits with 128 + the
signal's number, whatever exception the signal became inside rclpy; nothing it started is
left running."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.timeout(180)
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_scripts_run_stopped_by_a_signal_keeps_what_it_measured(domain_id, tmp_path, signum):
    out = tmp_path / "run"
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
    log = tmp_path / "run.log"
    with log.open("w") as sink:
        run = subprocess.Popen([sys.executable, "-m", "tlearn_agent.side_by_side",
                                "--budget", "100000000", "--after", "0", "--timeout", "150",
                                "--out", str(out)], cwd=REPO, env=env, stdout=sink,
                               stderr=subprocess.STDOUT, text=True, start_new_session=True)
    seen: dict[int, psutil.Process] = {}
    try:
        deadline = time.monotonic() + 120.0
        while "step/s" not in log.read_text(errors="replace") or len(seen) < 4:
            assert run.poll() is None and time.monotonic() < deadline, log.read_text()
            for child in psutil.Process(run.pid).children(recursive=True):
                seen.setdefault(child.pid, child)
            time.sleep(0.2)
        time.sleep(2.0)  # steps reported by both pairs' learners
        os.kill(run.pid, signum)
        rc = run.wait(60.0)
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)
            run.wait()
    text = log.read_text(errors="replace")
    assert rc == 128 + signum, text[-3000:]
    assert f"stopped: interrupted ({signal.Signals(signum).name})" in text, text[-3000:]
    assert "Traceback" not in text, text[-3000:]
    assert (out / "episodes.csv").read_text().startswith("agent,episode,")
    assert (out / "learning_curve.png").stat().st_size > 0
    left = [pid for pid, proc in seen.items()
            if proc.is_running() and proc.status() != psutil.STATUS_ZOMBIE]
    assert not left, f"processes left running: {left}"
