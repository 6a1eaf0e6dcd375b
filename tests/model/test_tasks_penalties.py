"""Per-task penalties of several tasks (``task_penalties="hierarchical"``): the model's sites and the option's checks.

The exact posterior is tested in tests/samplers/test_task_penalties_exact.py (slow).
"""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from numpyro import handlers

from bicrl.model import bicrl_model, bicrl_prior, make_multitask_problem
from bicrl.model.bicrl_model import (
    PENALTY_LOCATION_SITE,
    PENALTY_SITE,
    PENALTY_SPREAD_SITE,
    TASK_DIM,
    TASK_LOG_LIKELIHOOD_SITE,
)
from bicrl.model.priors import task_penalty_prior
from bicrl.model.tasks import union_of_tasks
from tests.model.test_tasks import multitask_problem, two_goal_tasks


@pytest.fixture(scope="module")
def tasks():
    return two_goal_tasks(n_trajectories=1)


def test_hierarchical_penalties_are_one_per_task_in_a_task_plate(tasks):
    problem, union = multitask_problem(tasks, task_penalties="hierarchical", names=["left", "right"])
    assert problem.task_names == ("left", "right")
    np.testing.assert_array_equal(problem.task_membership, union.membership())
    assert problem.task_membership.shape == (12, 2) and problem.task_membership.sum(axis=0).tolist() == [6, 6]
    trace = handlers.trace(handlers.seed(bicrl_prior, jax.random.key(0))).get_trace(
        *problem.model_args(), **problem.model_kwargs()
    )
    assert trace[PENALTY_SITE]["value"].shape == (2,)
    assert TASK_DIM in {frame.name for frame in trace[PENALTY_SITE]["cond_indep_stack"]}
    assert trace[PENALTY_LOCATION_SITE]["value"].shape == () and trace[PENALTY_SPREAD_SITE]["value"].shape == ()
    # Given the hyperparameters a task's penalty is a truncated normal: its cdf and icdf exist.
    prior = task_penalty_prior(trace[PENALTY_LOCATION_SITE]["value"], trace[PENALTY_SPREAD_SITE]["value"])
    assert np.all(np.asarray(prior.icdf(0.5)) <= 0.0)
    np.testing.assert_allclose(prior.cdf(prior.icdf(0.25)), 0.25, rtol=1e-5)


def test_each_task_s_penalty_is_its_own_and_the_log_likelihoods_add_up(tasks, float64):
    # Task 1's penalty changes only task 1's log likelihood; the factor is the tasks' sum.
    problem, _ = multitask_problem(tasks, task_penalties="hierarchical")
    bits = np.array([0, 1, 0, 0, 1, 0], np.int32)

    def sites(penalty):
        values = {
            "constraints": bits,
            "constraint_probability": 0.1,
            PENALTY_LOCATION_SITE: -5.0,
            PENALTY_SPREAD_SITE: 3.0,
            PENALTY_SITE: np.asarray(penalty, float),
        }
        model = handlers.substitute(handlers.seed(bicrl_model, jax.random.key(0)), values)
        return handlers.trace(model).get_trace(*problem.model_args(), **problem.model_kwargs(), warm_start=np.zeros(12))

    first, second = sites([-2.0, -8.0]), sites([-2.0, -20.0])
    first_tasks, second_tasks = first[TASK_LOG_LIKELIHOOD_SITE]["value"], second[TASK_LOG_LIKELIHOOD_SITE]["value"]
    assert float(first_tasks[0]) == pytest.approx(float(second_tasks[0]), abs=1e-9)
    assert abs(float(first_tasks[1]) - float(second_tasks[1])) > 1e-6
    assert float(first["log_likelihood"]["fn"].log_factor) == pytest.approx(float(first_tasks.sum()), abs=1e-12)


def test_the_shared_default_is_the_problem_without_the_option(tasks):
    shared, _ = multitask_problem(tasks, task_penalties="shared")
    plain, _ = multitask_problem(tasks)
    assert shared.task_membership is None and shared.task_names is None
    assert shared.model_kwargs().keys() == plain.model_kwargs().keys()
    assert "task_membership" not in shared.model_kwargs()


@pytest.mark.parametrize(
    ("options", "fragment"),
    [
        ({"task_penalties": "per_task"}, "task_penalties must be one of"),
        ({"penalty_spread_prior": dist.HalfNormal(1.0)}, "penalty_spread_prior needs task_penalties='hierarchical'"),
        ({"task_penalties": "hierarchical", "penalty_spread_prior": dist.Normal(0.0, 1.0)}, "positive support"),
    ],
)
def test_bad_task_penalty_options_are_refused(tasks, options, fragment):
    with pytest.raises(ValueError, match=fragment):
        multitask_problem(tasks, **options)


def test_hierarchical_penalties_need_two_tasks(tasks):
    environment, demonstrations = tasks[0]
    with pytest.raises(ValueError, match="two or more tasks"):
        make_multitask_problem([environment.mdp], [demonstrations], task_penalties="hierarchical")


def test_the_union_membership_names_each_state_s_task():
    tasks = two_goal_tasks(n_trajectories=1)
    union = union_of_tasks([environment.mdp for environment, _ in tasks])
    assert union.membership()[:6, 0].all() and union.membership()[6:, 1].all()


def test_task_log_likelihoods_sum_to_the_union_s_and_keep_an_impossible_pair_to_its_task():
    from bicrl.model.demonstrations import make_demonstrations
    from bicrl.model.likelihood import boltzmann_log_likelihood, boltzmann_task_log_likelihoods

    q_values = jnp.array([[0.0, 1.0], [2.0, 0.0], [0.0, 0.0], [1.0, -1.0]])
    membership = jnp.array([[1, 0], [1, 0], [0, 1], [0, 1]])
    pairs = make_demonstrations([0, 1, 2, 3, 3], [1, 0, 0, 1, 0], [0, 0, 1, 1, 1], n_states=4, n_actions=2)
    per_task = boltzmann_task_log_likelihoods(q_values, pairs, 2.0, membership)
    assert per_task.shape == (2,)
    assert float(per_task.sum()) == pytest.approx(float(boltzmann_log_likelihood(q_values, pairs, 2.0)), abs=1e-6)
    # An action of probability 0 in task 0 (an infinite Q gap) leaves task 1's sum finite.
    impossible = q_values.at[0, 1].set(-jnp.inf)
    per_task = boltzmann_task_log_likelihoods(impossible, pairs, 2.0, membership)
    assert float(per_task[0]) == -np.inf and np.isfinite(float(per_task[1]))
