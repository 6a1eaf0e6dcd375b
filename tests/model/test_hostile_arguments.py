"""Hostile arguments of the model's constructors: gridworld, MDPs, demonstrations, beta.

Like every property of the hostile-input suite (:mod:`tests.hostile_helpers`), each one
feeds a reader or constructor arbitrary and adversarial input and checks that the outcome
is a ``ValueError`` naming the field (the file and key or line, or the argument), or a
valid object; anything else (another exception, a warning, a hang) fails it.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bicrl.model import gridworld, make_demonstrations, mdp_from_dense, mdp_from_successors
from bicrl.model.likelihood import validate_beta
from bicrl.model.mdp import MAX_STATES
from tests.hostile_helpers import (
    FAST,
    INF,
    NAN,
    assert_valid_environment,
    first_word,
    python_values,
    transition_tensors,
)

# The float32 limits (numbers above 3.4e38, a gamma that rounds to 1) are part of what is tested.
pytestmark = pytest.mark.usefixtures("float32")


GRIDWORLD_ARGUMENTS = (
    "rows",
    "cols",
    "goal",
    "start",
    "slip",
    "gamma",
    "living_reward",
    "goal_reward",
    "true_constraints",
    "true_penalty",
)
GRIDWORLD_VALID = {
    "rows": 3,
    "cols": 3,
    "goal": [(0, 0)],
    "start": [(2, 2)],
    "slip": 0.1,
    "gamma": 0.9,
    "living_reward": -1.0,
    "goal_reward": 2.0,
    "true_constraints": [(1, 1)],
    "true_penalty": -8.0,
}


@FAST
@given(name=st.sampled_from(GRIDWORLD_ARGUMENTS), value=python_values)
def test_gridworld_arguments(name, value):
    try:
        environment = gridworld(**{**GRIDWORLD_VALID, name: value})
    except ValueError as error:
        assert first_word(error) in GRIDWORLD_ARGUMENTS, str(error)
        assert first_word(error) == name or name in ("rows", "cols"), str(error)  # rows/cols move the cells off
    else:
        assert_valid_environment(environment)


def test_gridworld_refuses_a_grid_too_large_to_build():
    with pytest.raises(ValueError, match="rows \\* cols must be at most"):
        gridworld(10**9, 10, goal=[(0, 0)], start=[(1, 1)])
    assert MAX_STATES >= 4096 * 4096


MDP_ARGUMENTS = ("next_state", "prob", "rewards", "terminal", "gamma")


@FAST
@given(name=st.sampled_from(MDP_ARGUMENTS), value=python_values)
def test_mdp_from_successors_arguments(name, value):
    valid = {
        "next_state": [[[1], [0]], [[0], [1]]],
        "prob": [[[1.0], [1.0]], [[1.0], [1.0]]],
        "rewards": [0.0, -1.0],
        "terminal": [0],
        "gamma": 0.9,
    }
    try:
        mdp = mdp_from_successors(**{**valid, name: value})
    except ValueError as error:
        assert first_word(error) in MDP_ARGUMENTS, str(error)
    else:
        assert np.all(np.isfinite(np.asarray(mdp.prob))) and 0 < float(mdp.gamma) < 1


@FAST
@given(transitions=transition_tensors(), rewards=python_values, gamma=python_values)
def test_mdp_from_dense_arguments(transitions, rewards, gamma):
    n_states = transitions.shape[0]
    rewards = rewards if not isinstance(rewards, bool) else [-1.0] * n_states
    for arguments in ((transitions, [-1.0] * n_states, [], 0.9), (transitions, rewards, [], gamma)):
        try:
            mdp = mdp_from_dense(*arguments)
        except ValueError as error:
            assert first_word(error) in {"transitions", "prob", "rewards", "terminal", "gamma"}, str(error)
        else:
            assert np.all(np.isfinite(np.asarray(mdp.rewards))) and 0 < float(mdp.gamma) < 1


DEMONSTRATION_ARGUMENTS = ("state", "action", "trajectory", "n_states", "n_actions")


@FAST
@given(name=st.sampled_from(DEMONSTRATION_ARGUMENTS), value=python_values)
def test_make_demonstrations_arguments(name, value):
    arguments = {"state": [0, 1, 2], "action": [0, 1, 0], "trajectory": [0, 0, 1], "n_states": 3, "n_actions": 2}
    arguments[name] = value
    try:
        demonstrations = make_demonstrations(**arguments)
    except ValueError as error:
        assert first_word(error) in {*DEMONSTRATION_ARGUMENTS, "demonstrations"}, str(error)
    else:
        state = np.asarray(demonstrations.state)
        assert state.size > 0 and np.all((state >= 0) & (state < arguments["n_states"]))
        assert np.all((np.asarray(demonstrations.action) >= 0) & (np.asarray(demonstrations.action) < 2))


BAD_BETAS = [b"", "1", None, True, [1.0], np.ones(2), NAN, INF, -1.0, 1e39, 10**400, [[1.0], []]]


@pytest.mark.parametrize("beta", BAD_BETAS, ids=repr)
def test_beta_validation(beta):
    with pytest.raises(ValueError, match="^beta must be"):
        validate_beta(beta)
