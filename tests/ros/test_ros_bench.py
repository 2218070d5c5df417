"""``scripts/bench``'s cross-process measurement: the pairs measured in turn while the others
are paused, every pair's rate read from its env_stats reports, no process left behind. Short
windows: this checks that the measurement works, not how fast anything is."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
from tlearn_agent import bench


def test_a_pairs_rate_is_the_median_of_its_report_intervals():
    pair = bench.Pair("t", [])
    # 100 steps every 0.1 s, with one interval of a stall (a re-send after a pause)
    stamps = [0.0, 0.1, 0.2, 0.3, 1.3, 1.4, 1.5]
    steps = [0, 100, 200, 300, 300, 400, 500]
    pair.reports = [(t, s, s // 10) for t, s in zip(stamps, steps)]
    assert pair.rate(0) == pytest.approx([1000.0, 100.0])
    assert pair.rate(5) is None  # two reports: too few for a rate


@pytest.mark.timeout(240)
def test_interleaved_measures_every_pair_and_leaves_no_process(tmp_path, monkeypatch):
    started = []
    popen = subprocess.Popen

    def keep(*args, **kwargs):
        started.append(popen(*args, **kwargs))
        return started[-1]

    monkeypatch.setattr(subprocess, "Popen", keep)
    results, stalls = bench.interleaved("single", 0.6, 2, tmp_path, 2, settle=0.3)
    assert len(results) == 2
    for rates in results:
        assert set(rates) == {"pingpong", "pingpong_raw_rclpy", "t", "t_goal", "q"}
        assert all(np.all(np.isfinite(r)) and r[0] > 0 for r in rates.values()), rates
    assert set(stalls) == set(results[0]) and all(v >= 0 for v in stalls.values())
    # two processes a pair, and the goal_state listener of t_goal
    assert len(started) == 11 and all(p.poll() is not None for p in started)
