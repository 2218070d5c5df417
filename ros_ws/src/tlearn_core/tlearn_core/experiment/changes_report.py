"""Statistics, REPORT.md and figures of the transfer and shift experiments (``changes.py``)."""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from .changes import Outcome
from .figures import COLORS, plt, save
from .summary import describe, fmt, ratio_ci

#: What each condition is, in words (the tables and figures).
LABELS = {
    "t_scratch": "T from scratch",
    "t_carry_t": "T: A's T-values, counts fresh",
    "t_carry_all": "T: A's T-values and counts",
    "q_scratch": "Q from scratch",
    "q_carry": "Q: A's Q-values",
    "dyna_scratch": "Dyna-Q from scratch",
    "dyna_carry": "Dyna-Q: A's Q-values and model",
    "t": "T-learning",
    "q": "Q-learning",
    "dyna": "Dyna-Q",
}


def label(condition: str) -> str:
    if condition in LABELS:
        return LABELS[condition]
    if condition.startswith("t_carry_all_w"):
        return f"T: A's T-values and counts, count_window {condition[len('t_carry_all_w'):]}"
    if condition.startswith("t_w"):
        return f"T-learning, count_window {condition[3:]}"
    return condition


def _scratch(condition: str) -> str | None:
    family = condition.split("_")[0]
    return None if condition == f"{family}_scratch" else f"{family}_scratch"


def summarise(outcomes: list[Outcome], seed: int = 0, shift_after: int = 0) -> dict:
    """Per (world, condition, actions): steps (and episodes) to convergence in B, mean, sd,
    median, bootstrap 95% CI of the mean; against the same learner from scratch (transfer)
    the ratio of mean steps with its CI. Unconverged trials count at the steps they spent.
    Shift: also the ratio to the steps of convergence in A, and the mean share of check
    states right over the ``shift_after`` episodes before the shift and the last
    ``shift_after`` of the run (how steady the converged policy is)."""
    rng = np.random.default_rng(seed)
    groups: dict[tuple, list[Outcome]] = defaultdict(list)
    for o in outcomes:
        groups[(o.world, o.condition, o.n_actions)].append(o)
    rows = []
    for (world, condition, n), group in sorted(groups.items(), key=lambda kv: (
            kv[0][0], kv[0][2], _order(kv[0][1]))):
        group.sort(key=lambda o: o.trial)
        steps = [o.steps for o in group if o.steps >= 0]
        row = {"world": world, "condition": condition, "label": label(condition),
               "algorithm": group[0].algorithm, "n_actions": n, "trials": len(group),
               "converged": sum(o.converged for o in group),
               "steps": describe(steps, rng),
               "steps_a": describe([o.steps_a for o in group if o.steps_a >= 0], rng),
               "episodes": describe([o.episodes for o in group if o.episodes >= 0], rng)}
        base = _scratch(condition)
        if base and (world, base, n) in groups and steps:
            ref = [o.steps for o in sorted(groups[(world, base, n)], key=lambda o: o.trial)]
            row["vs_scratch"] = ratio_ci(steps, ref, rng)
        if group[0].experiment == "shift" and steps:
            row["vs_a"] = ratio_ci(steps, [o.steps_a for o in group if o.steps_a >= 0], rng)
            records = [o.correct for o in group if o.correct is not None and shift_after]
            if records:
                row["right_before"] = describe([r[:shift_after].mean() for r in records], rng)
                row["right_end"] = describe([r[-shift_after:].mean() for r in records], rng)
        rows.append(row)
    return {"groups": rows}


def _order(condition: str) -> tuple:
    """Learner, then from scratch, the carried conditions, the count windows by size."""
    family = condition.split("_")[0]
    rank = {"t": 0, "q": 1, "dyna": 2}.get(family, 3)
    head, _, window = condition.rpartition("_w")
    if head and window.isdigit():
        return (rank, 3, int(window))
    kinds = (family, f"{family}_scratch", f"{family}_carry_t", f"{family}_carry_all",
             f"{family}_carry")
    return (rank, kinds.index(condition) if condition in kinds else 4, 0)


def curves(outcomes: list[Outcome], shift_after: int) -> dict:
    """Shift: per (condition, actions), the mean share of check states right over episodes
    from ``shift_after`` before the shift on, with a 95% interval over trials (normal
    approximation of the mean); a trial's record is held at its last value after it ends."""
    by: dict[tuple, list[np.ndarray]] = defaultdict(list)
    for o in outcomes:
        if o.correct is not None and o.correct.size:
            by[(o.condition, o.n_actions)].append(o.correct)
    found = {}
    for key, records in sorted(by.items(), key=lambda kv: (kv[0][1], _order(kv[0][0]))):
        length = max(r.size for r in records)
        held = np.array([np.concatenate([r, np.full(length - r.size, r[-1])])
                         for r in records], dtype=float)
        mean = held.mean(axis=0)
        half = (1.96 * held.std(axis=0, ddof=1) / np.sqrt(len(records))
                if len(records) > 1 else np.zeros(length))
        found[key] = {"x": np.arange(length) - shift_after + 1, "mean": mean,
                      "lo": np.clip(mean - half, 0, 1), "hi": np.clip(mean + half, 0, 1),
                      "trials": len(records)}
    return found


def sampled(found: dict, linear: int = 1000, points: int = 1000) -> dict[str, np.ndarray]:
    """The curves of ``curves`` for ``curves.npz``: every episode up to ``linear`` after the
    shift, then ``points`` log-spaced ones; arrays ``<condition>_<actions>_{x,mean,lo,hi}``."""
    out = {}
    for (condition, n), c in found.items():
        x = c["x"]
        late = np.flatnonzero(x > linear)
        keep = np.flatnonzero(x <= linear)
        if late.size:
            picks = np.unique(np.geomspace(late[0] + 1, late[-1] + 1, points).astype(int) - 1)
            keep = np.concatenate([keep, picks])
        for name in ("x", "mean", "lo", "hi"):
            out[f"{condition}_{n}_{name}"] = np.asarray(c[name][keep],
                                                        dtype=np.int64 if name == "x"
                                                        else np.float32)
    return out


def _stat(d: dict) -> str:
    if not d.get("n"):
        return "-"
    lo, hi = d["ci95"]
    return (f"{fmt(d['mean'])} +- {fmt(d['sd'])} (median {fmt(d['median'])}; "
            f"95% CI {fmt(lo)} to {fmt(hi)})")


def _ratio(row: dict, key: str = "vs_scratch") -> str:
    r = row.get(key)
    if not r:
        return "-"
    return f"{r['ratio']:.3f} ({r['ci95'][0]:.3f} to {r['ci95'][1]:.3f})"


def _share(d: dict | None) -> str:
    return f"{d['mean']:.3f}" if d and d.get("n") else "-"


def table(summary: dict, world: str, experiment: str) -> list[str]:
    """The markdown table of one world."""
    if experiment == "transfer":
        lines = ["| condition | actions | trials | converged | steps to convergence in B | "
                 "vs from scratch (95% CI) |", "|---|---|---|---|---|---|"]
    else:
        lines = ["| learner | actions | trials | re-converged | steps from the shift to "
                 "re-convergence | steps to convergence in A | shift / A (95% CI) | "
                 "share right before the shift / at the end |",
                 "|---|---|---|---|---|---|---|---|"]
    for row in summary["groups"]:
        if row["world"] != world:
            continue
        last = (_ratio(row) if experiment == "transfer"
                else f"{_stat(row['steps_a'])} | {_ratio(row, 'vs_a')} | "
                     f"{_share(row.get('right_before'))} / {_share(row.get('right_end'))}")
        lines.append(f"| {row['label']} | {row['n_actions']} | {row['trials']} | "
                     f"{row['converged']} | {_stat(row['steps'])} | {last} |")
    return lines


def transfer_figure(summary: dict, world: str, path) -> None:
    """Mean steps to convergence in B with 95% CIs, per condition, one panel per actions."""
    rows = [r for r in summary["groups"] if r["world"] == world and r["steps"].get("n")]
    counts = sorted({r["n_actions"] for r in rows})
    fig, axes = plt.subplots(1, len(counts), figsize=(4.2 * len(counts), 4.6), squeeze=False)
    for ax, n in zip(axes[0], counts):
        mine = [r for r in rows if r["n_actions"] == n]
        for i, r in enumerate(mine):
            d = r["steps"]
            lo, hi = d["ci95"]
            ax.bar(i, d["mean"], color=COLORS.get(r["algorithm"], "gray"),
                   alpha=0.45 if r["condition"].endswith("scratch") else 0.9)
            ax.errorbar(i, d["mean"], yerr=[[d["mean"] - lo], [hi - d["mean"]]],
                        color="black", capsize=3)
        ax.set_xticks(range(len(mine)))
        ax.set_xticklabels([r["condition"] for r in mine], rotation=60, ha="right",
                           fontsize=7)
        ax.set_yscale("log")
        ax.set_title(f"{n} actions")
        ax.set_ylabel("steps to convergence in B (mean, 95% CI)")
    fig.suptitle(f"Carried to world B ({world}); pale bars: from scratch")
    save(fig, path)


def shift_figure(found: dict, n_actions: int, path) -> None:
    """The share of check states right over episodes around the shift, mean and 95%
    interval over trials, one line per learner; the shift marked. A trial's record ends
    ``shift_after`` episodes after it re-converged and is held at its last value after."""
    fig, ax = plt.subplots(figsize=(8, 4.4))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, ((condition, n), c) in enumerate(
            (k, v) for k, v in found.items() if k[1] == n_actions):
        color = colors[i % len(colors)]
        ax.plot(c["x"], c["mean"], color=color, lw=1.2,
                label=f"{label(condition)} ({c['trials']} trials)")
        ax.fill_between(c["x"], c["lo"], c["hi"], color=color, alpha=0.2, lw=0)
    ax.axvline(0.5, color="black", ls="--", lw=1)
    ax.text(0.5, 0.5, " shift", transform=ax.get_xaxis_transform(), fontsize=8)
    ax.set_xscale("symlog", linthresh=100)
    shown = [c for (_, n), c in found.items() if n == n_actions]
    if shown:
        ax.set_xlim(min(c["x"][0] for c in shown), max(c["x"][-1] for c in shown))
    ax.set_xlabel("episodes since the world shifted (log scale past 100)")
    ax.set_ylabel("share of check states with an optimal greedy choice")
    ax.set_ylim(-0.02, 1.05)
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title(f"Actions permuted under a converged learner, {n_actions} actions")
    save(fig, path)


COLUMNS = ("experiment", "world", "condition", "algorithm", "n_actions", "trial", "seed_a",
           "seed_b", "shift_seed", "steps_a", "steps", "episodes", "converged", "seconds")


def render(summary: dict, setup, pictures: list[tuple[str, str]]) -> str:
    """REPORT.md of one experiment."""
    transfer = setup.experiment == "transfer"
    title = ("# T-values carried to a changed world (the report's section 7)" if transfer
             else "# The world shifts under a converged learner (the report's section 7)")
    lines = [title, "",
             f"Command: `{summary['command']}`  ",
             f"Wall time: {summary['wall_seconds']:.1f} s with {summary['workers']} worker "
             f"processes on {summary['machine']['processor']} "
             f"({summary['machine']['cpus']} cpus, {summary['machine']['platform']}).  ",
             f"Base seed {setup.base_seed}; step budget {setup.max_steps:,} a run; "
             "hyperparameters the report's (alpha 0.5, gamma 0.85, epsilon 0.1, kappa 0.75; "
             "Dyna-Q 10 planning steps); count_window 0 (off) unless named.", ""]
    if transfer:
        lines += ["World A is the report's balance beam. Each learner learns A from scratch to "
                  "convergence, then learns world B from what it carries: `permuted`, A with "
                  "its actions permuted (a seeded permutation, seed trial + 1, that moves a*); "
                  f"`unskilled`, the unskilled actions succeed on the beam with probability "
                  f"{setup.unskilled_success} instead of 1/2 (the optimal policy is the same). "
                  "Steps count from the start in B to the end of the first episode after "
                  "which the greedy policy is optimal in B; a run that spends its budget "
                  "counts at the budget. `vs from scratch`: mean steps over the same learner's "
                  "from-scratch mean in B, bootstrap 95% CI.", ""]
        names = setup.worlds
    else:
        lines += [f"World A is the report's balance beam. The learner converges in A, goes on "
                  f"{setup.shift_after} episodes, then A's actions are permuted (seed trial + "
                  "1, a* moves) with the learner's tables and generator as they are, and the "
                  "run goes on until the policy is optimal in the new world (and "
                  f"{setup.shift_after} episodes more, for the figure). `shift / A`: mean "
                  "steps to re-converge over mean steps to converge in A, bootstrap 95% CI. "
                  "`share right`: the mean share of check states with an optimal greedy "
                  f"choice over the {setup.shift_after} episodes before the shift and the last "
                  f"{setup.shift_after} of the run (1.000: the converged policy held).", ""]
        names = ("permuted",)
    for world in names:
        lines += [f"## {world}", ""] + table(summary, world, setup.experiment) + [""]
    for caption, name in pictures:
        lines += [f"## {caption}", "", f"![{caption}]({name})", ""]
    lines += ["Definitions: mean +- sd (median; bootstrap 95% CI of the mean) over trials. "
              "Check states and optimal actions are each world's own (`models.reference`). "
              "Seeds of every run are in trials.csv.", ""]
    return "\n".join(lines)


def run_experiment(args, command: str) -> int:
    """``scripts/reproduce --experiment transfer|shift``: run, write trials.csv,
    summary.json, REPORT.md and the figures into ``args.out``."""
    import json
    import time

    from ..storage import atomic_write, write_text
    from . import changes
    from .reproduce import PARTIAL, _machine, as_they_finish, csv_text

    setup = changes.Setup(
        experiment=args.experiment, base_seed=args.seed, max_steps=args.max_steps,
        count_windows=tuple(args.count_windows), unskilled_success=args.unskilled_success,
        shift_after=args.shift_after, worlds=tuple(args.worlds))
    jobs = changes.plan(args.algorithms, args.actions, args.trials)
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"{args.experiment}: {len(jobs)} trials (learners {','.join(args.algorithms)}, "
          f"actions {','.join(map(str, args.actions))}, {args.trials} each), {args.workers} "
          f"workers, output {args.out}/", flush=True)
    started = time.perf_counter()
    outcomes: list[Outcome] = as_they_finish(
        args.out, COLUMNS, len(jobs), lambda bar: changes.run_all(jobs, setup, args.workers),
        lambda o: f"last {o.algorithm}/{o.n_actions}: {o.condition} {o.steps:,} steps")
    wall = time.perf_counter() - started
    outcomes.sort(key=lambda o: (o.world, o.n_actions, _order(o.condition), o.trial))
    write_text(args.out / "trials.csv", csv_text(COLUMNS, [o.row() for o in outcomes]))
    (args.out / PARTIAL).unlink()
    summary = summarise(outcomes, seed=args.seed,
                        shift_after=setup.shift_after if args.experiment == "shift" else 0)
    summary.update({"experiment": args.experiment, "command": command,
                    "wall_seconds": wall, "workers": args.workers, "machine": _machine(),
                    "setup": {k: list(v) if isinstance(v, tuple) else v
                              for k, v in setup.__dict__.items()}})
    pictures = []
    if args.experiment == "shift":
        found = curves(outcomes, setup.shift_after)
        with atomic_write(args.out / "curves.npz") as handle:
            np.savez_compressed(handle, **sampled(found))
        if not args.no_figures:
            for n in args.actions:
                pictures.append((f"Correctness around the shift, {n} actions",
                                 f"shift_{n}.png"))
                shift_figure(found, n, args.out / pictures[-1][1])
    elif not args.no_figures:
        for world in setup.worlds:
            pictures.append((f"Steps to convergence in B, {world}", f"transfer_{world}.png"))
            transfer_figure(summary, world, args.out / pictures[-1][1])
    write_text(args.out / "summary.json", json.dumps(summary, indent=1) + "\n")
    write_text(args.out / "REPORT.md", render(summary, setup, pictures))
    print(f"\nwall time {wall:.1f} s on {args.workers} workers")
    for row in summary["groups"]:
        d = row["steps"]
        print(f"  {row['world']:9} {row['n_actions']:4} {row['condition']:18} "
              f"{row['converged']}/{row['trials']} converged, steps mean "
              f"{fmt(d.get('mean'))} median {fmt(d.get('median'))}  "
              + (f"vs scratch {_ratio(row)}" if args.experiment == "transfer"
                 else f"vs A {_ratio(row, 'vs_a')}"))
    print(f"wrote {args.out}/REPORT.md, summary.json, trials.csv"
          f"{'' if args.no_figures else ' and figures'}")
    return 0
