"""The bench's statistics: a round's figures and ratios, the bootstrap confidence interval of
a median over the rounds, and the pooling of several runs' rounds (``--pool``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def median_ci(values, level: float = 0.95, resamples: int = 10_000,
              seed: int = 0) -> tuple[float, float]:
    """A percentile bootstrap confidence interval for the median of ``values`` (the rounds of
    one ratio): how far the median of a run this long may be from the machine's, with the
    round-to-round noise seen in it. Seeded: the same rounds give the same interval."""
    values = np.asarray(values, dtype=float)
    if values.ndim != 1 or values.size == 0 or not np.all(np.isfinite(values)):
        raise ValueError(f"median_ci needs a non-empty list of finite numbers, got {values!r}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be between 0 and 1, got {level!r}")
    draws = np.random.default_rng(seed).integers(0, values.size, (resamples, values.size))
    medians = np.median(values[draws], axis=1)
    tail = (1.0 - level) / 2.0 * 100.0
    low, high = np.percentile(medians, [tail, 100.0 - tail])
    return float(low), float(high)


#: The per-round ratios whose medians get a confidence interval (``<key>_ci95``).
RATIO_KEYS = ("lockstep_to_pingpong_ratio", "lockstep_q_to_pingpong_ratio",
              "lockstep_t_goal_to_pingpong_ratio", "goal_state_speed_ratio")


#: The per-round ratios of the recording pairs (``--pairs ...,t_record,t_record_steps``): T's
#: speed with a recorder as a share of its speed without, with a CI too.
RECORD_RATIO_KEYS = ("record_speed_ratio", "record_steps_speed_ratio")


#: The per-round ratios of the goal-state hand-off (``--pairs ...,ring3,ring3_fanout,
#: handoff``), each with a CI: its steps a second as a share of its ceiling's round trips,
#: the three-process ring's, and of the ring whose ping also goes to the third process; and
#: that ring's round trips as a share of the plain ring's (what the fourth delivery costs).
HANDOFF_RATIO_KEYS = ("handoff_to_ring3_ratio", "handoff_to_ring3_fanout_ratio",
                      "ring3_fanout_to_ring3_ratio")

#: The per-round ratios of the composed pairs: env + T in one process as a share of env + T
#: as two, and the hand-off's three nodes in one process as a share of them as three.
COMPOSED_RATIO_KEYS = ("composed_to_lockstep_ratio", "composed_handoff_to_handoff_ratio")

#: Every per-round ratio that gets a CI and is pooled.
ALL_RATIO_KEYS = RATIO_KEYS + RECORD_RATIO_KEYS + HANDOFF_RATIO_KEYS + COMPOSED_RATIO_KEYS


#: What each pair's rate is called in the results, and how a round's line names it.
RATE_KEYS = {"pingpong": ("pingpong_rt_per_s", "ping-pong {:,.0f} round trips/s"),
              "pingpong_raw_rclpy": ("pingpong_raw_rclpy_rt_per_s",
                                     "plain rclpy {:,.0f} round trips/s"),
              "t": ("lockstep_steps_per_s", "T {:,.0f} steps/s"),
              "t_goal": ("lockstep_t_goal_steps_per_s",
                         "T with a goal_state subscriber {:,.0f} steps/s"),
              "q": ("lockstep_q_steps_per_s", "Q {:,.0f} steps/s"),
              "ring3": ("ring3_rt_per_s", "ring of three {:,.0f} round trips/s"),
              "ring3_fanout": ("ring3_fanout_rt_per_s",
                               "ring, ping to the third too {:,.0f} round trips/s"),
              "handoff": ("handoff_steps_per_s", "hand-off {:,.0f} steps/s"),
              "composed": ("composed_steps_per_s", "T composed {:,.0f} steps/s"),
              "composed_handoff": ("composed_handoff_steps_per_s",
                                   "hand-off composed {:,.0f} steps/s"),
              "t_record": ("lockstep_t_record_steps_per_s",
                           "T recorded (default topics) {:,.0f} steps/s"),
              "t_record_steps": ("lockstep_t_record_steps_steps_per_s",
                                 "T recorded (step topics too) {:,.0f} steps/s")}


def round_figures(rates: dict[str, np.ndarray]) -> dict[str, float]:
    """One round's rates (by pair) as the result keys, with the ratios taken within the
    round: each loop's to each ceiling measured, T with a listener to T, and the hand-off
    to the ring."""
    one = {RATE_KEYS[key][0]: float(rate[0]) for key, rate in rates.items()}
    if "t" in rates:
        one["lockstep_episodes_per_s"] = float(rates["t"][1])
    for name, loop in (("", "t"), ("t_goal_", "t_goal"), ("q_", "q")):
        for ceiling, suffix in (("pingpong", ""), ("pingpong_raw_rclpy", "raw_rclpy_")):
            if loop in rates and ceiling in rates:
                one[f"lockstep_{name}to_{suffix}pingpong_ratio"] = (
                    one[RATE_KEYS[loop][0]] / one[RATE_KEYS[ceiling][0]])
    if "t" in rates and "t_goal" in rates:
        one["goal_state_speed_ratio"] = (one["lockstep_t_goal_steps_per_s"]
                                         / one["lockstep_steps_per_s"])
    for key, ratio in zip(("t_record", "t_record_steps"), RECORD_RATIO_KEYS):
        if "t" in rates and key in rates:
            one[ratio] = one[RATE_KEYS[key][0]] / one["lockstep_steps_per_s"]
    for loop, ceiling, ratio in (("handoff", "ring3", HANDOFF_RATIO_KEYS[0]),
                                 ("handoff", "ring3_fanout", HANDOFF_RATIO_KEYS[1]),
                                 ("ring3_fanout", "ring3", HANDOFF_RATIO_KEYS[2])):
        if loop in rates and ceiling in rates:
            one[ratio] = one[RATE_KEYS[loop][0]] / one[RATE_KEYS[ceiling][0]]
    for key, apart, ratio in (("composed", "t", COMPOSED_RATIO_KEYS[0]),
                              ("composed_handoff", "handoff", COMPOSED_RATIO_KEYS[1])):
        if key in rates and apart in rates:
            one[ratio] = one[RATE_KEYS[key][0]] / one[RATE_KEYS[apart][0]]
    return one


def pool(paths: list[Path]) -> dict[str, tuple[float, float, float, int]]:
    """The rounds of several runs (their ``--json`` files) together: for each ratio, the
    median, its bootstrap 95% CI and the number of rounds; printed. A file that is not a
    bench result, or of runs with different executors, is refused."""
    rounds, executors = [], set()
    for path in paths:
        try:
            run = json.loads(Path(path).read_text())
            executors.add(run["executor"])
            rounds += [{key: float(one[key]) for key in ALL_RATIO_KEYS if key in one}
                       for one in run["rounds"]]
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise ValueError(f"{path}: not a scripts/bench --json file with rounds ({err!r})")
    if len(executors) != 1:
        raise ValueError(f"runs of different executors ({', '.join(sorted(executors))}) "
                         "do not pool: give the runs of one executor")
    common = [key for key in ALL_RATIO_KEYS if rounds and all(key in one for one in rounds)]
    if not common:
        raise ValueError("these runs have no ratio in common (see their --pairs)")
    print(f"{len(rounds)} rounds of {len(paths)} runs, {executors.pop()} executor:")
    out = {}
    for key in common:
        values = [one[key] for one in rounds]
        low, high = median_ci(values)
        out[key] = (float(np.median(values)), low, high, len(values))
        print(f"  {key:<36} {out[key][0]:.2f} (95% CI {low:.2f}-{high:.2f})", flush=True)
    return out
