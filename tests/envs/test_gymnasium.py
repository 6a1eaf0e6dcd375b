"""Gymnasium's tabular environments as bicrl MDPs (:mod:`bicrl.envs.gymnasium`)."""

from __future__ import annotations

import subprocess
import sys

import gymnasium
import numpy as np
import pytest

from bicrl.envs.gymnasium import (
    environment_of_env,
    make_tabular_env,
    state_rewards_and_terminal,
    tabular_mdp,
)
from bicrl.envs.transition_table import read_transition_table, transition_table_of_env
from bicrl.model.mdp import dense_transitions
from bicrl.model.planning import value_iteration


def _dense_from_table(env) -> np.ndarray:
    """``P(s' | s, a)`` summed from ``env.unwrapped.P`` directly (independent of the reader)."""
    n_states, n_actions = len(env.unwrapped.P), len(env.unwrapped.P[0])
    dense = np.zeros((n_states, n_actions, n_states))
    for state, actions in env.unwrapped.P.items():
        for action, outcomes in actions.items():
            for probability, successor, _, _ in outcomes:
                dense[state, action, successor] += probability
    return dense


@pytest.mark.parametrize("map_name", ["4x4", "8x8"])
def test_frozen_lake_becomes_its_mdp(map_name):
    env = gymnasium.make("FrozenLake-v1", map_name=map_name, is_slippery=True)
    mdp = tabular_mdp(env, gamma=0.9)
    desc = env.unwrapped.desc.ravel()
    np.testing.assert_allclose(dense_transitions(mdp), _dense_from_table(env), atol=1e-6)
    # Holes and the goal end the episode; the goal alone pays 1 on entering.
    np.testing.assert_array_equal(np.asarray(mdp.terminal), np.isin(desc, [b"H", b"G"]))
    np.testing.assert_array_equal(np.asarray(mdp.rewards), (desc == b"G").astype(float))
    np.testing.assert_array_equal(environment_of_env(env).start_states, np.flatnonzero(desc == b"S"))


def _environment_q(env, gamma: float, n_sweeps: int = 2000) -> np.ndarray:
    """The environment's own optimal Q (transition rewards, episodes ending on ``terminated``), in NumPy."""
    table = read_transition_table(env.unwrapped.P)
    values = np.zeros(table.n_states)
    for _ in range(n_sweeps):
        continuation = np.where(table.terminated, 0.0, values[table.next_state])
        q = np.sum(table.prob * (table.reward + gamma * continuation), axis=-1)
        values = q.max(axis=1)
    return q


@pytest.mark.usefixtures("float64")
def test_bicrl_action_values_are_the_environments_scaled_by_gamma():
    # The module's claim: Q_bicrl(s, a) = R(s) + gamma * Q_env(s, a) on every non-terminal state.
    env = gymnasium.make("FrozenLake-v1", is_slippery=True)
    gamma = 0.9
    mdp = tabular_mdp(env, gamma=gamma)
    q_bicrl = np.asarray(value_iteration(mdp, mdp.rewards).q_values)
    expected = np.asarray(mdp.rewards)[:, None] + gamma * _environment_q(env, gamma)
    live = ~np.asarray(mdp.terminal)
    np.testing.assert_allclose(q_bicrl[live], expected[live], atol=1e-8)


def test_taxi_needs_state_rewards_and_has_four_reachable_drop_off_states():
    env = gymnasium.make("Taxi-v4")
    with pytest.raises(ValueError, match=r"rewards depend on more than the state entered.*choose them with rewards"):
        tabular_mdp(env)
    mdp = tabular_mdp(env, rewards=np.full(500, -1.0))
    assert mdp.next_state.shape == (500, 6, 1)
    terminal = np.flatnonzero(np.asarray(mdp.terminal))
    # A successful drop-off: the taxi on the destination's square, the passenger delivered there.
    decoded = [tuple(env.unwrapped.decode(state)) for state in terminal]
    locations = env.unwrapped.locs
    assert sorted((row, col, dest) for row, col, passenger, dest in decoded if passenger == dest) == sorted(
        (*locations[dest], dest) for dest in range(4)
    )
    assert len(terminal) == 4


def test_raw_cliff_walking_names_the_start_state_entered_with_two_rewards():
    with pytest.raises(ValueError, match=r"^env.unwrapped.P: state 36 is entered with reward -100 .* and -1 "):
        tabular_mdp(gymnasium.make("CliffWalking-v1"))


def test_a_state_entered_ending_and_continuing_is_refused():
    table = read_transition_table(
        {
            0: {0: [(1.0, 1, 0.0, True)], 1: [(1.0, 1, 0.0, False)]},
            1: {0: [(1.0, 1, 0.0, False)], 1: [(1.0, 0, 0.0, False)]},
        }
    )
    with pytest.raises(ValueError, match=r"state 1 is entered by a transition that ends the episode and by one"):
        state_rewards_and_terminal(table, [0])


def test_unreachable_states_get_reward_zero_and_stay_non_terminal():
    # State 2 is entered only from itself, never from a reachable state.
    table = read_transition_table(
        {
            0: {0: [(1.0, 1, 3.0, True)]},
            1: {0: [(1.0, 1, 0.0, True)]},
            2: {0: [(1.0, 2, 7.0, True)]},
        }
    )
    rewards, terminal = state_rewards_and_terminal(table, [0])
    np.testing.assert_array_equal(rewards, [0.0, 3.0, 0.0])
    np.testing.assert_array_equal(terminal, [False, True, False])


def test_start_states_and_rewards_are_validated():
    env = gymnasium.make("FrozenLake-v1")
    with pytest.raises(ValueError, match=r"^start_states: state id 16 out of range \[0, 16\)"):
        tabular_mdp(env, start_states=[16])
    with pytest.raises(ValueError, match=r"^start_states: must name at least one state"):
        tabular_mdp(env, start_states=[])
    with pytest.raises(ValueError, match=r"^rewards must have shape \(16,\)"):
        tabular_mdp(env, rewards=np.zeros(3))
    with pytest.raises(ValueError, match=r"^rewards must be finite"):
        tabular_mdp(env, rewards=np.full(16, np.nan))
    with pytest.raises(ValueError, match=r"^gamma must lie in \(0, 1\)"):
        tabular_mdp(env, gamma=1.0)


def test_make_refuses_ids_without_a_table_and_bad_kwargs():
    with pytest.raises(ValueError, match=r"^id: 'CartPole-v1' is not one of Gymnasium's toy-text environments"):
        make_tabular_env("CartPole-v1")
    with pytest.raises(ValueError, match=r"^id: Blackjack-v1 has no transition table"):
        make_tabular_env("Blackjack-v1")
    with pytest.raises(ValueError, match=r"^kwargs: render_mode: refused"):
        make_tabular_env("FrozenLake-v1", {"render_mode": "human"})
    with pytest.raises(ValueError, match=r"^kwargs: 'size': not a parameter of FrozenLake-v1"):
        make_tabular_env("FrozenLake-v1", {"size": 4})
    with pytest.raises(ValueError, match=r"^kwargs: desc: must be a JSON scalar"):
        make_tabular_env("FrozenLake-v1", {"desc": ["SF", "FG"]})
    with pytest.raises(ValueError, match=r"^kwargs: is_slippery: must be true or false"):
        make_tabular_env("CliffWalking-v1", {"is_slippery": 1})
    with pytest.raises(ValueError, match=r"^kwargs: success_rate: must be a number"):
        make_tabular_env("FrozenLake-v1", {"success_rate": "high"})
    with pytest.raises(ValueError, match=r"^kwargs: FrozenLake-v1 refuses \{'map_name': '9x9'\}: KeyError"):
        make_tabular_env("FrozenLake-v1", {"map_name": "9x9"})
    assert transition_table_of_env(make_tabular_env("Taxi-v4", {"is_rainy": True})).prob.shape == (500, 6, 3)


def test_without_gymnasium_the_error_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "gymnasium", None)  # makes `import gymnasium` raise ImportError
    with pytest.raises(
        ModuleNotFoundError,
        match=r"^make_tabular_env needs the gymnasium package: "
        r"pip install 'bicrl\[gymnasium\]'$",
    ):
        make_tabular_env("CliffWalking-v1")


def test_importing_bicrl_and_its_help_do_not_import_gymnasium():
    code = (
        "import sys, contextlib, io\n"
        "import bicrl, bicrl.io, bicrl.envs, bicrl.envs.gymnasium, bicrl.envs.cliff_walking\n"
        "from bicrl.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
        "    main(['--help'])\n"
        "assert 'gymnasium' not in sys.modules, 'gymnasium was imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_start_states_come_from_a_valid_initial_distribution():
    env = gymnasium.make("FrozenLake-v1")
    env.unwrapped.initial_state_distrib = np.full(16, 0.5 / 16)
    with pytest.raises(ValueError, match=r"^env.unwrapped.initial_state_distrib: must be finite, >= 0 and sum to 1"):
        tabular_mdp(env)
    env.unwrapped.initial_state_distrib = np.ones(3) / 3
    with pytest.raises(ValueError, match=r"^env.unwrapped.initial_state_distrib: must have shape \(16,\)"):
        tabular_mdp(env)
    del env.unwrapped.initial_state_distrib
    with pytest.raises(ValueError, match=r"has no unwrapped.initial_state_distrib: pass start_states"):
        tabular_mdp(env)
    assert environment_of_env(env, start_states=[4, 8]).start_states.tolist() == [4, 8]
