"""MDP models of the T-learning report, and their exact solutions. No ROS in here."""

from .mdp import CompiledTable, Outcome, TabularMDP, draw_start, sample_outcome, start_at
from .report_mdps import MODELS, balance_beam, make, two_path
from .solver import Solution, solve, t_sharp, transition_rewards, value_iteration

__all__ = [
    "CompiledTable", "MODELS", "Outcome", "Solution", "TabularMDP", "balance_beam", "draw_start", "make",
    "sample_outcome", "start_at", "solve", "t_sharp", "transition_rewards", "two_path", "value_iteration",
]
