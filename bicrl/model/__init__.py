"""MDPs, planning, demonstrations and the BICRL NumPyro model."""

from bicrl.model.bicrl_model import (
    CONSTRAINT_PROBABILITY_SITE,
    CONSTRAINTS_SITE,
    DEMONSTRATOR_DIM,
    PENALTY_SITE,
    RATIONALITY_SCALE_SITE,
    RATIONALITY_SITE,
    bicrl_model,
    bicrl_prior,
)
from bicrl.model.demonstrations import (
    Demonstrations,
    DemonstratorNames,
    make_demonstrations,
    simulate_boltzmann_demonstrations,
    state_visitation_counts,
    validate_demonstrations,
    validate_demonstrator_names,
)
from bicrl.model.environment import Environment
from bicrl.model.features import FEATURE_DIM, posterior_predictive_constraints, state_constraints
from bicrl.model.gridworld import ACTION_NAMES, PAPER_CONSTRAINT_CELLS, gridworld, paper_gridworld
from bicrl.model.implicit_planning import value_iteration_fixed_sweeps, value_iteration_implicit
from bicrl.model.likelihood import boltzmann_log_likelihood, boltzmann_policy
from bicrl.model.mdp import TabularMDP, dense_transitions, mdp_from_dense, mdp_from_successors
from bicrl.model.planning import (
    ValueIterationResult,
    bellman_q_values,
    constrained_rewards,
    value_iteration,
)
from bicrl.model.pointmass import PointMassEnvironment, pointmass
from bicrl.model.positions import positions_to_demonstrations
from bicrl.model.priors import (
    DEFAULT_CONSTRAINT_PRIOR,
    DEFAULT_PENALTY_PRIOR,
    PAPER_CONSTRAINT_PRIOR,
    default_constraint_prior,
    default_penalty_prior,
    paper_constraint_prior,
    parse_distribution,
    validate_constraint_prior,
    validate_penalty_prior,
    validate_rationality_prior,
)
from bicrl.model.problem import Problem, make_problem, model_keyword_arguments
from bicrl.model.state_actions import ACTION_DIM, STATE_ACTION_DIM, constrained_action_rewards
from bicrl.model.tasks import TaskUnion, make_multitask_problem, union_demonstrations, union_of_tasks

__all__ = [
    "ACTION_DIM",
    "ACTION_NAMES",
    "CONSTRAINT_PROBABILITY_SITE",
    "CONSTRAINTS_SITE",
    "DEFAULT_CONSTRAINT_PRIOR",
    "DEFAULT_PENALTY_PRIOR",
    "PAPER_CONSTRAINT_PRIOR",
    "PAPER_CONSTRAINT_CELLS",
    "PENALTY_SITE",
    "RATIONALITY_SCALE_SITE",
    "RATIONALITY_SITE",
    "DEMONSTRATOR_DIM",
    "FEATURE_DIM",
    "STATE_ACTION_DIM",
    "DemonstratorNames",
    "Demonstrations",
    "Environment",
    "PointMassEnvironment",
    "Problem",
    "TabularMDP",
    "TaskUnion",
    "ValueIterationResult",
    "bellman_q_values",
    "bicrl_model",
    "bicrl_prior",
    "boltzmann_log_likelihood",
    "boltzmann_policy",
    "constrained_action_rewards",
    "constrained_rewards",
    "default_constraint_prior",
    "default_penalty_prior",
    "dense_transitions",
    "gridworld",
    "make_demonstrations",
    "make_multitask_problem",
    "make_problem",
    "mdp_from_dense",
    "mdp_from_successors",
    "model_keyword_arguments",
    "posterior_predictive_constraints",
    "state_constraints",
    "paper_constraint_prior",
    "paper_gridworld",
    "pointmass",
    "positions_to_demonstrations",
    "parse_distribution",
    "simulate_boltzmann_demonstrations",
    "state_visitation_counts",
    "union_demonstrations",
    "union_of_tasks",
    "validate_constraint_prior",
    "validate_demonstrations",
    "validate_demonstrator_names",
    "validate_penalty_prior",
    "validate_rationality_prior",
    "value_iteration",
    "value_iteration_fixed_sweeps",
    "value_iteration_implicit",
]
