"""Reading an untrusted transition table ``P[s][a] = [(p, s', r, terminated), ...]`` (no Gymnasium needed)."""

from __future__ import annotations

import numpy as np
import pytest

from bicrl.envs.transition_table import MAX_OUTCOMES, read_transition_table, transition_table_of_env

# Two states, two actions: from 0, action 0 stays, action 1 reaches 1 with probability 0.75; 1 is a self-loop.
TABLE = {
    0: {0: [(1.0, 0, -1.0, False)], 1: [(0.25, 0, -1.0, False), (0.75, 1, 5.0, True)]},
    1: {0: [(1.0, 1, 0.0, True)], 1: [(1.0, 1, 0.0, True)]},
}


def test_a_table_becomes_padded_arrays_in_its_order():
    table = read_transition_table(TABLE)
    assert table.next_state.shape == (2, 2, 2)
    np.testing.assert_array_equal(table.next_state[0, 1], [0, 1])
    np.testing.assert_allclose(table.prob[0, 1], [0.25, 0.75])
    np.testing.assert_allclose(table.reward[0, 1], [-1.0, 5.0])
    np.testing.assert_array_equal(table.terminated[0, 1], [False, True])
    # Padding: probability 0, state 0, reward 0, not terminated.
    assert table.prob[0, 0, 1] == 0 and table.next_state[0, 0, 1] == 0 and not table.terminated[0, 0, 1]
    np.testing.assert_allclose(table.prob.sum(axis=-1), 1.0)


def test_lists_and_numpy_scalars_are_read_like_dicts():
    as_lists = [
        [[(np.float64(p), np.int64(s), np.float32(r), np.bool_(t)) for p, s, r, t in TABLE[s][a]] for a in (0, 1)]
        for s in (0, 1)
    ]
    for got, want in zip(read_transition_table(as_lists), read_transition_table(TABLE), strict=True):
        np.testing.assert_array_equal(got, want)


def _with(state, action, outcomes):
    table = {s: dict(actions) for s, actions in TABLE.items()}
    table[state][action] = outcomes
    return table


@pytest.mark.parametrize(
    ("table", "fragment"),
    [
        ({}, "P: must hold 1 to"),
        ({0: TABLE[0], 2: TABLE[1]}, "P: keys must be the integers 0..1"),
        ({0: TABLE[0], True: TABLE[1]}, "P: keys must be the integers"),
        ("P", "P: must be a dict or list, got str"),
        ({0: TABLE[0], 1: {0: TABLE[1][0]}}, "P[1]: has 1 actions, but P[0] has 2"),
        ({0: {}, 1: {}}, "P[0]: must hold at least one action"),
        (_with(0, 0, []), "P[0][0]: must hold 1 to"),
        (_with(0, 0, [(1.0, 0, 0.0, False)] * (MAX_OUTCOMES + 1)), "P[0][0]: must hold 1 to"),
        (_with(0, 0, [(1.0, 0, 0.0)]), "P[0][0][0]: must be a (probability, next_state, reward, terminated) tuple"),
        (_with(0, 0, ["abcd"]), "P[0][0][0]: must be a (probability"),
        (_with(0, 0, [(1.5, 0, 0.0, False)]), "P[0][0][0] probability: must lie in [0, 1], got 1.5"),
        (_with(0, 0, [(float("nan"), 0, 0.0, False)]), "P[0][0][0] probability: must be finite"),
        (_with(0, 0, [("1", 0, 0.0, False)]), "P[0][0][0] probability: must be a real number"),
        (_with(0, 0, [(0.5, 0, 0.0, False)]), "P[0][0]: probabilities must sum to 1, got 0.5"),
        (_with(0, 0, [(1.0, 2, 0.0, False)]), "P[0][0][0] next_state: state id 2 out of range [0, 2)"),
        (_with(0, 0, [(1.0, 1.0, 0.0, False)]), "P[0][0][0] next_state: must be an integer state id"),
        (_with(0, 0, [(1.0, True, 0.0, False)]), "P[0][0][0] next_state: must be an integer state id"),
        (_with(0, 0, [(1.0, 0, float("inf"), False)]), "P[0][0][0] reward: must be finite"),
        (_with(0, 0, [(1.0, 0, None, False)]), "P[0][0][0] reward: must be a real number"),
        (_with(0, 0, [(1.0, 0, 0.0, 1)]), "P[0][0][0] terminated: must be a bool"),
    ],
)
def test_an_invalid_table_is_refused_naming_the_entry(table, fragment):
    with pytest.raises(ValueError) as info:
        read_transition_table(table)
    assert str(info.value).startswith(fragment), str(info.value)


class _Space:
    def __init__(self, n):
        self.n = n


class _Env:
    def __init__(self, table, n_states=2, n_actions=2):
        self.unwrapped = self
        self.P = table
        self.observation_space, self.action_space = _Space(n_states), _Space(n_actions)


def test_an_env_is_read_through_unwrapped_and_checked_against_its_spaces():
    assert transition_table_of_env(_Env(TABLE)).n_states == 2
    with pytest.raises(ValueError, match=r"^env.unwrapped.observation_space: has n = 3, but env.unwrapped.P has 2"):
        transition_table_of_env(_Env(TABLE, n_states=3))
    with pytest.raises(ValueError, match=r"^env.unwrapped.action_space: has n = 4"):
        transition_table_of_env(_Env(TABLE, n_actions=4))
    with pytest.raises(ValueError, match=r"^env.unwrapped.P\[0\]\[1\]: probabilities must sum to 1"):
        transition_table_of_env(_Env(_with(0, 1, [(0.5, 0, 0.0, False)])))


def test_an_env_without_a_table_is_refused():
    with pytest.raises(ValueError, match=r"^env: object has no transition table unwrapped.P"):
        transition_table_of_env(object())
