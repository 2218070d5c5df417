"""The learning core of tlearn: T-learning, Q-learning and the report's baselines as plain
Python/numpy (numba-compiled), with no ROS import. The ROS nodes hold these objects."""

from .agent import AgentLoop, EpisodeSummary, Reply
from .config import DynaQConfig, QConfig, SkillConfig, TConfig, TD0Config
from .learners import (LEARNERS, DynaQLearner, Learner, QLearner, SkillController, TD0Learner,
                       TLearner, policy_converged)
from .trial import ALGORITHMS, CONFIGS, TrialResult, run_trial

__all__ = [
    "AgentLoop", "EpisodeSummary", "Reply", "SkillConfig", "SkillController",
    "policy_converged", "ALGORITHMS", "CONFIGS", "DynaQConfig", "DynaQLearner", "LEARNERS", "Learner", "QConfig",
    "QLearner", "TConfig", "TD0Config", "TD0Learner", "TLearner", "TrialResult", "run_trial",
]
