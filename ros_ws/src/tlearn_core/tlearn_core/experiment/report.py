"""REPORT.md: our numbers beside the report's, the checks, and the figures."""

from __future__ import annotations

import json

from .figures import NAMES
from .summary import REPORT


def _stat(d: dict, digits: str = ",.0f") -> str:
    if not d.get("n"):
        return "-"
    lo, hi = d["ci95"]
    return (f"{d['mean']:{digits}} +- {d['sd']:{digits}} "
            f"(median {d['median']:{digits}}; 95% CI {lo:{digits}} to {hi:{digits}})")


def render(summary: dict, pictures: list[tuple[str, str]]) -> str:
    model = summary.get("model", "balance_beam")
    if model == "balance_beam":
        lines = ["# T-learning vs Q-learning on the balance beam: our run beside the report", ""]
    else:
        kwargs = summary.get("model_kwargs") or {}
        lines = [f"# T-learning and the baselines on {model}"
                 + (f" {json.dumps(kwargs, sort_keys=True)}" if kwargs else ""), "",
                 "The report has no numbers for this model: ours alone.", ""]
    lines += [f"Command: `{summary['command']}`  ",
              f"Wall time: {summary['wall_seconds']:.1f} s with {summary['workers']} worker "
              f"processes on {summary['machine']['processor']} "
              f"({summary['machine']['cpus']} cpus, {summary['machine']['platform']}).  ",
              f"Base seed {summary['base_seed']}; step budget {summary['max_steps']:,} a trial. "
              "Hyperparameters: " + "; ".join(
                  f"{a}: " + ", ".join(f"{k}={v}" for k, v in c.items())
                  for a, c in summary["configs"].items()), ""]

    ref = REPORT["steps_101"]
    rows = {(r["algorithm"], r["n_actions"]): r for r in summary["groups"]}
    if ("t", 101) in rows or ("q", 101) in rows:
        lines += ["## 101 actions (n = 50): steps until the policy converged", "",
                  "| algorithm | trials | ours: mean +- sd | ours: median | report: mean +- sd"
                  " | ours / report |", "|---|---|---|---|---|---|"]
        for a in ("t", "q", "dyna", "td0"):
            r = rows.get((a, 101))
            if r is None:
                continue
            s = r["steps"]
            paper = ref.get(a)
            paper_txt = f"{paper['mean']:,} +- {paper['sd']:,}" if paper else "not reported"
            vs = f"{s['mean'] / paper['mean']:.2f}" if paper else "-"
            lines.append(f"| {NAMES[a]} | {r['trials']} | {s['mean']:,.0f} +- {s['sd']:,.0f} "
                         f"| {s['median']:,.0f} | {paper_txt} | {vs} |")
        if ("t", 101) in rows and ("q", 101) in rows:
            speed = rows[("q", 101)]["steps"]["mean"] / rows[("t", 101)]["steps"]["mean"]
            lines += ["", f"Speed-up Q/T in steps: ours {speed:.1f}, "
                          f"report {REPORT['speedup_101']}."]
        lines.append("")

    lines += ["## Every group", "",
              "| algorithm | actions | trials | converged | steps | episodes "
              "| behaviour-shift episode | final greedy return |",
              "|---|---|---|---|---|---|---|---|"]
    for r in summary["groups"]:
        lines.append(f"| {NAMES[r['algorithm']]} | {r['n_actions']} | {r['trials']} "
                     f"| {r['converged']} | {_stat(r['steps'])} | {_stat(r['episodes'])} "
                     f"| {_stat(r['shift_episode'])} "
                     f"| {_stat(r.get('final_return', {}), ',.3f')} |")
    lines.append("")
    if summary["q_over_t"] and model == "balance_beam":
        lines += ["## Q/T ratio of episodes to convergence (report figure 2)", "",
                  "| actions | Q/T episodes (95% CI) | Q/T steps (95% CI) |", "|---|---|---|"]
        for r in summary["q_over_t"]:
            e, s = r["episodes"], r["steps"]
            lines.append(f"| {r['n_actions']} | {e['ratio']:.2f} ({e['ci95'][0]:.2f} to "
                         f"{e['ci95'][1]:.2f}) | {s['ratio']:.2f} ({s['ci95'][0]:.2f} to "
                         f"{s['ci95'][1]:.2f}) |")
        g = summary["ratio_growth"]
        if g:
            lines += ["", f"Growth of the ratio per doubling of the actions (least-squares fit "
                          f"of log2 ratio on log2 actions): ours x{g['factor_per_doubling']:.2f}, "
                          f"report x{REPORT['ratio_growth_per_doubling']}."]
        lines.append("")
    heading = "## Checks against the report" if model == "balance_beam" else "## Checks"
    lines += [heading, "", "| check | measured | result |", "|---|---|---|"]
    for c in summary["checks"]:
        lines.append(f"| {c['check']} | {c['measured']} | "
                     f"{'pass' if c['passed'] else '**FAIL**'} |")
    lines += ["", "Definitions: a trial ends at the end of the first episode after which the "
              "greedy policy (no exploration) is optimal in every state that matters: the "
              "states an optimal policy reaches from the start, where not all actions are "
              "optimal. On the balance beam: at state 1 every tied-best action leads to 3 for "
              "sure, at 3, 5, ..., 13 the tied-best set is {a*}. `steps` counts the actions "
              "executed until then. The final greedy return is the expected undiscounted "
              "return of an episode under the final greedy policy (ties taken uniformly), "
              "computed on the model, cut at the model's step limit. The "
              "behaviour-shift episode is the first after which T(1,3) > T(1,2) (for Q: the "
              "best 1->3 action value above the best 1->2 one). The report's figure-3a trial "
              f"shifted after about {REPORT['t_shift_episode_typical_101']:,} episodes; its "
              "text says about "
              f"{REPORT['t_shift_episodes_large_action_spaces']:,} regardless of the actions.",
              ""]
    for title, name in pictures:
        lines += [f"## {title}", "", f"![{title}]({name})", ""]
    return "\n".join(lines)



