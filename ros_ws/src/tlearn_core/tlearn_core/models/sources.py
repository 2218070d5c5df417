"""Model references: one function turns a reference into a ``TabularMDP``.

The env node (``model``, ``model_kwargs``), ``scripts/reproduce``, ``scripts/run``,
``scripts/bench`` and ``scripts/check-mdp`` all take the same references (docs/models.md):

- a built-in by name: ``balance_beam``, ``two_path``, ``two_path_no_a_star``; its size in
  ``model_kwargs`` (``{"n": 50}``);
- ``gymnasium:<id>``: a registered Gymnasium env with discrete spaces and a P table (toy_text's
  FrozenLake, CliffWalking, Taxi), ``model_kwargs`` passed to ``gymnasium.make``;
- a path ending ``.json`` or ``.npz``: a P table in a file (``files.py``);
- ``package.module:function``: an entry point returning a ``TabularMDP`` or a Gymnasium env,
  called with ``model_kwargs`` (and ``rng=`` if it takes one).

Every bad reference or argument raises ``ModelError`` (a ``ValueError``) with a one-line message
naming what was wrong and what is allowed. No ROS in here.
"""

from __future__ import annotations

import importlib
import inspect
import json
import math

import numpy as np

from .mdp import TabularMDP
from .report_mdps import MODELS

#: The largest models accepted, refused above with one line (every form of reference). The
#: compiled table holds n_states x n_actions x max_outcomes slots of 25 bytes each.
MAX_STATES = 100_000
MAX_ACTIONS = 10_000
MAX_OUTCOMES = 1_000  # distinct outcomes of one (state, action)
MAX_TABLE_SLOTS = 20_000_000  # n_states * n_actions * max_outcomes (500 MB of table)

GYMNASIUM_PREFIX = "gymnasium:"
FILE_SUFFIXES = (".json", ".npz")


class ModelError(ValueError):
    """A model reference, its ``model_kwargs`` or the model it names is not usable; the
    message is one line naming what was wrong and what is allowed."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))


def check_size(name: str, n_states: int, n_actions: int, max_outcomes: int = 1) -> None:
    """Refuse a model above the documented limits (``MAX_STATES`` etc.) with one line."""
    for what, got, limit in (("states", n_states, MAX_STATES),
                             ("actions", n_actions, MAX_ACTIONS),
                             ("outcomes of one (state, action)", max_outcomes, MAX_OUTCOMES)):
        if got > limit:
            raise ModelError(f"{name}: {got} {what} is above the limit of {limit}")
    slots = n_states * n_actions * max_outcomes
    if slots > MAX_TABLE_SLOTS:
        raise ModelError(
            f"{name}: {n_states} states x {n_actions} actions x {max_outcomes} outcomes = "
            f"{slots} table slots is above the limit of {MAX_TABLE_SLOTS}")


def parse_model_kwargs(text: str | dict | None) -> dict:
    """``model_kwargs`` as a dict, from a JSON object text (``'{"n": 50}'``), a dict or None
    (no arguments). Raises ``ModelError`` for anything else."""
    if text is None:
        return {}
    if isinstance(text, dict):
        kwargs = dict(text)
    elif isinstance(text, str):
        if not text.strip():
            return {}
        try:
            kwargs = json.loads(text)
        except json.JSONDecodeError as err:
            raise ModelError(f"model_kwargs is not JSON ({err}): {text!r}; "
                             "give a JSON object such as '{\"n\": 50}'") from None
        if not isinstance(kwargs, dict):
            raise ModelError(f"model_kwargs must be a JSON object such as '{{\"n\": 50}}', "
                             f"got {text!r}")
    else:
        raise ModelError(f"model_kwargs must be a JSON text or a dict, got {text!r}")
    bad = [k for k in kwargs if not isinstance(k, str) or not k.isidentifier()]
    if bad:
        raise ModelError(f"model_kwargs has names that are not argument names: {bad}")
    return kwargs


def allowed_arguments(fn, skip=("self", "rng", "render_mode")) -> list[str] | None:
    """The keyword arguments ``fn`` takes (None if it takes any: ``**kwargs``)."""
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return None
    if any(p.kind is p.VAR_KEYWORD for p in params):
        return None
    return [p.name for p in params if p.name not in skip
            and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]


def check_arguments(what: str, fn, kwargs: dict, skip=("self", "rng", "render_mode")) -> None:
    """Refuse ``kwargs`` that ``fn`` does not take, naming the ones it does."""
    allowed = allowed_arguments(fn, skip)
    if allowed is None:
        return
    unknown = [k for k in kwargs if k not in allowed]
    if unknown:
        raise ModelError(
            f"{what} does not take model_kwargs {', '.join(map(repr, unknown))}; allowed: "
            f"{', '.join(allowed) if allowed else 'none'}")


def _takes_rng(fn) -> bool:
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False
    return "rng" in params or any(p.kind is p.VAR_KEYWORD for p in params.values())


def _forms() -> str:
    return (f"allowed: a built-in ({', '.join(sorted(MODELS))}), gymnasium:<id>, a .json or "
            ".npz file, or package.module:function")


def _checked(mdp: TabularMDP, reference: str) -> TabularMDP:
    check_size(reference, mdp.n_states, mdp.n_actions, mdp.table.out_next.shape[2])
    mdp.source = reference
    return mdp


def _builtin(reference: str, kwargs: dict, rng) -> TabularMDP:
    builder = MODELS[reference]
    check_arguments(reference, builder, kwargs)
    n = kwargs.get("n")
    if isinstance(n, (int, np.integer)) and not isinstance(n, bool) and 2 * n + 1 > MAX_ACTIONS:
        raise ModelError(f"{reference}: n = {n} gives {2 * n + 1} actions, above the limit of "
                         f"{MAX_ACTIONS}")
    try:
        return builder(**kwargs, rng=rng)
    except ModelError:
        raise
    except (ValueError, TypeError) as err:
        raise ModelError(f"{reference}: {err}") from None


def _entry_point(reference: str, kwargs: dict, rng):
    module_name, _, attr = reference.rpartition(":")
    if not module_name or not attr or not all(
            part.isidentifier() for part in (*module_name.split("."), *attr.split("."))):
        raise ModelError(f"model reference {reference!r} is not package.module:function; "
                         f"{_forms()}")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise ModelError(f"{reference}: cannot import module {module_name!r} ({err})") from None
    fn = module
    for part in attr.split("."):
        fn = getattr(fn, part, None)
        if fn is None:
            raise ModelError(f"{reference}: module {module_name!r} has no {attr!r}")
    if not callable(fn):
        raise ModelError(f"{reference}: {attr!r} is not callable")
    check_arguments(reference, fn, kwargs)
    extra = {"rng": rng} if rng is not None and _takes_rng(fn) else {}
    try:
        made = fn(**kwargs, **extra)
    except ModelError:
        raise
    except Exception as err:  # the user's code: any failure is a bad model
        raise ModelError(f"{reference}: {type(err).__name__}: {err}") from None
    if isinstance(made, TabularMDP):
        if rng is not None and not extra:
            made.rng = rng
        return made
    if hasattr(made, "unwrapped") and hasattr(made, "action_space"):
        from .gym import from_env

        spec = getattr(made, "spec", None)
        return from_env(made, name=attr, rng=rng,
                        max_episode_steps=getattr(spec, "max_episode_steps", None))
    raise ModelError(f"{reference} returned {type(made).__name__}; it must return a "
                     "TabularMDP or a Gymnasium env")


def add_model_arguments(parser, what: str = "the model") -> None:
    """``--model`` and ``--model-kwargs`` on an ``argparse`` parser, as every command that
    runs a model takes them (``args.model_kwargs`` stays text: ``parse_model_kwargs``)."""
    parser.add_argument("--model", default="balance_beam",
                        help=f"{what}: balance_beam (default), two_path, two_path_no_a_star, "
                             "gymnasium:<id> (e.g. gymnasium:Taxi-v4), a .json/.npz P table, "
                             "or package.module:function (see docs/models.md)")
    parser.add_argument("--model-kwargs", default="{}", metavar="JSON",
                        help="the model's arguments as a JSON object, e.g. "
                             "'{\"map_name\": \"8x8\", \"is_slippery\": false}'")


def make_model(reference: str, model_kwargs: str | dict | None = None,
               rng: np.random.Generator | None = None) -> TabularMDP:
    """The ``TabularMDP`` a model reference names (see the module's docstring); ``model_kwargs``
    (a JSON object text or a dict) are the builder's arguments, ``rng`` the model's generator.
    Raises ``ModelError`` with one line on any bad input; ``mdp.source`` is ``reference``."""
    if not isinstance(reference, str) or not reference.strip():
        raise ModelError(f"model reference must be a non-empty text, got {reference!r}; "
                         f"{_forms()}")
    reference = reference.strip()
    kwargs = parse_model_kwargs(model_kwargs)
    if reference in MODELS:
        mdp = _builtin(reference, kwargs, rng)
    elif reference.startswith(GYMNASIUM_PREFIX):
        from .gym import make_gym

        mdp = make_gym(reference[len(GYMNASIUM_PREFIX):], kwargs, rng=rng)
    elif reference.lower().endswith(FILE_SUFFIXES):
        if kwargs:
            raise ModelError(f"{reference}: a model file takes no model_kwargs, got "
                             f"{', '.join(map(repr, kwargs))}")
        from .files import load_model_file

        mdp = load_model_file(reference, rng=rng)
    elif ":" in reference:
        mdp = _entry_point(reference, kwargs, rng)
    else:
        raise ModelError(f"unknown model {reference!r}; {_forms()}")
    return _checked(mdp, reference)


def finite_number(x) -> bool:
    """A real number (not bool) that is finite."""
    return (isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)
            and math.isfinite(x))
