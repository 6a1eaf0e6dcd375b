"""Value iteration against closed forms (policy evaluation by a linear solve)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bicrl.model import constrained_rewards, dense_transitions, gridworld, value_iteration


def _policy_evaluation(mdp, rewards, policy):
    """V^pi = (I - gamma P_pi)^-1 R on non-terminal states, V = R on terminal ones."""
    dense = dense_transitions(mdp)
    n_states = dense.shape[0]
    transition = dense[np.arange(n_states), policy]
    transition[np.asarray(mdp.terminal)] = 0.0
    gamma = float(mdp.gamma)
    return np.linalg.solve(np.eye(n_states) - gamma * transition, np.asarray(rewards, dtype=np.float64))


@pytest.mark.parametrize("slip", [0.0, 0.1, 0.3])
def test_value_iteration_matches_linear_solve(float64, slip):
    environment = gridworld(4, 5, goal=[(0, 0)], start=[(3, 4)], slip=slip, gamma=0.95)
    constraints = jnp.zeros(20, jnp.int32).at[jnp.array([2, 7, 12])].set(1)
    rewards = constrained_rewards(environment.mdp.rewards, constraints, -6.0)
    solution = value_iteration(environment.mdp, rewards)
    assert bool(solution.converged)
    greedy = np.asarray(jnp.argmax(solution.q_values, axis=1))
    expected = _policy_evaluation(environment.mdp, rewards, greedy)
    np.testing.assert_allclose(np.asarray(solution.values), expected, atol=1e-7)
    # Bellman fixed point: V = max_a Q.
    np.testing.assert_allclose(np.asarray(solution.values), np.asarray(solution.q_values.max(axis=1)), atol=1e-7)


def test_terminal_value_is_its_reward(float64):
    environment = gridworld(2, 3, goal=[(0, 2)], start=[(1, 0)], goal_reward=5.0)
    solution = value_iteration(environment.mdp, environment.mdp.rewards)
    assert float(solution.values[2]) == pytest.approx(5.0)
    np.testing.assert_allclose(np.asarray(solution.q_values[2]), 5.0)


def test_warm_start_gives_the_same_fixed_point_faster(float64):
    environment = gridworld(6, 6, goal=[(0, 0)], start=[(5, 5)], slip=0.1, gamma=0.95)
    constraints = jnp.zeros(36, jnp.int32).at[jnp.array([8, 9, 10])].set(1)
    rewards = constrained_rewards(environment.mdp.rewards, constraints, -10.0)
    cold = value_iteration(environment.mdp, rewards)
    flipped = constraints.at[20].set(1)
    rewards_flipped = constrained_rewards(environment.mdp.rewards, flipped, -10.0)
    cold_flipped = value_iteration(environment.mdp, rewards_flipped)
    warm_flipped = value_iteration(environment.mdp, rewards_flipped, initial_values=cold.values)
    np.testing.assert_allclose(np.asarray(warm_flipped.values), np.asarray(cold_flipped.values), atol=1e-8)
    assert int(warm_flipped.iterations) < int(cold_flipped.iterations)


def test_non_convergence_is_reported():
    environment = gridworld(3, 3, goal=[(0, 0)], start=[(2, 2)], gamma=0.99)
    solution = value_iteration(environment.mdp, environment.mdp.rewards, max_iterations=3)
    assert not bool(solution.converged)
    assert int(solution.iterations) == 3


def test_jit_and_vmap(float64):
    environment = gridworld(3, 3, goal=[(0, 0)], start=[(2, 2)], slip=0.1, gamma=0.9)
    penalties = jnp.array([-1.0, -5.0, -20.0])
    constraints = jnp.zeros(9, jnp.int32).at[4].set(1)

    def solve(penalty):
        return value_iteration(environment.mdp, constrained_rewards(environment.mdp.rewards, constraints, penalty))

    batched = jax.jit(jax.vmap(solve))(penalties)
    for index, penalty in enumerate(penalties):
        np.testing.assert_allclose(np.asarray(batched.values[index]), np.asarray(solve(penalty).values), atol=1e-9)


def test_constrained_rewards_replace_not_add():
    rewards = jnp.array([-1.0, -1.0, 2.0])
    out = constrained_rewards(rewards, jnp.array([1, 0, 1]), -7.0)
    np.testing.assert_allclose(np.asarray(out), [-7.0, -1.0, -7.0])
