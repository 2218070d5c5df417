"""``scripts/reproduce --suite toy_text``: the same trials on Gymnasium's toy_text models, and
one table of the results beside what check-mdp says of each model. No ROS in here.

Each model runs as ``scripts/reproduce --model M --model-kwargs J`` into a folder of its own
under ``--out`` (its REPORT.md, trials.csv, summary.json, figures); ``TABLE.md`` and
``table.json`` beside them gather steps to convergence and the final greedy return per
algorithm, with 95% bootstrap confidence intervals.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..models import make_model, solve
from ..storage import write_text
from .figures import NAMES

#: The toy_text models of issue #16, by the folder each writes into.
TOY_TEXT = {
    "frozenlake_4x4": ("gymnasium:FrozenLake-v1", {"map_name": "4x4", "is_slippery": False}),
    "frozenlake_4x4_slippery": ("gymnasium:FrozenLake-v1",
                                {"map_name": "4x4", "is_slippery": True}),
    "frozenlake_8x8": ("gymnasium:FrozenLake-v1", {"map_name": "8x8", "is_slippery": False}),
    "frozenlake_8x8_slippery": ("gymnasium:FrozenLake-v1",
                                {"map_name": "8x8", "is_slippery": True}),
    "cliffwalking": ("gymnasium:CliffWalking-v1", {}),
    "taxi": ("gymnasium:Taxi-v4", {}),
}
SUITES = {"toy_text": TOY_TEXT}


def verdict(mdp, gamma: float) -> str:
    """What check-mdp says of ``mdp``, in a few words."""
    solution = solve(mdp, gamma=gamma)
    conflicts = getattr(solution, "reward_conflicts", ())
    if conflicts:
        return (f"fails: rewards depend on the action at {len(conflicts)} transition"
                f"{'s' if len(conflicts) != 1 else ''}")
    if solution.precision:
        return "holds"
    failures = solution.precision_failures
    shown = ", ".join(map(str, failures[:4])) + (", ..." if len(failures) > 4 else "")
    return f"fails at {len(failures)} state{'s' if len(failures) != 1 else ''} ({shown})"


def _cell(d: dict, digits: str) -> str:
    if not d or not d.get("n"):
        return "-"
    lo, hi = d["ci95"]
    return f"{d['mean']:{digits}} ({lo:{digits}} to {hi:{digits}})"


def table(rows: list[dict]) -> str:
    """TABLE.md from the rows ``run`` gathers."""
    algorithms = [a for a in NAMES if any(a in r["groups"] for r in rows)]
    lines = ["# T-learning and the baselines on Gymnasium's toy_text models", "",
             "Each cell: mean over the trials with its 95% bootstrap confidence interval; "
             "`conv.` is how many trials converged within the step budget (a trial that did "
             "not counts its whole budget in the steps). The final greedy return is the "
             "expected undiscounted return of one episode under the final greedy policy, "
             "computed on the model within its step limit. `precision property` is what "
             "`scripts/check-mdp` says of the model.", ""]
    head = "| model | precision property | " + " | ".join(
        f"{NAMES[a]}: steps (conv.) | {NAMES[a]}: return" for a in algorithms) + " |"
    lines += [head, "|" + "---|" * (2 + 2 * len(algorithms))]
    for r in rows:
        cells = [f"`{r['model']}` {json.dumps(r['model_kwargs'], sort_keys=True)}", r["verdict"]]
        for a in algorithms:
            g = r["groups"].get(a)
            if g is None:
                cells += ["-", "-"]
                continue
            cells.append(f"{_cell(g['steps'], ',.0f')} ({g['converged']}/{g['trials']})")
            cells.append(_cell(g.get("final_return"), ',.3f'))
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Per model: its folder's REPORT.md (every statistic, the figures) and "
              "trials.csv (every trial, with its seed).", ""]
    return "\n".join(lines)


def run(suite: str, out: Path, forwarded: list[str], run_one) -> int:
    """Run ``run_one(argv)`` (``reproduce.main``) for each model of ``suite``, then write the
    table. ``forwarded``: the other options, passed on to each run."""
    rows = []
    status = 0
    for folder, (model, kwargs) in SUITES[suite].items():
        target = out / folder
        code = run_one(["--model", model, "--model-kwargs", json.dumps(kwargs),
                        "--out", str(target), *forwarded])
        if code not in (0, 1):
            return code
        status = max(status, code)
        summary = json.loads((target / "summary.json").read_text())
        gamma = next(iter(summary["configs"].values())).get("gamma", 0.85)
        rows.append({"model": model, "model_kwargs": kwargs, "folder": folder,
                     "verdict": verdict(make_model(model, kwargs), gamma),
                     "groups": {g["algorithm"]: g for g in summary["groups"]}})
    write_text(out / "table.json", json.dumps(rows, indent=2) + "\n")
    write_text(out / "TABLE.md", table(rows))
    print(f"wrote {out}/TABLE.md and table.json")
    return status
