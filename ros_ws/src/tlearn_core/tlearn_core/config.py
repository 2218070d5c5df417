"""One config dataclass per learner, with the report's defaults (section 4). No ROS in here.

Each field carries its allowed range and a description in ``metadata``; the ROS nodes build
their parameter descriptors from it and the scripts their argparse help, so defaults and
limits live only here.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from .validation import check_value


def hyper(default, low, high, doc):
    """A hyperparameter field: default, inclusive range [low, high], description."""
    return field(default=default, metadata={"range": (low, high), "doc": doc})


class _Validated:
    """Validates every ranged field on construction, with a message naming field and range."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if "range" not in f.metadata:
                continue
            check_value(f.name, value, f.metadata["range"], type(f.default))
            if type(f.default) is float and isinstance(value, int):
                object.__setattr__(self, f.name, float(value))  # 1 means 1.0

    @classmethod
    def describe(cls) -> dict[str, dict]:
        """name -> {"default", "range", "doc"} for every field."""
        return {f.name: {"default": f.default, **f.metadata} for f in fields(cls)}


def _epsilon():
    return hyper(0.1, 0.0, 1.0, "exploration rate epsilon: probability of a uniformly random "
                                "action")


def _count_window():
    return hyper(0, 0, 1_000_000_000,
                 "forget stale counts: once C_sa passes this, the counts of (s, a) are halved "
                 "(they hold about its last count_window outcomes); 0: off, as in the report")


def _kappa():
    return hyper(0.75, 0.0, 1.0,
                 "kappa: probability an untried action is assumed to reach the goal state")


@dataclass(frozen=True)
class _TDConfig(_Validated):
    """What every temporal-difference learner here takes."""

    alpha: float = hyper(0.5, 0.0, 1.0, "learning rate alpha")
    gamma: float = hyper(0.85, 0.0, 1.0, "discount factor gamma")
    epsilon: float = _epsilon()


@dataclass(frozen=True)
class TConfig(_TDConfig):
    """T-learning (section 3.2) with Algorithm 1's action selection."""

    kappa: float = _kappa()
    on_policy: bool = hyper(False, False, True,
                            "use the on-policy rule of section 3.1 instead of T-learning proper")
    count_window: int = _count_window()


@dataclass(frozen=True)
class QConfig(_TDConfig):
    """Epsilon-greedy Q-learning, the report's baseline."""

    q_init: float = hyper(0.0, -1e6, 1e6, "initial Q value (above 0: optimistic start)")


@dataclass(frozen=True)
class DynaQConfig(QConfig):
    """Dyna-Q: Q-learning plus ``planning_steps`` model-based backups per real step."""

    planning_steps: int = hyper(10, 0, 10_000, "planning backups per real step")


@dataclass(frozen=True)
class TD0Config(_TDConfig):
    """TD(0) state values with a one-step lookahead over a learned model for control."""


@dataclass(frozen=True)
class SkillConfig(_Validated):
    """The downstream skill controller: Algorithm 1 aimed at a goal state given from outside."""

    epsilon: float = _epsilon()
    kappa: float = _kappa()
    count_window: int = _count_window()
