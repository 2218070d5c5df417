"""P tables in files: ``.json`` (Gymnasium's toy_text layout) and ``.npz`` (dense arrays).

The formats, exactly (docs/models.md shows them with an example, config/models/corridor.json):

JSON, an object with the keys
    ``"P"`` (required): ``{"<state>": {"<action>": [[prob, next_state, reward, terminated],
        ...]}}``. States are numbered 1 .. n_states (n_states = the number of rows; every state
        has a row), actions 0 .. n_actions - 1 in every row (a row may also be a list, indexed
        by action). A terminal state's row may be ``{}``; whatever it holds, it is replaced by
        self-loops. Outcomes of probability 0 are dropped, repeated ones merged.
    ``"start"`` (required): a state number, or ``{"<state>": probability, ...}``.
    ``"labels"``: a list of n_states texts (default: the state numbers).
    ``"name"``: the model's name (default: the file name without its suffix).
    ``"max_episode_steps"``: a whole number >= 1, or null (no time limit; the default).

NPZ (``np.savez``; loaded with ``allow_pickle=False``), array index i is state i + 1:
    ``P`` (required): float, (n_states, n_actions, n_states): P[i, a, j] = the probability
        that action a in state i + 1 leads to state j + 1.
    ``start`` (required): float, (n_states,): the start probabilities.
    ``R``: float, (n_states, n_actions, n_states) or (n_states, n_states): the reward of each
        transition (default 0).
    ``terminal``: bool, (n_states,): the terminal states (default none); their rows in P are
        ignored.
    ``labels``: str, (n_states,). ``name``: str, (). ``max_episode_steps``: int, () (0: none).

Terminal states (both formats): ``terminated`` says whether entering a state ends the
episode; a state is terminal if every transition into it from the states reachable from the
start is ``terminated`` (one that is entered both ways is refused). States not reachable from
the start are terminal if their row is empty or everything entering them says terminated; the
flags of their transitions are made to agree. Every problem is refused with one line naming
the state and action (``ModelError``).
"""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path

import numpy as np

from .mdp import TabularMDP
from .sources import MAX_STATES, ModelError, check_size, finite_number

JSON_KEYS = ("P", "start", "labels", "name", "max_episode_steps")
NPZ_KEYS = ("P", "start", "R", "terminal", "labels", "name", "max_episode_steps")
PROB_TOLERANCE = 1e-9  # |sum of an action's probabilities - 1| allowed


def _default_where(s: int, a: int) -> str:
    return f"P[{s}][{a}]"


def table_to_mdp(name: str, P: dict, start, *, labels=(), max_episode_steps=None, rng=None,
                 where=_default_where, start_word: str = "start") -> TabularMDP:
    """A ``TabularMDP`` from a 1-based table ``P = {s: {a: [(prob, s2, reward, terminated)]}}``
    with a row for every state 1 .. len(P) (a terminal state's row may be empty), applying the
    rules of this module's docstring (terminal states, self-loops, merged outcomes).
    ``where(s, a)`` names an action's row in messages."""
    n = len(P)
    if n == 0:
        raise ModelError(f"{name}: P has no states")
    check_size(name, n, 1)
    if sorted(P) != list(range(1, n + 1)):
        missing = sorted(set(range(1, n + 1)) - set(P))
        raise ModelError(f"{name}: P must have a row for every state 1..{n} (a terminal "
                         f"state's row may be empty); state {missing[0]} has none")
    n_actions = next((len(row) for row in P.values() if row), 0)
    if n_actions == 0:
        raise ModelError(f"{name}: every row of P is empty")
    check_size(name, n, n_actions)
    rows: dict[int, dict[int, list]] = {}
    width = 1
    for s in range(1, n + 1):
        row = P[s]
        if not row:
            rows[s] = {}
            continue
        if sorted(row) != list(range(n_actions)):
            raise ModelError(f"{name}: state {s} must have actions 0..{n_actions - 1} like the "
                             f"others, got {sorted(row)}")
        rows[s] = {}
        for a in range(n_actions):
            merged: dict[tuple, float] = {}
            total = 0.0
            for prob, s2, reward, terminated in row[a]:
                if not finite_number(prob) or not 0.0 <= prob <= 1.0:
                    raise ModelError(f"{name}: {where(s, a)} has probability {prob!r}; "
                                     "allowed: 0 <= p <= 1")
                if isinstance(s2, bool) or not isinstance(s2, (int, np.integer)) \
                        or not 1 <= s2 <= n:
                    raise ModelError(f"{name}: {where(s, a)} leads to state {s2!r}; "
                                     f"allowed: 1..{n}")
                if not finite_number(reward):
                    raise ModelError(f"{name}: {where(s, a)} has reward {reward!r}; allowed: "
                                     "a finite number")
                if not isinstance(terminated, (bool, np.bool_)):
                    raise ModelError(f"{name}: {where(s, a)} has terminated={terminated!r}; "
                                     "allowed: true or false")
                total += float(prob)
                if prob > 0.0:
                    key = (int(s2), float(reward), bool(terminated))
                    merged[key] = merged.get(key, 0.0) + float(prob)
            if abs(total - 1.0) > PROB_TOLERANCE:
                raise ModelError(f"{name}: the probabilities of {where(s, a)} sum to {total:.12g}"
                                 ", not 1")
            rows[s][a] = [(p, s2, r, t) for (s2, r, t), p in merged.items()]
            width = max(width, len(rows[s][a]))
    check_size(name, n, n_actions, width)

    # the start distribution
    if isinstance(start, dict):
        start = {int(s): float(p) for s, p in start.items() if p > 0}
        support = list(start)
    else:
        support = [start]
    for s in support:
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or not 1 <= s <= n:
            raise ModelError(f"{name}: {start_word} state {s!r} is not in 1..{n}")

    # terminal states: from the transitions out of the states reachable from the start
    entered_done: dict[int, str] = {}
    entered_alive: dict[int, str] = {s: start_word for s in support}
    stack, seen = list(support), set(support)
    while stack:
        s = stack.pop()
        if not rows[s]:
            how = (f"is a {start_word} state" if entered_alive[s] == start_word
                   else f"is reached ({entered_alive[s]}) without terminated")
            raise ModelError(f"{name}: state {s} {how} but its row of P is empty")
        for a, outcomes in rows[s].items():
            for _, s2, _, terminated in outcomes:
                book = entered_done if terminated else entered_alive
                book.setdefault(s2, where(s, a))
                if s2 in entered_done and s2 in entered_alive:
                    raise ModelError(
                        f"{name}: state {s2} is entered with terminated=true "
                        f"({entered_done[s2]}) and without ({entered_alive[s2]}); a state is "
                        "terminal for every transition into it or for none")
                if not terminated and s2 not in seen:
                    seen.add(s2)
                    stack.append(s2)
    terminal = set(entered_done)
    incoming: dict[int, set[bool]] = {}
    for s in range(1, n + 1):
        if s not in seen and s not in terminal:
            for outcomes in rows[s].values():
                for _, s2, _, t in outcomes:
                    incoming.setdefault(s2, set()).add(t)
    for s in range(1, n + 1):
        if s not in seen and s not in terminal and (not rows[s] or incoming.get(s) == {True}):
            terminal.add(s)

    table = {}
    for s in range(1, n + 1):
        if s in terminal:
            table[s] = {a: [(1.0, s, 0.0, True)] for a in range(n_actions)}
        else:
            table[s] = {a: [(p, s2, r, s2 in terminal) for p, s2, r, _ in outs]
                        for a, outs in rows[s].items()}
    if labels is not None and len(labels) not in (0, n):
        raise ModelError(f"{name}: {len(labels)} labels for {n} states")
    try:
        return TabularMDP(name=name, P=table, start_state=start,
                          terminal_states=tuple(sorted(terminal)),
                          state_labels=tuple(str(x) for x in labels or ()),
                          max_episode_steps=max_episode_steps,
                          rng=rng if rng is not None else np.random.default_rng())
    except ValueError as err:
        raise ModelError(str(err)) from None


# -- JSON -------------------------------------------------------------------------------


def _state_key(path, key) -> int:
    try:
        s = int(key)
    except (TypeError, ValueError):
        s = None
    if s is None or str(s) != str(key).strip():
        raise ModelError(f"{path}: P has a row named {key!r}; rows are named by state "
                         "numbers 1..n_states")
    if s < 1:
        raise ModelError(f"{path}: P has a row for state {s}; states are numbered from 1 "
                         "(add 1 to Gymnasium's 0-based states)")
    return s


def _json_row(path, s, row) -> dict[int, list]:
    if isinstance(row, list):
        items = list(enumerate(row))
    elif isinstance(row, dict):
        items = []
        for a, outs in row.items():
            try:
                items.append((int(a), outs))
            except ValueError:
                raise ModelError(f"{path}: state {s} has an action named {a!r}; actions are "
                                 "numbered 0..n_actions - 1") from None
    else:
        raise ModelError(f"{path}: the row of state {s} must be an object of actions, got "
                         f"{type(row).__name__}")
    out = {}
    for a, outs in items:
        if not isinstance(outs, list) or not outs:
            raise ModelError(f"{path}: P[{s}][{a}] must be a non-empty list of [probability, "
                             "next_state, reward, terminated]")
        for k, o in enumerate(outs):
            if not isinstance(o, list) or len(o) != 4:
                raise ModelError(f"{path}: outcome {k} of P[{s}][{a}] must be [probability, "
                                 f"next_state, reward, terminated], got {json.dumps(o)}")
        out[a] = [tuple(o) for o in outs]
    return out


def load_json(path: str | Path, rng=None) -> TabularMDP:
    """A ``TabularMDP`` from a ``.json`` P table (format: this module's docstring)."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ModelError(f"model file {str(path)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ModelError(f"model file {str(path)!r} cannot be read: {err}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise ModelError(f"{path}: not JSON ({err})") from None
    if not isinstance(data, dict):
        raise ModelError(f"{path}: must hold a JSON object with keys {', '.join(JSON_KEYS)}")
    unknown = [k for k in data if k not in JSON_KEYS]
    if unknown:
        raise ModelError(f"{path}: unknown key(s) {', '.join(map(repr, unknown))}; allowed: "
                         f"{', '.join(JSON_KEYS)}")
    for key in ("P", "start"):
        if key not in data:
            raise ModelError(f"{path}: has no {key!r}; required: P, start")
    raw = data["P"]
    if not isinstance(raw, dict):
        raise ModelError(f"{path}: P must be an object {{\"<state>\": {{\"<action>\": "
                         "[[probability, next_state, reward, terminated], ...]}}")
    if len(raw) > MAX_STATES:
        raise ModelError(f"{path}: {len(raw)} states is above the limit of {MAX_STATES}")
    P = {}
    for key, row in raw.items():
        s = _state_key(path, key)
        P[s] = _json_row(path, s, row)
    start = data["start"]
    if isinstance(start, dict):
        dist = {}
        for key, p in start.items():
            s = _state_key(path, key)
            if not finite_number(p) or not 0.0 <= p <= 1.0:
                raise ModelError(f"{path}: start state {s} has probability {p!r}; allowed: "
                                 "0 <= p <= 1")
            if p > 0:
                dist[s] = float(p)
        total = math.fsum(start.values())
        if abs(total - 1.0) > PROB_TOLERANCE:
            raise ModelError(f"{path}: the start probabilities sum to {total:.12g}, not 1")
        start = dist
    elif isinstance(start, bool) or not isinstance(start, int):
        raise ModelError(f"{path}: start must be a state number or {{\"<state>\": "
                         f"probability}}, got {json.dumps(start)}")
    labels = data.get("labels", [])
    if not isinstance(labels, list) or not all(isinstance(x, str) for x in labels):
        raise ModelError(f"{path}: labels must be a list of texts, one per state")
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name:
        raise ModelError(f"{path}: name must be a non-empty text")
    steps = data.get("max_episode_steps")
    if steps is not None and (isinstance(steps, bool) or not isinstance(steps, int)
                              or steps < 1):
        raise ModelError(f"{path}: max_episode_steps must be a whole number >= 1 or null, "
                         f"got {json.dumps(steps)}")
    return table_to_mdp(name, P, start, labels=labels, max_episode_steps=steps, rng=rng)


def save_json(mdp: TabularMDP, path: str | Path) -> None:
    """Write ``mdp`` as a ``.json`` P table that ``load_json`` reads back to the same model."""
    if mdp.start_certain:
        start = int(mdp.start_state)
    else:
        start = {str(s): float(p) for s, p in zip(mdp.start_states.tolist(),
                                                  mdp.start_probabilities.tolist())}
    data = {
        "name": mdp.name,
        "P": {str(s): {str(a): [[p, s2, r, t] for p, s2, r, t in outs]
                       for a, outs in row.items()} for s, row in mdp.P.items()},
        "start": start,
        "labels": list(mdp.state_labels),
        "max_episode_steps": mdp.max_episode_steps,
    }
    Path(path).write_text(json.dumps(data, indent=1) + "\n")


# -- NPZ --------------------------------------------------------------------------------


def _scalar(path, arrays, key, kind):
    if key not in arrays:
        return None
    value = arrays[key]
    if value.shape != ():
        raise ModelError(f"{path}: {key} must be a single {kind}, got shape {value.shape}")
    return value.item()


def load_npz(path: str | Path, rng=None) -> TabularMDP:
    """A ``TabularMDP`` from a ``.npz`` of dense arrays (format: this module's docstring)."""
    path = Path(path)
    if not path.exists():
        raise ModelError(f"model file {str(path)!r} does not exist")
    try:
        with np.load(path, allow_pickle=False) as npz:
            unknown = [k for k in npz.files if k not in NPZ_KEYS]
            if unknown:
                raise ModelError(f"{path}: unknown array(s) {', '.join(unknown)}; allowed: "
                                 f"{', '.join(NPZ_KEYS)}")
            arrays = {k: npz[k] for k in npz.files}
    except ModelError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile) as err:
        raise ModelError(f"{path}: not a .npz of plain arrays ({err})") from None
    for key in ("P", "start"):
        if key not in arrays:
            raise ModelError(f"{path}: has no array {key!r}; required: P, start")
    probs = arrays["P"]
    if probs.ndim != 3 or probs.shape[0] != probs.shape[2] or probs.shape[0] < 1 \
            or probs.shape[1] < 1:
        raise ModelError(f"{path}: P must have shape (n_states, n_actions, n_states), got "
                         f"{probs.shape}")
    n, n_actions, _ = probs.shape
    check_size(str(path), n, n_actions)
    if not np.issubdtype(probs.dtype, np.number) or np.issubdtype(probs.dtype, np.complexfloating):
        raise ModelError(f"{path}: P must hold real numbers, got dtype {probs.dtype}")
    probs = probs.astype(np.float64)
    rewards = arrays.get("R")
    if rewards is None:
        rewards = np.zeros_like(probs)
    elif rewards.shape == (n, n):
        rewards = np.broadcast_to(rewards[:, None, :], probs.shape)
    elif rewards.shape != probs.shape:
        raise ModelError(f"{path}: R must have shape {probs.shape} or {(n, n)}, got "
                         f"{rewards.shape}")
    terminal = arrays.get("terminal")
    if terminal is None:
        terminal = np.zeros(n, dtype=bool)
    elif terminal.shape != (n,) or terminal.dtype != np.bool_:
        raise ModelError(f"{path}: terminal must be a bool array of shape ({n},), got "
                         f"{terminal.dtype} {terminal.shape}")
    start = arrays["start"]
    if start.shape != (n,) or not np.all(np.isfinite(start)) or np.any(start < 0):
        raise ModelError(f"{path}: start must be {n} probabilities >= 0, got shape "
                         f"{start.shape}")
    if abs(float(start.sum()) - 1.0) > PROB_TOLERANCE:
        raise ModelError(f"{path}: the start probabilities sum to {float(start.sum()):.12g}, "
                         "not 1")
    alive = ~terminal
    for what, arr in (("probability", probs), ("reward", rewards)):
        bad = ~np.isfinite(arr) if what == "reward" else ~np.isfinite(arr) | (arr < 0) | (arr > 1)
        bad &= alive[:, None, None]
        if bad.any():
            i, a, j = np.argwhere(bad)[0]
            allowed = "0 <= p <= 1" if what == "probability" else "a finite number"
            raise ModelError(f"{path}: P[{i + 1}][{a}] has {what} {float(arr[i, a, j])!r} for "
                             f"state {j + 1}; allowed: {allowed}")
    labels = arrays.get("labels")
    if labels is not None and (labels.shape != (n,) or labels.dtype.kind not in "US"):
        raise ModelError(f"{path}: labels must be {n} texts, got {labels.dtype} {labels.shape}")
    name = _scalar(path, arrays, "name", "text") or path.stem
    steps = _scalar(path, arrays, "max_episode_steps", "whole number")
    if steps is not None and (not isinstance(steps, int) or steps < 0):
        raise ModelError(f"{path}: max_episode_steps must be a whole number >= 0 (0: none), "
                         f"got {steps!r}")
    P = {}
    for i in range(n):
        if terminal[i]:
            P[i + 1] = {}
            continue
        row = {}
        for a in range(n_actions):
            js = np.flatnonzero(probs[i, a])
            row[a] = [(float(probs[i, a, j]), int(j) + 1, float(rewards[i, a, j]),
                       bool(terminal[j])) for j in js]
            if not row[a]:
                raise ModelError(f"{path}: the probabilities of P[{i + 1}][{a}] sum to 0, "
                                 "not 1")
        P[i + 1] = row
    dist = {int(i) + 1: float(start[i]) for i in np.flatnonzero(start)}
    return table_to_mdp(str(name), P, dist if len(dist) > 1 else next(iter(dist)),
                        labels=[str(x) for x in labels] if labels is not None else (),
                        max_episode_steps=steps or None, rng=rng)


def save_npz(mdp: TabularMDP, path: str | Path) -> None:
    """Write ``mdp`` as a ``.npz`` of dense arrays that ``load_npz`` reads back."""
    n, n_actions = mdp.n_states, mdp.n_actions
    check_size(mdp.name, n * n, n_actions)  # the dense arrays grow with n_states^2
    probs = np.zeros((n, n_actions, n))
    rewards = np.zeros((n, n_actions, n))
    for s, row in mdp.P.items():
        for a, outs in row.items():
            for p, s2, r, _ in outs:
                if probs[s - 1, a, s2 - 1] > 0 and rewards[s - 1, a, s2 - 1] != r:
                    raise ModelError(f"{mdp.name}: P[{s}][{a}] reaches state {s2} with two "
                                     "rewards; the .npz format has one reward per transition")
                probs[s - 1, a, s2 - 1] += p
                rewards[s - 1, a, s2 - 1] = r
    terminal = np.zeros(n, dtype=bool)
    terminal[[s - 1 for s in mdp.terminal_states]] = True
    start = np.zeros(n)
    start[mdp.start_states - 1] = mdp.start_probabilities
    np.savez(path, P=probs, R=rewards, terminal=terminal, start=start,
             labels=np.array(mdp.state_labels, dtype=str), name=np.array(mdp.name),
             max_episode_steps=np.array(mdp.max_episode_steps or 0))


def load_model_file(path: str | Path, rng=None) -> TabularMDP:
    """``load_json`` or ``load_npz`` by the file's suffix."""
    suffix = Path(path).suffix.lower()
    if suffix == ".json":
        return load_json(path, rng=rng)
    if suffix == ".npz":
        return load_npz(path, rng=rng)
    raise ModelError(f"model file {str(path)!r} must end in .json or .npz")
