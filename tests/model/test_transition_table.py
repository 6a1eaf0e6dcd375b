"""The planner's transition layouts: shared successor lists, per-action lists, one big gather."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bicrl.model import dense_transitions, gridworld, mdp_from_dense, mdp_from_successors, planning, pointmass
from bicrl.model.planning import bellman_q_values, transition_table, value_iteration


def _dense_q_values(mdp, rewards, values):
    """Q = R + gamma P V from the dense (S, A, S) tensor, with Q = R on terminal states."""
    dense = dense_transitions(mdp)
    future = np.einsum("sat,t->sa", dense, np.asarray(values, np.float64))
    future[np.asarray(mdp.terminal)] = 0.0
    return np.asarray(rewards, np.float64)[:, None] + float(mdp.gamma) * future


def _random_mdp(seed, n_states=7, n_actions=3):
    rng = np.random.default_rng(seed)
    dense = rng.random((n_states, n_actions, n_states)) * (rng.random((n_states, n_actions, n_states)) < 0.4)
    dense[..., 0] += 1e-3  # every row has a successor
    dense /= dense.sum(-1, keepdims=True)
    rewards = rng.normal(size=n_states)
    return mdp_from_dense(dense, rewards, terminal=[n_states - 1], gamma=0.9)


def _mdps():
    return {
        "gridworld slip 0.1": gridworld(4, 5, goal=[(0, 0)], start=[(3, 4)], slip=0.1, gamma=0.95).mdp,
        "gridworld slip 0": gridworld(3, 3, goal=[(0, 0)], start=[(2, 2)], gamma=0.9).mdp,
        "random dense": _random_mdp(0),
        "point mass": pointmass(n_grid=6).mdp,
    }


@pytest.mark.parametrize("name", list(_mdps()))
def test_every_layout_gives_the_closed_form_backup(float64, name, monkeypatch):
    mdp = _mdps()[name]
    values = jnp.asarray(np.random.default_rng(1).normal(size=mdp.n_states))
    expected = _dense_q_values(mdp, mdp.rewards, values)
    # Concrete transitions (the planner's own choice of layout) ...
    np.testing.assert_allclose(bellman_q_values(mdp, mdp.rewards, values), expected, rtol=1e-12, atol=1e-12)
    # ... traced ones (per-action lists) ...
    traced = jax.jit(lambda m: bellman_q_values(m, m.rewards, values))(mdp)
    np.testing.assert_allclose(traced, expected, rtol=1e-12, atol=1e-12)
    # ... and one gather when unrolling would be too long.
    monkeypatch.setattr(planning, "MAX_UNROLLED_TERMS", 0)
    np.testing.assert_allclose(bellman_q_values(mdp, mdp.rewards, values), expected, rtol=1e-12, atol=1e-12)


def test_gridworld_actions_share_their_successors():
    mdp = gridworld(4, 5, goal=[(0, 0)], start=[(3, 4)], slip=0.1).mdp
    table = transition_table(mdp)
    # 4 actions x 3 successors (intended, two slips) reach 4 states: one list per state.
    assert table.successors.shape == (1, 4, 20)
    assert table.weights.shape == (4, 4, 20)
    np.testing.assert_allclose(np.asarray(table.weights).sum(axis=1)[:, ~np.asarray(mdp.terminal)], 1.0, rtol=1e-6)
    assert transition_table(mdp).successors is not None
    # Built once per MDP on the host.
    assert planning._SHARED_TABLES[-1][0] is mdp.next_state


def test_distinct_deterministic_successors_keep_per_action_lists():
    # Every action of a state leads somewhere else (K = 1): merging would not save a gather.
    n_states, n_actions = 6, 3
    next_state = (np.arange(n_states)[:, None] + np.arange(1, n_actions + 1)[None]) % n_states
    mdp = mdp_from_successors(next_state[..., None], np.ones((n_states, n_actions, 1)), np.zeros(n_states), [], 0.9)
    table = transition_table(mdp)
    assert table.successors.shape == (n_actions, 1, n_states)
    np.testing.assert_array_equal(table.successors[:, 0, :], next_state.T)


def test_value_iteration_is_the_same_under_jit_and_traced_transitions(float64):
    mdp = gridworld(5, 5, goal=[(0, 0)], start=[(4, 4)], slip=0.2, gamma=0.95).mdp
    concrete = value_iteration(mdp, mdp.rewards)
    traced = jax.jit(lambda m: value_iteration(m, m.rewards))(mdp)
    np.testing.assert_allclose(traced.values, concrete.values, rtol=1e-12)
    np.testing.assert_allclose(traced.q_values, concrete.q_values, rtol=1e-12)
    assert bool(concrete.converged) and bool(traced.converged)
