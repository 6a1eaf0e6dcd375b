"""Several tasks as one problem: the disjoint union of their MDPs (bicrl/model/tasks.py)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bicrl.model import gridworld, make_multitask_problem, simulate_boltzmann_demonstrations, union_of_tasks
from bicrl.model.bicrl_model import constraint_log_likelihood
from bicrl.model.features import state_constraints
from bicrl.model.planning import constrained_rewards, value_iteration
from bicrl.model.tasks import union_demonstrations


def two_goal_tasks(n_trajectories=3):
    """One 2 x 3 grid, the goal at either top corner, the top middle cell constrained in both."""
    tasks = []
    for seed, (goal, start) in enumerate((((0, 0), (1, 2)), ((0, 2), (1, 0)))):
        environment = gridworld(
            2, 3, goal=[goal], start=[start], slip=0.1, gamma=0.9, true_constraints=[(0, 1)], true_penalty=-5.0
        )
        demonstrations = simulate_boltzmann_demonstrations(
            jax.random.key(seed),
            environment.mdp,
            environment.true_constraints.astype(np.int32),
            -5.0,
            1.0,
            n_trajectories,
            environment.start_states,
        )
        tasks.append((environment, demonstrations))
    return tasks


def multitask_problem(tasks, **options):
    """:func:`make_multitask_problem` of ``(environment, demonstrations)`` pairs, as :func:`two_goal_tasks` gives."""
    return make_multitask_problem(
        [environment.mdp for environment, _ in tasks], [demonstrations for _, demonstrations in tasks], **options
    )


def test_value_iteration_on_the_union_is_each_task_solved_alone(float64):
    tasks = two_goal_tasks()
    union = union_of_tasks([environment.mdp for environment, _ in tasks])
    assert union.mdp.n_states == 12 and union.features.shape == (12, 6)
    bits = np.array([0, 1, 0, 0, 0, 1], np.int32)
    union_bits = state_constraints(union.features, bits)
    union_values = value_iteration(union.mdp, constrained_rewards(union.mdp.rewards, union_bits, -4.0), tolerance=1e-12)
    for task, (environment, _) in enumerate(tasks):
        alone = value_iteration(
            environment.mdp, constrained_rewards(environment.mdp.rewards, jnp.asarray(bits), -4.0), tolerance=1e-12
        )
        np.testing.assert_allclose(union_values.values[union.task_states(task)], alone.values, atol=1e-10)


def test_the_union_log_likelihood_is_the_sum_of_the_tasks(float64):
    tasks = two_goal_tasks()
    problem, union = make_multitask_problem(
        [environment.mdp for environment, _ in tasks], [demonstrations for _, demonstrations in tasks]
    )
    assert problem.demonstrations.n_pairs == sum(demonstrations.n_pairs for _, demonstrations in tasks)
    for bits in (np.zeros(6, np.int32), np.array([0, 1, 0, 1, 0, 0], np.int32), np.ones(6, np.int32)):
        joint = constraint_log_likelihood(
            problem.mdp, problem.demonstrations, state_constraints(problem.features, bits), jnp.asarray(-3.0), 1.0
        )[0]
        separate = sum(
            float(
                constraint_log_likelihood(environment.mdp, demonstrations, jnp.asarray(bits), jnp.asarray(-3.0), 1.0)[0]
            )
            for environment, demonstrations in tasks
        )
        assert float(joint) == pytest.approx(separate, rel=1e-10)


def test_trajectories_of_different_tasks_keep_different_ids():
    tasks = two_goal_tasks()
    union = union_of_tasks([environment.mdp for environment, _ in tasks])
    pairs = union_demonstrations(union, [demonstrations for _, demonstrations in tasks])
    first = tasks[0][1].n_pairs
    assert set(np.asarray(pairs.trajectory[:first])).isdisjoint(np.asarray(pairs.trajectory[first:]))
    assert np.all(np.asarray(pairs.state[first:]) >= 6)


def test_feature_tasks_of_different_sizes_stack_their_features():
    small = gridworld(2, 2, goal=[(0, 0)], start=[(1, 1)])
    large = gridworld(2, 3, goal=[(0, 0)], start=[(1, 2)])
    features = [np.eye(4, 2, dtype=np.int32), np.eye(6, 2, dtype=np.int32)]
    union = union_of_tasks([small.mdp, large.mdp], features)
    assert union.mdp.n_states == 10 and union.features.shape == (10, 2) and union.offsets == (0, 4)


def test_tasks_that_disagree_are_refused_naming_the_task_and_field():
    small = gridworld(2, 2, goal=[(0, 0)], start=[(1, 1)])
    large = gridworld(2, 3, goal=[(0, 0)], start=[(1, 2)])
    other_gamma = gridworld(2, 2, goal=[(0, 0)], start=[(1, 1)], gamma=0.5)
    with pytest.raises(ValueError, match=r"^b.json: n_states is 6, but a.json has 4"):
        union_of_tasks([small.mdp, large.mdp], names=["a.json", "b.json"])
    with pytest.raises(ValueError, match=r"^task 1: gamma is 0.5"):
        union_of_tasks([small.mdp, other_gamma.mdp])
    with pytest.raises(ValueError, match=r"^task 1: features has 3 columns, but task 0 has 2"):
        union_of_tasks([small.mdp, large.mdp], [np.eye(4, 2), np.eye(6, 3)])
    with pytest.raises(ValueError, match=r"^mdps: at least one task"):
        union_of_tasks([])
    with pytest.raises(ValueError, match=r"^constraint_on: not supported with several tasks"):
        make_multitask_problem([small.mdp], [None], constraint_on="state_action")
