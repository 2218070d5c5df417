"""Statistics over trials, the report's own numbers, and the checks our run must pass."""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from ..trial import TrialResult

#: The numbers the report gives (Graziano et al. 2011, section 5).
REPORT = {
    "steps_101": {"t": {"mean": 23511, "sd": 6580}, "q": {"mean": 675341, "sd": 284891}},
    "speedup_101": 25,
    "ratio_growth_per_doubling": 1.44,  # 2 ** 0.53, figure 2
    "t_shift_episodes_large_action_spaces": 3500,  # section 5, figure 3b
    "t_shift_episode_typical_101": 1600,  # figure 3a caption, one typical trial
}

#: The targets of the project's issue for the 101-action, 50-trial run.
TOLERANCE = 0.35
MIN_SPEEDUP = 15.0
MAX_SHIFT_GROWTH = 1.2  # "roughly flat": the shift episode grows under 20% a doubling


def describe(values, rng: np.random.Generator, resamples: int = 2000) -> dict:
    """Mean, sd, median, min, max and a bootstrap 95% confidence interval of the mean."""
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return {"n": 0}
    boot = rng.choice(x, size=(resamples, x.size), replace=True).mean(axis=1)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return {"n": int(x.size), "mean": float(x.mean()),
            "sd": float(x.std(ddof=1)) if x.size > 1 else 0.0, "median": float(np.median(x)),
            "min": float(x.min()), "max": float(x.max()), "ci95": [float(lo), float(hi)]}


def ratio_ci(num, den, rng: np.random.Generator, resamples: int = 2000) -> dict:
    """Ratio of means num/den with a bootstrap 95% interval (trials resampled independently)."""
    num, den = np.asarray(num, float), np.asarray(den, float)
    a = rng.choice(num, size=(resamples, num.size)).mean(axis=1)
    b = rng.choice(den, size=(resamples, den.size)).mean(axis=1)
    lo, hi = np.percentile(a / b, [2.5, 97.5])
    return {"ratio": float(num.mean() / den.mean()), "ci95": [float(lo), float(hi)]}


def group(results: list[TrialResult]) -> dict[tuple[str, int], list[TrialResult]]:
    groups: dict[tuple[str, int], list[TrialResult]] = defaultdict(list)
    for r in results:
        groups[(r.algorithm, r.n_actions)].append(r)
    for rs in groups.values():
        rs.sort(key=lambda r: r.trial)
    return dict(sorted(groups.items(), key=lambda kv: (kv[0][1], kv[0][0])))


def summarise(results: list[TrialResult], seed: int = 0, report_model: bool = True) -> dict:
    """Per (algorithm, actions) statistics, Q/T ratios, growth per doubling, and checks (the
    report's only where the model is the report's: ``report_model``)."""
    rng = np.random.default_rng(seed)
    returns_rng = np.random.default_rng([seed, 1])  # apart: the other intervals stay as they were
    groups = group(results)
    rows = []
    for (algorithm, n_actions), rs in groups.items():
        shifts = [r.shift_episode for r in rs if r.shift_episode >= 0]
        rows.append({
            "algorithm": algorithm, "n_actions": n_actions, "trials": len(rs),
            "converged": sum(r.converged for r in rs),
            "steps": describe([r.steps for r in rs], rng),
            "episodes": describe([r.episodes for r in rs], rng),
            "shift_episode": describe(shifts, rng),
            "final_return": describe([r.final_return for r in rs
                                      if r.final_return is not None], returns_rng),
            "seconds": float(sum(r.seconds for r in rs)),
        })
    ratios = []
    for (algorithm, n_actions), rs in groups.items():
        if algorithm != "q" or ("t", n_actions) not in groups:
            continue
        ts = groups[("t", n_actions)]
        ratios.append({"n_actions": n_actions,
                       "episodes": ratio_ci([r.episodes for r in rs],
                                            [r.episodes for r in ts], rng),
                       "steps": ratio_ci([r.steps for r in rs], [r.steps for r in ts], rng)})
    growth = None
    if len(ratios) >= 2:
        x = np.log2([r["n_actions"] for r in ratios])
        y = np.log2([r["episodes"]["ratio"] for r in ratios])
        slope = float(np.polyfit(x, y, 1)[0])
        growth = {"slope_log2": slope, "factor_per_doubling": float(2 ** slope)}
    summary = {"groups": rows, "q_over_t": ratios, "ratio_growth": growth, "report": REPORT}
    summary["checks"] = checks(summary, groups, report_model)
    return summary


def _row(summary: dict, algorithm: str, n_actions: int) -> dict | None:
    for row in summary["groups"]:
        if row["algorithm"] == algorithm and row["n_actions"] == n_actions:
            return row
    return None


def checks(summary: dict, groups, report_model: bool = True) -> list[dict]:
    """The issue's targets, each with what was measured; only those this run can judge (the
    report's numbers only on the report's model)."""
    out = []
    t101, q101 = (_row(summary, "t", 101), _row(summary, "q", 101)) if report_model else (
        None, None)
    for name, row in (("t", t101), ("q", q101)):
        if row is None:
            continue
        ref = REPORT["steps_101"][name]["mean"]
        mean = row["steps"]["mean"]
        out.append({"check": f"{name.upper()} mean steps at 101 actions within "
                             f"{TOLERANCE:.0%} of the report's {ref:,}",
                    "measured": f"{mean:,.0f} ({mean / ref - 1:+.1%}, {row['trials']} trials)",
                    "passed": abs(mean / ref - 1) <= TOLERANCE})
    if t101 and q101:
        speedup = q101["steps"]["mean"] / t101["steps"]["mean"]
        out.append({"check": f"Q/T steps at 101 actions >= {MIN_SPEEDUP:g}",
                    "measured": f"{speedup:.1f}", "passed": speedup >= MIN_SPEEDUP})
    ratios = summary["q_over_t"] if report_model else []
    if len(ratios) >= 3:
        r = [x["episodes"]["ratio"] for x in ratios]
        grows = all(b > a for a, b in zip(r, r[1:]))
        out.append({"check": "Q/T episode ratio grows with each doubling of the actions",
                    "measured": ", ".join(f"{x['n_actions']}: {x['episodes']['ratio']:.2f}"
                                          for x in ratios),
                    "passed": grows})
        t_rows = [row for row in summary["groups"] if row["algorithm"] == "t"
                  and row["n_actions"] >= 33 and row["shift_episode"].get("n")]
        if len(t_rows) >= 2:
            x = np.log2([row["n_actions"] for row in t_rows])
            means = [row["shift_episode"]["mean"] for row in t_rows]
            growth = 2 ** float(np.polyfit(x, np.log2(means), 1)[0])
            out.append({"check": "T behaviour-shift episode roughly flat for >= 33 actions "
                                 f"(fitted growth under {MAX_SHIFT_GROWTH:g}x a doubling)",
                        "measured": f"x{growth:.2f} a doubling; means " + ", ".join(
                            f"{row['n_actions']}: {m:,.0f}" for row, m in zip(t_rows, means)),
                        "passed": growth < MAX_SHIFT_GROWTH})
    unconverged = [f"{a}/{n}: {sum(not r.converged for r in rs)}"
                   for (a, n), rs in groups.items() if not all(r.converged for r in rs)]
    out.append({"check": "every trial converged within its step budget",
                "measured": "all" if not unconverged else "not: " + ", ".join(unconverged),
                "passed": not unconverged})
    return out


def fmt(x: float) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:,.0f}" if abs(x) >= 100 else f"{x:,.2f}"
