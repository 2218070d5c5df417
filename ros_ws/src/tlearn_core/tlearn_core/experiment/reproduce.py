"""``scripts/reproduce``: the report's balance-beam experiment, or the same trials on any
model (``--model``: a built-in, ``gymnasium:<id>``, a P-table file, ``package.module:function``),
in parallel.

Writes into ``--out``: ``trials.csv`` (one row per trial), ``summary.json``, ``REPORT.md``
(our numbers beside the report's), ``visits.npz`` (per-window visit counts behind the
behaviour figure) and the PNG figures. Rows are also appended to ``trials.partial.csv`` as
trials finish, so an interrupted run keeps what it measured.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..models import ModelError, parse_model_kwargs
from ..models.sources import add_model_arguments
from ..signals import SignalEnd
from ..storage import atomic_write, write_text
from ..trial import ALGORITHMS, CONFIGS, TrialResult
from . import figures
from .report import render
from .runner import SIZED_BY_ACTIONS, plan, run_all
from . import suite
from .suite import SUITES
from .summary import summarise

SWEEP = (3, 5, 9, 17, 33, 65, 129, 257)
VISIT_STATES = (2, 3, 16)
COLUMNS = ("model", "algorithm", "n_actions", "trial", "seed", "steps", "episodes",
           "shift_episode", "converged", "final_return", "seconds")


def _int_list(text: str) -> list[int]:
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated whole numbers, got {text!r}")
    if not values:
        raise argparse.ArgumentTypeError("expected at least one number")
    return values


def _algorithms(text: str) -> list[str]:
    names = [x.strip() for x in text.split(",") if x.strip()]
    bad = [n for n in names if n not in ALGORITHMS]
    if bad or not names:
        raise argparse.ArgumentTypeError(
            f"unknown algorithm(s) {bad or text!r}; allowed: {', '.join(ALGORITHMS)}")
    return names


def build_configs(settings: list[str]) -> dict[str, object]:
    """``ALG.FIELD=VALUE`` settings on top of each config's defaults (validated there)."""
    changes: dict[str, dict] = {}
    for item in settings:
        try:
            key, value = item.split("=", 1)
            algorithm, name = key.split(".", 1)
        except ValueError:
            raise SystemExit(f"--set takes ALG.FIELD=VALUE, e.g. q.q_init=1.0; got {item!r}")
        if algorithm not in CONFIGS:
            raise SystemExit(f"--set {item}: unknown algorithm {algorithm!r}; "
                             f"allowed: {', '.join(CONFIGS)}")
        fields = {f.name: f for f in dataclasses.fields(CONFIGS[algorithm])}
        if name not in fields:
            raise SystemExit(f"--set {item}: {algorithm} has no {name!r}; "
                             f"allowed: {', '.join(fields)}")
        kind = type(fields[name].default)
        try:
            parsed = (value.lower() in ("1", "true", "yes")) if kind is bool else kind(value)
        except ValueError:
            raise SystemExit(f"--set {item}: {value!r} is not a {kind.__name__}")
        changes.setdefault(algorithm, {})[name] = parsed
    try:
        return {a: CONFIGS[a](**kw) for a, kw in changes.items()}
    except ValueError as err:
        raise SystemExit(f"--set: {err}")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="scripts/reproduce", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    add_model_arguments(p)
    p.add_argument("--suite", choices=sorted(SUITES),
                   help="run every model of a suite (toy_text: FrozenLake 4x4 and 8x8, "
                        "slippery and not, CliffWalking, Taxi), each into a folder of --out, "
                        "and write TABLE.md of them all")
    p.add_argument("--actions", type=_int_list, default=None,
                   help="for balance_beam and two_path: numbers of actions 2n+1, comma "
                        "separated (default 101)")
    p.add_argument("--sweep", action="store_true",
                   help=f"add the sweep {','.join(map(str, SWEEP))} to --actions")
    p.add_argument("--trials", type=int, default=50, help="trials per algorithm and size")
    p.add_argument("--algorithms", type=_algorithms, default=["t", "q"],
                   help=f"comma separated, of {', '.join(ALGORITHMS)} (default t,q)")
    p.add_argument("--out", type=Path, default=Path("results/reproduce"),
                   help="output folder (created)")
    p.add_argument("--seed", type=int, default=0, help="base seed of every trial's seed")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help="worker processes (default: every core)")
    p.add_argument("--max-steps", type=int, default=20_000_000,
                   help="step budget of a trial; a trial that spends it is not converged")
    p.add_argument("--window", type=int, default=100,
                   help="episodes per window of the behaviour figure")
    p.add_argument("--set", action="append", default=[], metavar="ALG.FIELD=VALUE",
                   help="change a hyperparameter, e.g. --set q.q_init=1 --set t.kappa=0.5")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--over-ros", action="store_true",
                   help="run the trials through the real nodes: per group one env_node "
                        "batch:=TRIALS and one learner node batch:=TRIALS (t and q only)")
    p.add_argument("--executor", default="single", choices=("single", "events"),
                   help="with --over-ros: the executor the nodes spin with")
    p.add_argument("--check", action="store_true",
                   help="exit with status 1 if a target of the report is missed")
    e = p.add_argument_group(
        "skills that change (the report's section 7; docs/skills.md)",
        "--experiment transfer: learn the beam, carry the tables to a changed beam, count the "
        "steps to converge there; --experiment shift: permute the actions under a converged "
        "learner and follow its policy until it is right again. Defaults then: --actions "
        "9,33,101 (shift: 101), --trials 20, --algorithms t,q,dyna, --out "
        "results/EXPERIMENT.")
    e.add_argument("--experiment", choices=("transfer", "shift"),
                   help="run this experiment instead of the report's")
    e.add_argument("--worlds", type=_worlds, default=["permuted", "unskilled"],
                   help="transfer: the worlds B, of permuted (actions permuted) and unskilled "
                        "(the unskilled success probability changed); default both")
    e.add_argument("--unskilled-success", type=float, default=0.25, metavar="P",
                   help="the unskilled actions' success probability in world unskilled "
                        "(default 0.25; the report's beam has 0.5)")
    e.add_argument("--count-windows", type=_int_list, default=[2, 5, 20], metavar="W,...",
                   help="the count_window settings of the T conditions that forget stale "
                        "counts (default 2,5,20)")
    e.add_argument("--shift-after", type=int, default=500, metavar="EPISODES",
                   help="shift: episodes after convergence before the shift, and recorded "
                        "after re-convergence (default 500)")
    argv = list(sys.argv[1:] if argv is None else argv)
    experiment = "--experiment" in argv or any(a.startswith("--experiment=") for a in argv)
    if experiment:
        p.set_defaults(trials=20, algorithms=["t", "q", "dyna"])
    args = p.parse_args(argv)
    if args.experiment:
        return _experiment_args(p, args)
    if args.suite and (args.model != "balance_beam" or args.over_ros):
        p.error("--suite names its models: drop --model and --over-ros")
    try:
        args.model_kwargs = parse_model_kwargs(args.model_kwargs)
    except ModelError as err:
        p.error(f"--model-kwargs: {err}")
    sized = args.model in SIZED_BY_ACTIONS
    if not sized and (args.actions is not None or args.sweep):
        p.error(f"--actions and --sweep size the report's models ({', '.join(SIZED_BY_ACTIONS)});"
                f" {args.model} has its own size (give it in --model-kwargs)")
    if sized and "n" in args.model_kwargs:
        if args.actions is not None:
            p.error("give the size once: --actions or --model-kwargs '{\"n\": ...}'")
        n = args.model_kwargs.pop("n")
        args.actions = [2 * n + 1] if isinstance(n, int) and n >= 1 else [0]
    if sized and args.actions is None:
        args.actions = [101]
    if args.sweep:
        args.actions = sorted(set(args.actions) | set(SWEEP))
    for name in ("trials", "workers", "max_steps", "window"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    for n in args.actions or ():
        if n < 3 or n % 2 == 0:
            p.error(f"--actions: {args.model} has 2n + 1 actions (odd, >= 3); got {n}")
    if args.over_ros and args.model != "balance_beam":
        p.error("--over-ros runs the balance beam only; run other models in-process")
    if args.over_ros:
        bad = [a for a in args.algorithms if a not in ("t", "q")]
        if bad:
            p.error(f"--over-ros runs the t and q learner nodes only; not {','.join(bad)}")
        if args.set:
            p.error("--over-ros runs the nodes with their default parameters; drop --set")
    return args


def _worlds(text: str) -> list[str]:
    names = [x.strip() for x in text.split(",") if x.strip()]
    bad = [n for n in names if n not in ("permuted", "unskilled")]
    if bad or not names:
        raise argparse.ArgumentTypeError(
            f"unknown world(s) {bad or text!r}; allowed: permuted, unskilled")
    return names


def _experiment_args(p, args) -> argparse.Namespace:
    """The checks of ``--experiment``'s arguments (the balance beam's experiments)."""
    for flag, bad in (("--suite", args.suite), ("--over-ros", args.over_ros),
                      ("--sweep", args.sweep), ("--set", args.set), ("--check", args.check),
                      ("--model", args.model != "balance_beam"),
                      ("--model-kwargs", args.model_kwargs not in ("{}", "", None))):
        if bad:
            p.error(f"--experiment runs on the report's balance beam with the report's "
                    f"hyperparameters; drop {flag}")
    bad = [a for a in args.algorithms if a not in ("t", "q", "dyna")]
    if bad:
        p.error(f"--experiment compares t, q and dyna; not {','.join(bad)}")
    if "t" not in args.algorithms:
        p.error("--experiment is about T-learning: --algorithms must include t")
    if args.actions is None:
        args.actions = [101] if args.experiment == "shift" else [9, 33, 101]
    for n in args.actions:
        if n < 3 or n % 2 == 0:
            p.error(f"--actions: the balance beam has 2n + 1 actions (odd, >= 3); got {n}")
    for name in ("trials", "workers", "max_steps"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    if args.shift_after < 0:
        p.error("--shift-after must be >= 0")
    if not 0.0 < args.unskilled_success <= 1.0:
        p.error(f"--unskilled-success must be a probability in (0, 1], got "
                f"{args.unskilled_success}")
    if any(w < 1 for w in args.count_windows):
        p.error("--count-windows: each window must be >= 1 (count_window 0 is the "
                "conditions without forgetting, always run)")
    if args.out == Path("results/reproduce"):
        args.out = Path("results") / args.experiment
    return args


def _without_suite(argv) -> list[str]:
    """The command line without --suite and --out (a suite run passes the rest on)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    kept, skip = [], False
    for item in argv:
        if skip:
            skip = False
            continue
        if item in ("--suite", "--out"):
            skip = True
            continue
        if item.startswith(("--suite=", "--out=")):
            continue
        kept.append(item)
    return kept


#: Where rows go as trials finish (removed once trials.csv is written).
PARTIAL = "trials.partial.csv"


def csv_text(columns, rows) -> str:
    """``rows`` (dicts) as CSV text with the header ``columns`` (other keys left out)."""
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=columns, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    return out.getvalue()


def as_they_finish(out: Path, columns, total: int, batches, postfix) -> list:
    """Collect the results of ``batches(bar)`` (an iterator of lists of results, one list a
    finished trial) under a progress bar of ``total`` trials, appending each result's
    ``row()`` to ``out/trials.partial.csv`` as it comes, so an interrupted run keeps what it
    measured; ``postfix(result)`` describes the last one on the bar."""
    results = []
    with (out / PARTIAL).open("w", newline="") as handle, \
            tqdm(total=total, unit="trial", dynamic_ncols=True) as bar:
        writer = csv.DictWriter(handle, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        for batch in batches(bar):
            for result in batch:
                results.append(result)
                writer.writerow(result.row())
            handle.flush()
            if batch:
                bar.set_postfix_str(postfix(batch[-1]))
            bar.update()
    return results


def _machine() -> dict:
    return {"platform": platform.platform(), "python": platform.python_version(),
            "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count()}


def _over_ros(args, bar, run_group):
    """Each group through the nodes, one group at a time; yields its trials at its end."""

    logs = args.out / "logs"
    logs.mkdir(exist_ok=True)
    for n_actions in args.actions:
        for algorithm in args.algorithms:
            def progress(done, steps, a=algorithm, n=n_actions):
                bar.set_postfix_str(f"{a}/{n} over ROS: {done}/{args.trials} done, "
                                    f"{steps:,} steps", refresh=True)
            for result in run_group(algorithm, n_actions, args.trials, args.seed,
                                    args.max_steps, args.executor, logs=logs,
                                    on_progress=progress):
                yield [result]


def main(argv=None, run_group=None) -> int:
    """``scripts/reproduce``. ``run_group``: runs one group of trials through the ROS nodes
    (``tlearn_agent.over_ros.run_group``, which ``python -m tlearn_agent.reproduce`` passes
    in); without it ``--over-ros`` is refused.

    SIGINT or SIGTERM ends it through its ``finally`` blocks (no trial queued, no worker or
    node left running) with one line and exit status 128 + the signal's number; the trials
    finished before it are in ``trials.partial.csv``."""
    args = parse_args(argv)
    with SignalEnd() as ending:
        try:
            return _run(args, argv, run_group)
        except BaseException:  # whatever the signal's exception became
            if ending.signum is None:
                raise
    partial = args.out / PARTIAL
    kept = (f"the trials finished before it are in {partial}" if partial.exists()
            else "no trial had finished")
    print(f"\nscripts/reproduce: stopped by {ending.name}; {kept}", file=sys.stderr, flush=True)
    return ending.status


def _run(args, argv, run_group) -> int:
    if args.experiment:
        from .changes_report import run_experiment

        return run_experiment(args, "scripts/reproduce " + " ".join(
            sys.argv[1:] if argv is None else argv))
    if args.suite:
        return suite.run(args.suite, args.out, _without_suite(argv), main)
    if args.over_ros and run_group is None:
        print("--over-ros needs the ROS nodes: run scripts/reproduce (python -m "
              "tlearn_agent.reproduce), not the ROS-free tlearn_core", file=sys.stderr)
        return 2
    configs = build_configs(args.set)
    try:
        specs = plan(args.algorithms, args.actions, args.trials, args.seed, configs,
                     args.max_steps, args.window, args.model, args.model_kwargs)
    except (ModelError, ValueError) as err:
        print(f"scripts/reproduce: --model {args.model}: {err}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    args.actions = sorted({spec.n_actions for spec in specs})
    used = {a: dataclasses.asdict(configs.get(a) or CONFIGS[a]()) for a in args.algorithms}
    print(f"{len(specs)} trials of {args.model}: algorithms {','.join(args.algorithms)}, "
          f"actions {','.join(map(str, args.actions))}, {args.trials} each, {args.workers} "
          f"workers, output {args.out}/", flush=True)
    started = time.perf_counter()
    results: list[TrialResult] = as_they_finish(
        args.out, COLUMNS, len(specs),
        lambda bar: (_over_ros(args, bar, run_group) if args.over_ros
                     else ([r] for r in run_all(specs, args.workers))),
        lambda r: f"last {r.algorithm}/{r.n_actions}: {r.steps:,} steps")
    wall = time.perf_counter() - started
    results.sort(key=lambda r: (r.n_actions, list(ALGORITHMS).index(r.algorithm), r.trial))
    write_text(args.out / "trials.csv", csv_text(COLUMNS, [r.row() for r in results]))
    (args.out / PARTIAL).unlink()

    summary = summarise(results, seed=args.seed, report_model=args.model == "balance_beam")
    summary.update({
        "model": args.model, "model_kwargs": args.model_kwargs,
        "over_ros": args.over_ros, "executor": args.executor if args.over_ros else None,
        "command": "scripts/reproduce " + " ".join(sys.argv[1:] if argv is None else argv),
        "wall_seconds": wall, "workers": args.workers, "machine": _machine(),
        "configs": used, "max_steps": args.max_steps, "window": args.window,
        "base_seed": args.seed})
    write_text(args.out / "summary.json", json.dumps(summary, indent=2) + "\n")

    behaviour_actions = 101 if 101 in args.actions else max(args.actions)
    chosen = [r for r in results if r.n_actions == behaviour_actions]
    beam = args.model == "balance_beam"
    if beam:
        with atomic_write(args.out / "visits.npz") as handle:
            np.savez_compressed(handle, **{f"{r.algorithm}_{r.trial}": r.visits for r in chosen},
                                visit_states=np.array(VISIT_STATES), window=np.array(args.window))
    pictures = []
    if not args.no_figures and not beam:
        pictures.append((f"Steps to convergence and final greedy return, {args.model}",
                         "steps_and_return.png"))
        figures.steps_and_return(summary, args.out / pictures[-1][1])
        pictures.append((f"Steps per trial, {args.model}", f"steps_{behaviour_actions}.png"))
        figures.steps_distribution(chosen, args.out / pictures[-1][1])
    if not args.no_figures and beam:
        pictures.append(("Episodes to convergence and the Q/T ratio (report figure 2)",
                         "episodes_vs_actions.png"))
        figures.episodes_vs_actions(summary, args.out / pictures[-1][1])
        if not args.over_ros:  # the nodes do not count visits per window
            pictures.append((f"Behaviour during learning, {behaviour_actions} actions "
                             "(report figure 3a)", f"behaviour_{behaviour_actions}.png"))
            figures.behaviour(chosen, args.window, VISIT_STATES, args.out / pictures[-1][1])
        pictures.append(("Behaviour shift and convergence (report figure 3b)",
                         "shift_vs_actions.png"))
        figures.shift_vs_actions(summary, args.out / pictures[-1][1])
        pictures.append((f"Steps per trial, {behaviour_actions} actions",
                         f"steps_{behaviour_actions}.png"))
        figures.steps_distribution(chosen, args.out / pictures[-1][1])
    write_text(args.out / "REPORT.md", render(summary, pictures))

    print(f"\nwall time {wall:.1f} s on {args.workers} workers ({_machine()['processor']}, "
          f"{os.cpu_count()} cpus)")
    for check in summary["checks"]:
        print(f"  [{'pass' if check['passed'] else 'FAIL'}] {check['check']}: "
              f"{check['measured']}")
    print(f"wrote {args.out}/REPORT.md, summary.json, trials.csv"
          f"{'' if args.no_figures else ' and figures'}")
    if args.check and not all(c["passed"] for c in summary["checks"]):
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
