"""Does T-learning apply to a model? ``scripts/check-mdp MODEL [--model-kwargs JSON]
[--gamma 0.85]`` (or ``python -m tlearn_core.check_mdp``).

Prints the model's size, V*(start) (expected over the start distribution), T# and, per
non-terminal state, whether the report's precision property (section 3.2.1) holds there: the
actions maximising the T# lookahead ``sum_s' P(s' | s, a) T#(s, s')`` are exactly the optimal
ones (those maximising Q*). Where it fails, Q* and the lookahead are printed side by side.
Models with more than ``--list-max`` non-terminal states print only the failures and a count.

Exit status: 0 the property holds everywhere; 1 it fails somewhere, or rewards depend on the
action (T-learning's premise: rewards R(s, s') of the transition alone; T# is then not
defined); 2 bad input (one line on stderr). T# is kept on the possible transitions only, so
models of up to ``sources.MAX_STATES`` states are checked (no n_states^2 array).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from .models import ModelError, check_precision, make_model, parse_model_kwargs
from .models.mdp import TabularMDP
from .models.solver import Precision

LIST_MAX = 64  # non-terminal states listed one by one (above: failures only)
DETAIL_MAX = 20  # failing states shown with their Q* / lookahead table
T_SHARP_MAX = 40  # T# entries printed one by one (above: a summary)
CONFLICTS_MAX = 10  # reward conflicts printed


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit status 2
        self.exit(2, f"check-mdp: {message}\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="check-mdp", description=__doc__.split("\n\n")[1],
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("model", help="a model reference: balance_beam, two_path, "
                   "two_path_no_a_star, gymnasium:<id>, a .json/.npz file, package.module:function")
    p.add_argument("--model-kwargs", default="{}", metavar="JSON",
                   help="the model's arguments as a JSON object, e.g. '{\"n\": 50}'")
    p.add_argument("--gamma", type=float, default=0.85, help="discount factor (default 0.85)")
    p.add_argument("--list-max", type=int, default=LIST_MAX, metavar="N",
                   help=f"list every state when at most N are non-terminal (default {LIST_MAX})")
    return p


def _name(mdp: TabularMDP, s: int) -> str:
    label = mdp.state_labels[s - 1]
    return f"{s} [{label}]" if label != str(s) else str(s)


def _ranges(actions) -> str:
    """The numbers as runs: ``0, 2-5, 9``."""
    actions = sorted(int(a) for a in actions)
    if not actions:
        return "none"
    runs, lo, prev = [], actions[0], actions[0]
    for a in actions[1:] + [None]:
        if a is not None and a == prev + 1:
            prev = a
            continue
        runs.append(str(lo) if lo == prev else f"{lo}-{prev}")
        lo = prev = a
    return ", ".join(runs)


def _value(x: float) -> str:
    return f"{x:.6g}"


def _detail(mdp: TabularMDP, p: Precision, s: int, out) -> None:
    """Q* and the T# lookahead per action at ``s``, runs of equal rows merged."""
    q, look = p.q_star[s], p.lookahead[s]
    opt, greedy = p.optimal[s], p.t_greedy[s]
    print(f"      {'actions':<12} {'Q*':>12} {'T# lookahead':>14}", file=out)
    a = 0
    while a < mdp.n_actions:
        b = a
        while (b + 1 < mdp.n_actions and np.isclose(q[b + 1], q[a])
               and np.isclose(look[b + 1], look[a])
               and opt[b + 1] == opt[a] and greedy[b + 1] == greedy[a]):
            b += 1
        tags = ", ".join(t for t, on in (("optimal", opt[a]), ("T#-greedy", greedy[a])) if on)
        print(f"      {_ranges(range(a, b + 1)):<12} {_value(q[a]):>12} {_value(look[a]):>14}"
              f"   {tags}", file=out)
        a = b + 1


def report(mdp: TabularMDP, gamma: float, list_max: int = LIST_MAX, out=None,
           model_kwargs: dict | None = None) -> int:
    """Print the check of ``mdp`` to ``out`` (default stdout); returns the exit status (0
    holds, 1 fails)."""
    out = out if out is not None else sys.stdout
    p = check_precision(mdp, gamma)
    t = mdp.table
    nonterminal = [s for s in mdp.states if not mdp.is_terminal(s)]
    kwargs = f" {json.dumps(model_kwargs)}" if model_kwargs else ""
    print(f"model: {mdp.source or mdp.name}{kwargs} (name {mdp.name})", file=out)
    print(f"size: {mdp.n_states} states ({len(mdp.terminal_states)} terminal), {mdp.n_actions} "
          f"actions, at most {int(t.n_out.max())} outcome(s) per action and "
          f"{mdp.max_successors} successor(s) per state", file=out)
    if mdp.start_certain:
        print(f"start: state {_name(mdp, mdp.start_state)}", file=out)
    else:
        print(f"start: a distribution over {len(mdp.start_states)} states", file=out)
    print(f"time limit: {mdp.max_episode_steps or 'none'}"
          f"{' steps' if mdp.max_episode_steps else ''}", file=out)
    v_start = float(np.dot(mdp.start_probabilities, p.v_star[mdp.start_states]))
    print(f"gamma: {gamma:g}", file=out)
    print(f"V*(start): {_value(v_start)}"
          f"{'' if mdp.start_certain else ' (expected over the start distribution)'}", file=out)
    src, dst = p.transitions
    if p.t_sharp is None:
        print(f"T#: not defined: rewards depend on the action at {len(p.reward_conflicts)} "
              "transition(s) s -> s' (T-learning needs rewards R(s, s') of the transition "
              "alone):", file=out)
        for s, s2, rewards in p.reward_conflicts[:CONFLICTS_MAX]:
            print(f"  {_name(mdp, s)} -> {_name(mdp, s2)}: rewards "
                  f"{', '.join(_value(r) for r in rewards)}", file=out)
        if len(p.reward_conflicts) > CONFLICTS_MAX:
            print(f"  ... and {len(p.reward_conflicts) - CONFLICTS_MAX} more", file=out)
        print(f"result: T-learning's premise fails ({p.reason}); the precision property is not "
              "defined", file=out)
        return 1
    if src.size <= T_SHARP_MAX:
        print(f"T#: {src.size} possible transitions s -> s'", file=out)
        for s, s2, v in zip(src.tolist(), dst.tolist(), p.t_sharp.tolist()):
            print(f"  T#({_name(mdp, s)}, {_name(mdp, s2)}) = {_value(v)}", file=out)
    else:
        print(f"T#: {src.size} possible transitions s -> s', from {_value(p.t_sharp.min())} to "
              f"{_value(p.t_sharp.max())}", file=out)
    print("precision property (report section 3.2.1: the actions maximising the T# lookahead "
          "sum_s' P(s'|s,a) T#(s,s') are exactly the optimal ones):", file=out)
    every = len(nonterminal) <= list_max
    failures = set(p.failures)
    shown = 0
    for s in nonterminal:
        opt = np.flatnonzero(p.optimal[s])
        if s not in failures:
            if every:
                print(f"  state {_name(mdp, s)}: holds (optimal actions: {_ranges(opt)})",
                      file=out)
            continue
        greedy = np.flatnonzero(p.t_greedy[s])
        print(f"  state {_name(mdp, s)}: FAILS (optimal actions: {_ranges(opt)}; T#-greedy: "
              f"{_ranges(greedy)})", file=out)
        if shown < DETAIL_MAX:
            _detail(mdp, p, s, out)
        shown += 1
    if not every:
        print(f"  ({len(nonterminal) - len(failures)} states where it holds not listed)",
              file=out)
    if failures:
        print(f"result: fails at {len(failures)} of {len(nonterminal)} non-terminal states: "
              f"{_ranges(sorted(failures))}", file=out)
        return 1
    print(f"result: holds at all {len(nonterminal)} non-terminal states", file=out)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if not 0.0 <= args.gamma <= 1.0:
        print(f"check-mdp: --gamma must be in [0, 1], got {args.gamma}", file=sys.stderr)
        return 2
    try:
        kwargs = parse_model_kwargs(args.model_kwargs)
        mdp = make_model(args.model, kwargs)
    except ModelError as err:
        print(f"check-mdp: {err}", file=sys.stderr)
        return 2
    try:
        return report(mdp, args.gamma, args.list_max, model_kwargs=kwargs)
    except RuntimeError as err:  # value iteration did not converge (gamma = 1, a cycle)
        print(f"check-mdp: {' '.join(str(err).split())}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    try:
        sys.exit(main())
    except BrokenPipeError:  # e.g. piped into head
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        sys.exit(1)
