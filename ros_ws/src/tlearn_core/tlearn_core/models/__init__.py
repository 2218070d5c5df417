"""MDP models: the T-learning report's, Gymnasium's toy_text, P tables from files and the
user's own (``make_model``), and their exact solutions. No ROS in here."""

from .shifts import skill_shift
from .mdp import CompiledTable, Outcome, TabularMDP, draw_start, sample_outcome, start_at
from .report_mdps import MODELS, balance_beam, make, two_path, two_path_no_a_star
from .solver import (
    DENSE_MAX_STATES,
    Precision,
    Reference,
    Solution,
    check_precision,
    reference,
    solve,
    sure_actions,
    t_sharp,
    transition_rewards,
    value_iteration,
)
from .sources import (
    MAX_ACTIONS,
    MAX_OUTCOMES,
    MAX_STATES,
    MAX_TABLE_SLOTS,
    ModelError,
    make_model,
    parse_model_kwargs,
)

__all__ = [
    "CompiledTable", "DENSE_MAX_STATES", "MAX_ACTIONS", "MAX_OUTCOMES", "MAX_STATES",
    "MAX_TABLE_SLOTS", "MODELS", "ModelError", "Outcome", "Precision", "Reference", "Solution",
    "TabularMDP", "balance_beam", "check_precision", "draw_start", "make", "make_model",
    "parse_model_kwargs", "reference", "sample_outcome", "skill_shift", "solve", "start_at",
    "sure_actions",
    "t_sharp", "transition_rewards", "two_path", "two_path_no_a_star", "value_iteration",
]
