"""The report's figures (2, 3a, 3b) and a few more, drawn from our trials, as PNG files."""

from __future__ import annotations

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..storage import atomic_write  # noqa: E402
from ..trial import TrialResult  # noqa: E402

COLORS = {"t": "tab:blue", "q": "tab:red", "dyna": "tab:green", "td0": "tab:purple"}
NAMES = {"t": "T-learning", "q": "Q-learning", "dyna": "Dyna-Q", "td0": "TD(0) + lookahead"}


def save(fig, path) -> None:
    """Write ``fig`` to ``path`` as PNG (atomically) and close it."""
    with atomic_write(path) as handle:
        fig.savefig(handle, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)



def _series(summary: dict, algorithm: str, key: str):
    rows = [r for r in summary["groups"] if r["algorithm"] == algorithm and r[key].get("n")]
    x = np.array([r["n_actions"] for r in rows])
    mean = np.array([r[key]["mean"] for r in rows])
    lo = np.array([r[key]["ci95"][0] for r in rows])
    hi = np.array([r[key]["ci95"][1] for r in rows])
    return x, mean, lo, hi


def _log2_actions_axis(ax, xs) -> None:
    ax.set_xscale("log", base=2)
    ax.set_xticks(xs)
    ax.set_xticklabels([str(x) for x in xs], rotation=45)
    ax.minorticks_off()
    ax.set_xlabel("number of actions (2n + 1)")


def episodes_vs_actions(summary: dict, path) -> None:
    """Figure 2: episodes to convergence against the number of actions, and the Q/T ratio."""
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    xs = sorted({r["n_actions"] for r in summary["groups"]})
    for algorithm in NAMES:
        x, mean, lo, hi = _series(summary, algorithm, "episodes")
        if x.size:
            ax.plot(x, mean, "o-", color=COLORS[algorithm], label=NAMES[algorithm])
            ax.fill_between(x, lo, hi, color=COLORS[algorithm], alpha=0.2)
    ax.set_yscale("log")
    ax.set_ylabel("episodes to convergence (mean, 95% CI)")
    _log2_actions_axis(ax, xs)
    ax.legend()
    ax.set_title("Episodes until the policy converged")
    ratios = summary["q_over_t"]
    if ratios:
        x = np.array([r["n_actions"] for r in ratios])
        y = np.array([r["episodes"]["ratio"] for r in ratios])
        lo = np.array([r["episodes"]["ci95"][0] for r in ratios])
        hi = np.array([r["episodes"]["ci95"][1] for r in ratios])
        bx.plot(x, y, "o-", color="black", label="ours: Q / T episodes")
        bx.fill_between(x, lo, hi, color="gray", alpha=0.3)
        growth = summary["report"]["ratio_growth_per_doubling"]
        ref = y[0] * growth ** np.log2(x / x[0])
        bx.plot(x, ref, "--", color="tab:orange",
                label=f"report's growth: x{growth} per doubling")
        if summary["ratio_growth"]:
            f = summary["ratio_growth"]["factor_per_doubling"]
            bx.set_title(f"Q/T ratio of episodes (ours: x{f:.2f} per doubling)")
        bx.set_yscale("log")
        bx.yaxis.set_major_locator(matplotlib.ticker.LogLocator(base=10, subs=(1, 2, 5)))
        bx.yaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
        bx.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        bx.set_ylabel("Q / T episodes (95% CI)")
        _log2_actions_axis(bx, list(x))
        bx.legend()
    save(fig, path)


def behaviour(results: list[TrialResult], window: int, visit_states: tuple[int, ...],
              path) -> None:
    """Figure 3a: the share of episodes that visit states 2, 3 and 16 per window of episodes,
    mean over the trials still learning in that window, with 95% CI, per algorithm."""
    algorithms = [a for a in NAMES if any(r.algorithm == a for r in results)]
    fig, axes = plt.subplots(1, len(algorithms), figsize=(5.5 * len(algorithms), 4.2),
                             squeeze=False)
    styles = dict(zip(visit_states, ("tab:orange", "tab:blue", "tab:gray")))
    for ax, algorithm in zip(axes[0], algorithms):
        rs = [r for r in results if r.algorithm == algorithm]
        full = [r.visits[: r.episodes // window] / window for r in rs]  # whole windows only
        length = max((len(v) for v in full), default=0)
        if length == 0:
            continue
        x = (np.arange(length) + 0.5) * window
        for i, state in enumerate(visit_states):
            stack = np.full((len(full), length), np.nan)
            for j, v in enumerate(full):
                stack[j, : len(v)] = v[:, i]
            alive = np.sum(~np.isnan(stack), axis=0)
            shown = alive >= max(2, len(full) // 4)  # a mean over a handful is noise
            with np.errstate(invalid="ignore"):
                mean = np.nanmean(stack[:, shown], axis=0)
                sd = np.nanstd(stack[:, shown], axis=0)
            half = 1.96 * sd / np.sqrt(alive[shown])
            ax.plot(x[shown], mean, color=styles.get(state), label=f"visits to state {state}",
                    lw=1)
            ax.fill_between(x[shown], mean - half, mean + half, color=styles.get(state),
                            alpha=0.2)
        shifts = [r.shift_episode for r in rs if r.shift_episode > 0]
        if shifts:
            ax.axvline(np.median(shifts), color="black", ls=":",
                       label=f"median shift 1->3 preferred ({np.median(shifts):,.0f})")
        ax.axvline(np.median([r.episodes for r in rs]), color="black", ls="--",
                   label="median convergence")
        ax.set_xscale("log")
        ax.set_ylim(0, 1)
        ax.set_xlabel(f"episode (windows of {window}; shown while >= 1/4 of the trials run)")
        ax.set_ylabel("share of episodes in the window")
        ax.set_title(f"{NAMES[algorithm]}, {rs[0].n_actions} actions, {len(rs)} trials")
        ax.legend(fontsize=8, loc="upper left")
    save(fig, path)


def shift_vs_actions(summary: dict, path) -> None:
    """Figure 3b: episodes until the behaviour shift (1 -> 3 preferred) and until the policy
    converged, against the number of actions."""
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    xs = sorted({r["n_actions"] for r in summary["groups"]})
    for algorithm in ("t", "q"):
        for key, style, label in (("shift_episode", "s--", "behaviour shift"),
                                  ("episodes", "o-", "policy converged")):
            x, mean, lo, hi = _series(summary, algorithm, key)
            if x.size:
                ax.plot(x, mean, style, color=COLORS[algorithm],
                        label=f"{NAMES[algorithm]}: {label}")
                ax.fill_between(x, lo, hi, color=COLORS[algorithm], alpha=0.15)
    ax.set_yscale("log")
    ax.set_ylabel("episodes (mean, 95% CI)")
    _log2_actions_axis(ax, xs)
    ax.legend(fontsize=8)
    ax.set_title("Identifying the task vs acquiring the skill")
    save(fig, path)


def steps_distribution(results: list[TrialResult], path) -> None:
    """Steps to convergence per trial at one action count, with the report's mean +- sd."""
    from .summary import REPORT

    algorithms = [a for a in NAMES if any(r.algorithm == a for r in results)]
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    rng = np.random.default_rng(0)
    for i, algorithm in enumerate(algorithms):
        steps = np.array([r.steps for r in results if r.algorithm == algorithm])
        ax.scatter(i + rng.uniform(-0.15, 0.15, steps.size), steps, s=10,
                   color=COLORS[algorithm], alpha=0.7)
        ax.errorbar(i + 0.3, steps.mean(), yerr=steps.std(ddof=1), fmt="o",
                    color=COLORS[algorithm], capsize=4, label=f"{NAMES[algorithm]} mean +- sd")
        ref = REPORT["steps_101"].get(algorithm)
        if ref and results[0].n_actions == 101:
            ax.errorbar(i + 0.45, ref["mean"], yerr=ref["sd"], fmt="D", color="black",
                        capsize=4, label="report mean +- sd" if i == 0 else None)
    ax.set_xticks(range(len(algorithms)))
    ax.set_xticklabels([NAMES[a] for a in algorithms])
    ax.set_yscale("log")
    ax.set_ylabel("steps to convergence")
    ax.set_title(f"{results[0].n_actions} actions: steps per trial")
    ax.legend(fontsize=8)
    save(fig, path)


def steps_and_return(summary: dict, path) -> None:
    """Per algorithm: steps to convergence and the final greedy return (means, 95% CIs)."""
    rows = [r for r in summary["groups"] if r["steps"].get("n")]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 3.8))
    x = np.arange(len(rows))
    for axis, key, label in ((ax, "steps", "steps to convergence (mean, 95% CI)"),
                             (bx, "final_return", "final greedy return (mean, 95% CI)")):
        for i, r in enumerate(rows):
            d = r.get(key) or {}
            if not d.get("n"):
                continue
            lo, hi = d["ci95"]
            axis.bar(i, d["mean"], color=COLORS[r["algorithm"]], alpha=0.8)
            axis.errorbar(i, d["mean"], yerr=[[d["mean"] - lo], [hi - d["mean"]]],
                          color="black", capsize=4)
        axis.set_xticks(x)
        axis.set_xticklabels([f"{NAMES[r['algorithm']]}\n{r['converged']}/{r['trials']} conv."
                              for r in rows], fontsize=8)
        axis.set_ylabel(label)
    if rows and all(r["steps"].get("n") and r["steps"]["mean"] > 0 for r in rows):
        ax.set_yscale("log")
    fig.suptitle(summary.get("model", ""))
    save(fig, path)
