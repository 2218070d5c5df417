"""MDP models of the T-learning report, and their exact solutions. No ROS in here."""

from .mdp import CompiledTable, Outcome, TabularMDP, sample_outcome
from .report_mdps import MODELS, balance_beam, make, two_path
from .solver import Solution, solve, t_sharp, transition_rewards, value_iteration

__all__ = [
    "CompiledTable", "MODELS", "Outcome", "Solution", "TabularMDP", "balance_beam", "make",
    "sample_outcome", "solve", "t_sharp", "transition_rewards", "two_path", "value_iteration",
]
