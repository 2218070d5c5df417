"""The learning core of tlearn: T-learning, Q-learning and the report's baselines as plain
Python/numpy (numba-compiled), with no ROS import. The ROS nodes hold these objects."""

from .agent import AgentLoop, EpisodeSummary, Reply
from .config import DynaQConfig, QConfig, SkillConfig, TConfig, TD0Config
from .learners import (
                       LEARNERS,
                       DynaQLearner,
                       Learner,
                       QLearner,
                       SkillController,
                       TD0Learner,
                       TLearner,
                       policy_converged,
)
from .trial import ALGORITHMS, CONFIGS, TrialResult, run_trial

__all__ = [
    "ALGORITHMS", "CONFIGS", "AgentLoop", "DynaQConfig", "DynaQLearner", "EpisodeSummary",
    "LEARNERS", "Learner", "QConfig", "QLearner", "Reply", "SkillConfig", "SkillController",
    "TConfig", "TD0Config", "TD0Learner", "TLearner", "TrialResult", "policy_converged",
    "run_trial",
]
