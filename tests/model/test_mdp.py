import numpy as np
import pytest

from bicrl.model import dense_transitions, gridworld, mdp_from_dense, mdp_from_successors
from bicrl.model.mdp import sibling_states


def _chain_dense():
    # Two actions on a 3-state chain: 0 moves left, 1 moves right; state 2 terminal.
    transitions = np.zeros((3, 2, 3))
    for state in range(3):
        transitions[state, 0, max(state - 1, 0)] = 1.0
        transitions[state, 1, min(state + 1, 2)] = 1.0
    return transitions


def test_dense_round_trip():
    transitions = _chain_dense()
    transitions[0, 1] = [0.2, 0.8, 0.0]
    mdp = mdp_from_dense(transitions, [-1.0, -1.0, 0.0], [2], 0.9)
    np.testing.assert_allclose(dense_transitions(mdp), transitions, atol=1e-7)
    assert mdp.next_state.shape == (3, 2, 2)
    assert bool(mdp.terminal[2]) and not bool(mdp.terminal[0])


@pytest.mark.parametrize("gamma", [0.0, 1.0, -0.5, 1.5, float("nan")])
def test_gamma_outside_unit_interval(gamma):
    with pytest.raises(ValueError, match="gamma"):
        mdp_from_dense(_chain_dense(), [-1.0, -1.0, 0.0], [2], gamma)


def test_rows_must_sum_to_one():
    transitions = _chain_dense()
    transitions[1, 0, 0] = 0.5
    with pytest.raises(ValueError, match=r"prob rows must sum to 1: row \(state 1, action 0\)"):
        mdp_from_dense(transitions, [-1.0, -1.0, 0.0], [2], 0.9)


def test_terminal_rows_are_not_checked():
    transitions = _chain_dense()
    transitions[2] = 0.0  # the reference code's all-zero goal rows
    mdp = mdp_from_dense(transitions, [-1.0, -1.0, 0.0], [2], 0.9)
    assert mdp.n_states == 3


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"rewards": [-1.0, np.nan, 0.0]}, "rewards must be finite"),
        ({"rewards": [-1.0, 0.0]}, r"rewards must have shape \(3,\)"),
        ({"terminal": [3]}, "terminal state id 3 out of range"),
        ({"terminal": [0.5]}, "terminal must hold integer"),
    ],
)
def test_bad_arguments_are_named(kwargs, match):
    arguments = {"rewards": [-1.0, -1.0, 0.0], "terminal": [2], "gamma": 0.9, **kwargs}
    with pytest.raises(ValueError, match=match):
        mdp_from_dense(_chain_dense(), **arguments)


def test_successor_validation():
    next_state = np.zeros((2, 1, 1), dtype=int)
    prob = np.ones((2, 1, 1))
    with pytest.raises(ValueError, match="next_state holds id 5"):
        mdp_from_successors(next_state + 5, prob, [0.0, 0.0], [], 0.9)
    with pytest.raises(ValueError, match=r"prob must lie in \[0, 1\]"):
        mdp_from_successors(next_state, prob * -1.0, [0.0, 0.0], [], 0.9)
    with pytest.raises(ValueError, match="prob must have shape"):
        mdp_from_successors(next_state, np.ones((2, 1, 2)), [0.0, 0.0], [], 0.9)
    with pytest.raises(ValueError, match="next_state must have shape"):
        mdp_from_successors(np.zeros((2, 1)), np.ones((2, 1)), [0.0, 0.0], [], 0.9)


def test_siblings_are_the_states_that_share_a_predecessor():
    # 2 x 3, deterministic moves, walls keep the agent in place. State 0 (a corner) is
    # reached from 0 (bumping), 1 and 3, whose successors are {0, 1, 3}, {0, 1, 2, 4} and
    # {0, 3, 4}: its siblings are 1, 2, 3 and 4, never 5 (two steps away from every predecessor).
    environment = gridworld(2, 3, goal=[(1, 2)], start=[(0, 0)], slip=0.0, gamma=0.9)
    partners, degree = sibling_states(environment.mdp.next_state, environment.mdp.prob)
    assert degree[0] == 4
    np.testing.assert_array_equal(partners[0, :4], [1, 2, 3, 4])
    assert partners.shape == (6, degree.max())
    for state in range(6):
        assert state not in partners[state, : degree[state]]
        # The relation is symmetric.
        for other in partners[state, : degree[state]]:
            assert state in partners[other, : degree[other]]


def test_siblings_of_a_large_grid_match_a_loop_over_its_states():
    environment = gridworld(7, 9, goal=[(0, 0)], start=[(6, 8)], slip=0.1, gamma=0.9)
    next_state, prob = np.asarray(environment.mdp.next_state), np.asarray(environment.mdp.prob)
    expected = [set() for _ in range(environment.mdp.n_states)]
    for state in range(environment.mdp.n_states):
        successors = set(next_state[state][prob[state] > 0].tolist())
        for k in successors:
            expected[k] |= successors - {k}
    partners, degree = sibling_states(next_state, prob)
    for k, siblings in enumerate(expected):
        assert set(partners[k, : degree[k]].tolist()) == siblings
