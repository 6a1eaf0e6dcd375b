"""State-action constraints in the model layer: the reward table, the solver on it, the model, make_problem."""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from numpyro.infer.util import log_density

from bicrl.model import bicrl_model, gridworld, make_demonstrations, make_problem
from bicrl.model.bicrl_model import constraint_log_likelihood
from bicrl.model.implicit_planning import value_iteration_fixed_sweeps, value_iteration_implicit
from bicrl.model.mdp import dense_transitions
from bicrl.model.planning import value_iteration
from bicrl.model.state_actions import constrained_action_rewards, same_state_partners, validate_constraint_on

UP, DOWN, LEFT, RIGHT = range(4)


def _problem_parts():
    environment = gridworld(2, 3, goal=[(0, 0)], start=[(1, 2)], slip=0.1, gamma=0.9)
    demonstrations = make_demonstrations([5, 4, 3, 5, 2, 1], [2, 2, 0, 0, 2, 2], n_states=6, n_actions=4)
    return environment.mdp, demonstrations


def _table(pairs, n_states=6, n_actions=4):
    bits = np.zeros((n_states, n_actions), np.int32)
    for state, action in pairs:
        bits[state, action] = 1
    return jnp.asarray(bits)


def test_a_constrained_action_pays_the_penalty_instead_of_the_state_reward():
    rewards = jnp.array([1.0, -1.0, 0.5])
    table = constrained_action_rewards(rewards, jnp.array([[0, 1], [0, 0], [1, 1]]), jnp.asarray(-7.0))
    np.testing.assert_array_equal(table, [[1.0, -7.0], [-1.0, -1.0], [-7.0, -7.0]])


def test_value_iteration_on_a_table_is_its_bellman_fixed_point(float64):
    mdp, _ = _problem_parts()
    rewards = constrained_action_rewards(mdp.rewards, _table([(5, UP), (4, LEFT), (0, DOWN)]), jnp.asarray(-6.0))
    solution = value_iteration(mdp, rewards)
    assert bool(solution.converged)
    transitions = dense_transitions(mdp)  # (S, A, S)
    expected_q = np.asarray(rewards) + np.where(
        np.asarray(mdp.terminal)[:, None], 0.0, float(mdp.gamma) * transitions @ np.asarray(solution.values)
    )
    np.testing.assert_allclose(solution.q_values, expected_q, atol=1e-8)
    np.testing.assert_allclose(solution.values, expected_q.max(axis=1), atol=1e-8)


def test_every_action_of_a_state_constrained_is_the_state_constrained(float64):
    mdp, demonstrations = _problem_parts()
    penalty = jnp.asarray(-5.0)
    by_state = constraint_log_likelihood(mdp, demonstrations, jnp.array([0, 0, 0, 0, 1, 0]), penalty, 1.0)
    by_action = constraint_log_likelihood(mdp, demonstrations, _table([(4, a) for a in range(4)]), penalty, 1.0)
    np.testing.assert_array_equal(by_action[1].q_values, by_state[1].q_values)
    assert float(by_action[0]) == float(by_state[0])


def test_one_constrained_action_changes_only_that_action_at_its_state(float64):
    mdp, demonstrations = _problem_parts()
    free = constraint_log_likelihood(mdp, demonstrations, _table([]), jnp.asarray(-5.0), 1.0)[1]
    # The goal (state 0) is terminal: its Q is its reward, per action.
    pinned = constraint_log_likelihood(mdp, demonstrations, _table([(0, RIGHT)]), jnp.asarray(-5.0), 1.0)[1]
    assert float(pinned.q_values[0, RIGHT]) == -5.0
    np.testing.assert_array_equal(pinned.q_values[0, :RIGHT], free.q_values[0, :RIGHT])


def test_the_implicit_gradient_on_a_table_matches_plain_autodiff(float64):
    mdp, demonstrations = _problem_parts()
    bits = _table([(5, UP), (4, LEFT), (2, DOWN)])

    def loss(solver, penalty):
        solution = solver(mdp, constrained_action_rewards(mdp.rewards, bits, penalty))
        return jnp.sum(solution.q_values[demonstrations.state, demonstrations.action]) + jnp.sum(solution.values)

    implicit = jax.grad(lambda p: loss(value_iteration_implicit, p))(jnp.asarray(-4.0))
    sweeps = jax.grad(lambda p: loss(lambda m, r: value_iteration_fixed_sweeps(m, r, 600), p))(jnp.asarray(-4.0))
    np.testing.assert_allclose(implicit, sweeps, rtol=1e-7)


def test_the_model_samples_one_bit_per_state_action_and_reads_them_state_major(float64):
    mdp, demonstrations = _problem_parts()
    problem = make_problem(mdp, demonstrations, constraint_on="state_action", penalty_prior=dist.Uniform(-20.0, -2.0))
    assert problem.model_kwargs()["constraint_on"] == "state_action"
    bits = jnp.zeros(24, jnp.int32).at[5 * 4 + UP].set(1).at[3 * 4 + RIGHT].set(1)
    _, trace = log_density(
        bicrl_model,
        problem.model_args(),
        problem.model_kwargs(),
        {"constraints": bits, "penalty": -5.0, "constraint_probability": 0.2},
    )
    assert trace["constraints"]["value"].shape == (24,)
    expected = constraint_log_likelihood(mdp, demonstrations, _table([(5, UP), (3, RIGHT)]), jnp.asarray(-5.0), 1.0)
    assert float(trace["log_likelihood"]["fn"].log_factor) == pytest.approx(float(expected[0]), rel=1e-12)


def test_state_bits_keep_their_model_arguments():
    mdp, demonstrations = _problem_parts()
    assert "constraint_on" not in make_problem(mdp, demonstrations).model_kwargs()


def test_partners_are_the_other_actions_of_the_same_state():
    partners, degree = same_state_partners(2, 3)
    assert partners.tolist() == [[1, 2], [0, 2], [0, 1], [4, 5], [3, 5], [3, 4]]
    assert degree.tolist() == [2] * 6


@pytest.mark.parametrize(
    ("arguments", "match"),
    [
        ({"constraint_on": "cell"}, "^constraint_on must be one of state, state_action, got 'cell'"),
        (
            {"constraint_on": "state_action", "features": np.ones((6, 1))},
            '^constraint_on: "state_action" with features',
        ),
        (
            {"constraint_on": "state_action", "constraint_prior": dist.Bernoulli(probs=jnp.full(6, 0.1))},
            r"^constraint_prior: with state-action constraints, .* \(24,\), got shape \(6,\)",
        ),
    ],
)
def test_make_problem_refuses_bad_state_action_arguments(arguments, match):
    mdp, demonstrations = _problem_parts()
    with pytest.raises(ValueError, match=match):
        make_problem(mdp, demonstrations, **arguments)


def test_validate_constraint_on_refuses_a_non_string():
    with pytest.raises(ValueError, match="^constraint_on must be one of"):
        validate_constraint_on(1)
