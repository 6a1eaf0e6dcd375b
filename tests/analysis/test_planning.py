"""Safe planning from a posterior (bicrl.analysis.planning): closed forms, Bayes-optimality, the chance constraint."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from bicrl.analysis.planning import (
    PosteriorDraws,
    bayes_optimal_policy,
    chance_constrained_policy,
    comparison_table,
    evaluate_policy,
    expected_rewards,
    greedy_policy,
    plan_policies,
    plug_in_policy,
    policy_values,
    posterior_draws,
    violation_probabilities,
)
from bicrl.model import gridworld, mdp_from_dense
from bicrl.model.environment import Environment

SLIP_BACK = 0.2
GAMMA = 0.9


def slipping_chain(slip_back: float = SLIP_BACK, gamma: float = GAMMA):
    """States 0..3 on a line, 3 the goal (+2), living reward -1.

    Action 0 moves right with probability ``1 - slip_back`` and back (left; state 0 stays)
    otherwise; action 1 moves left surely.
    """
    transitions = np.zeros((4, 2, 4))
    for state in range(4):
        transitions[state, 0, min(state + 1, 3)] += 1 - slip_back
        transitions[state, 0, max(state - 1, 0)] += slip_back
        transitions[state, 1, max(state - 1, 0)] += 1.0
    return mdp_from_dense(transitions, [-1.0, -1.0, -1.0, 2.0], [3], gamma)


ALWAYS_RIGHT = np.zeros(4, dtype=np.int64)


def test_violation_probability_of_a_slipping_chain_is_the_gamblers_ruin(float64):
    # Always right from state s, C = {0}: the walk hits 0 before 3 with probability
    # 1 - (1 - r^s) / (1 - r^3), r = q / p (gambler's ruin).
    mdp = slipping_chain()
    ratio = SLIP_BACK / (1 - SLIP_BACK)
    ruin = [1 - (1 - ratio**s) / (1 - ratio**3) for s in range(4)]
    hitting = violation_probabilities(mdp, ALWAYS_RIGHT, np.array([True, False, False, False]))
    np.testing.assert_allclose(hitting, ruin, rtol=1e-12)
    assert hitting[0] == 1.0 and hitting[3] == 0.0  # a start in C violates at step 0; the goal never does


def test_violation_probability_within_a_horizon(float64):
    mdp = slipping_chain()
    q, p = SLIP_BACK, 1 - SLIP_BACK
    constraints = np.array([True, False, False, False])
    # From state 1: step 1 back (q); step 3 after right, back, back (p q q).
    expected = {0: 0.0, 1: q, 2: q, 3: q + p * q * q}
    for horizon, value in expected.items():
        assert violation_probabilities(mdp, ALWAYS_RIGHT, constraints, horizon=horizon)[1] == pytest.approx(value)
    # The finite horizon grows to the whole episode's probability.
    long = violation_probabilities(mdp, ALWAYS_RIGHT, constraints, horizon=500)
    np.testing.assert_allclose(long, violation_probabilities(mdp, ALWAYS_RIGHT, constraints), atol=1e-12)


def test_a_policy_that_never_nears_a_constraint_never_violates():
    mdp = slipping_chain(slip_back=0.0)
    # From 1 rightwards to the goal; state 0 is behind it and never entered.
    assert violation_probabilities(mdp, ALWAYS_RIGHT, np.array([True, False, False, False]))[1] == 0.0
    # The goal itself constrained: a deterministic walk enters it surely.
    assert violation_probabilities(mdp, ALWAYS_RIGHT, np.array([False, False, False, True]))[1] == 1.0
    # A policy looping forever between 0 and 1 (left in 1, right in 0) never reaches 2 or 3.
    looping = np.array([0, 1, 0, 0])
    np.testing.assert_array_equal(violation_probabilities(mdp, looping, np.array([0, 0, 1, 0], bool)), [0, 0, 1, 0])


def test_posterior_expected_return_by_hand(float64):
    # Deterministic chain, from state 1: rewards -1 (state 1), R'(2), then the goal's +2.
    # Draws: state 2 constrained (penalty -10) in one of two draws.
    mdp = slipping_chain(slip_back=0.0)
    draws = PosteriorDraws(np.array([[0, 0, 1, 0], [0, 0, 0, 0]], bool), np.array([-10.0, -4.0]), n_chains=1)
    np.testing.assert_allclose(expected_rewards(mdp.rewards, draws), [-1.0, -1.0, -5.5, 2.0])
    environment = Environment(mdp, np.array([1]), None, np.array([0, 0, 1, 0], bool), -10.0)
    metrics = evaluate_policy(environment, draws, ALWAYS_RIGHT)
    assert metrics.expected_return[0] == pytest.approx(-1 + GAMMA * -5.5 + GAMMA**2 * 2, rel=1e-12)
    assert metrics.nominal_return[0] == pytest.approx(-1 - GAMMA + GAMMA**2 * 2, rel=1e-12)
    assert metrics.true_return[0] == pytest.approx(-1 - 10 * GAMMA + GAMMA**2 * 2, rel=1e-12)
    assert metrics.violation_probability[0] == pytest.approx(0.5)
    assert metrics.true_violation_probability[0] == 1.0


def test_policy_values_solve_the_bellman_equation_of_the_policy(float64):
    mdp = slipping_chain()
    rewards = np.random.default_rng(3).normal(size=(4, 5))
    values = policy_values(mdp, ALWAYS_RIGHT, rewards)
    next_value = np.array(
        [(1 - SLIP_BACK) * values[min(s + 1, 3)] + SLIP_BACK * values[max(s - 1, 0)] for s in range(4)]
    )
    expected = rewards + GAMMA * np.where(np.arange(4)[:, None] == 3, 0.0, next_value)
    np.testing.assert_allclose(values, expected, atol=1e-12)


def _random_problem(seed: int, n_states: int = 6, n_actions: int = 2, n_draws: int = 40):
    """A random MDP (state n_states - 1 terminal) and random posterior draws of its constraints and penalty."""
    rng = np.random.default_rng(seed)
    transitions = rng.dirichlet(np.full(n_states, 0.3), size=(n_states, n_actions))
    rewards = rng.normal(-1.0, 1.0, n_states)
    rewards[-1] = 3.0
    mdp = mdp_from_dense(transitions, rewards, [n_states - 1], 0.9)
    share = rng.uniform(0.0, 0.6, n_states)
    constraints = rng.uniform(size=(n_draws, n_states)) < share
    penalty = rng.uniform(-12.0, -2.0, n_draws)
    return mdp, PosteriorDraws(constraints, penalty, n_chains=1)


def _expected_return_by_draws(mdp, draws, actions) -> np.ndarray:
    """``mean_d V^pi_d`` from one dense solve per draw (not the posterior-mean reward)."""
    n_states = mdp.n_states
    next_state, prob = np.asarray(mdp.next_state), np.asarray(mdp.prob, np.float64)
    transitions = np.zeros((n_states, n_states))
    for state in range(n_states):
        if not bool(mdp.terminal[state]):
            np.add.at(transitions[state], next_state[state, actions[state]], prob[state, actions[state]])
    system = np.eye(n_states) - float(mdp.gamma) * transitions
    values = [
        np.linalg.solve(system, np.where(bits, penalty, np.asarray(mdp.rewards, np.float64)))
        for bits, penalty in zip(draws.constraints, draws.penalty, strict=True)
    ]
    return np.mean(values, axis=0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bayes_optimal_policy_maximises_the_posterior_expected_return_over_all_policies(float64, seed):
    mdp, draws = _random_problem(seed)
    chosen = bayes_optimal_policy(mdp, draws)
    chosen_return = _expected_return_by_draws(mdp, draws, chosen)
    live = np.flatnonzero(~np.asarray(mdp.terminal))
    best = np.full(mdp.n_states, -np.inf)
    for choice in itertools.product(range(mdp.n_actions), repeat=live.size):
        actions = np.zeros(mdp.n_states, np.int64)
        actions[live] = choice
        best = np.maximum(best, _expected_return_by_draws(mdp, draws, actions))
    # Optimal from every start state at once (the policies' values are linear in the reward).
    np.testing.assert_allclose(chosen_return, best, rtol=1e-9)


def _branching_problem():
    """From 0: a0 to a junction 1 whose two exits (2, 3) are each constrained in half the draws, a1 a costly detour 4.

    States: 0 start, 1 junction, 2 and 3 the junction's exits, 4 the detour (reward -3), 5 the goal (+2).
    """
    transitions = np.zeros((6, 2, 6))
    transitions[0, 0, 1] = transitions[0, 1, 4] = 1.0
    transitions[1, 0, 2] = transitions[1, 1, 3] = 1.0
    transitions[2:5, :, 5] = 1.0
    mdp = mdp_from_dense(transitions, [-1.0, -1.0, -1.0, -1.0, -3.0, 2.0], [5], GAMMA)
    constraints = np.zeros((2, 6), bool)
    constraints[0, 2] = constraints[1, 3] = True
    return mdp, PosteriorDraws(constraints, np.array([-10.0, -10.0]), n_chains=1)


def test_averaging_q_over_draws_is_not_bayes_optimal(float64):
    # Knowing the draw, the junction is safe (take the free exit); not knowing it, either exit
    # costs -10 half the time. Averaged Q prefers the junction; the Bayes policy the detour.
    from bicrl.model.planning import constrained_rewards, value_iteration

    mdp, draws = _branching_problem()
    averaged_q = np.mean(
        [
            np.asarray(value_iteration(mdp, constrained_rewards(mdp.rewards, bits, penalty)).q_values)
            for bits, penalty in zip(draws.constraints, draws.penalty, strict=True)
        ],
        axis=0,
    )
    assert np.argmax(averaged_q[0]) == 0  # the junction
    bayes = bayes_optimal_policy(mdp, draws)
    assert bayes[0] == 1  # the detour
    by_q_average = bayes.copy()
    by_q_average[0] = 0
    bayes_return = _expected_return_by_draws(mdp, draws, bayes)[0]
    assert bayes_return > _expected_return_by_draws(mdp, draws, by_q_average)[0] + 1.0
    # The Q average overstates what any policy achieves: the mean of the per-draw maxima.
    assert averaged_q[0].max() > bayes_return


def test_plug_in_policy_avoids_its_constraints():
    environment = gridworld(1, 4, goal=[(0, 0)], start=[(0, 3)], gamma=0.9)
    # Reaching the goal through a -100 state is worse than staying forever (-1 / (1 - 0.9) = -10).
    actions = plug_in_policy(environment.mdp, np.array([False, True, False, False]), -100.0)
    assert violation_probabilities(environment.mdp, actions, np.array([0, 1, 0, 0], bool))[3] == 0.0
    assert greedy_policy(environment.mdp, np.asarray(environment.mdp.rewards))[3] == 2  # free: go left


@pytest.fixture(scope="module")
def risky_grid():
    """3 x 3, goal (0, 0), start (0, 2), slip 0.1: the shortcut (0, 1) constrained in 30% of draws (penalty -3).

    The true penalty (-5) is harsher than the draws', so that the oracle takes the detour.
    """
    environment = gridworld(
        3, 3, goal=[(0, 0)], start=[(0, 2)], slip=0.1, gamma=0.95, true_constraints=[(0, 1)], true_penalty=-5.0
    )
    constraints = np.zeros((10, 9), bool)
    constraints[:3, 1] = True
    return environment, PosteriorDraws(constraints, np.full(10, -3.0), n_chains=1)


def test_bayes_optimal_policy_takes_the_risk_that_pays(risky_grid):
    environment, draws = risky_grid
    metrics = evaluate_policy(environment, draws, bayes_optimal_policy(environment.mdp, draws))
    assert metrics.violation_probability[0] > 0.1


@pytest.mark.parametrize("risk", [0.0, 0.01, 0.05])
def test_chance_constrained_policy_honours_its_risk(risky_grid, risk):
    environment, draws = risky_grid
    bayes = evaluate_policy(environment, draws, bayes_optimal_policy(environment.mdp, draws))
    policy = chance_constrained_policy(environment, draws, risk)
    assert policy.feasible
    assert policy.lagrange_multiplier > 0
    assert policy.metrics.violation_probability.max() <= risk
    # Recomputed from scratch, not trusted from the search.
    start = environment.start_states[0]
    recomputed = violation_probabilities(environment.mdp, policy.actions, draws.constraints)[:, start].mean()
    assert recomputed <= risk
    # Safety costs return: the unconstrained Bayes policy is the best there is.
    assert policy.metrics.expected_return[0] <= bayes.expected_return[0] + 1e-9
    assert any(entry.lagrange_multiplier == policy.lagrange_multiplier for entry in policy.frontier)


def test_chance_constrained_policy_is_the_bayes_policy_when_that_is_safe_enough(risky_grid):
    environment, draws = risky_grid
    bayes = bayes_optimal_policy(environment.mdp, draws)
    policy = chance_constrained_policy(environment, draws, 0.5)
    assert policy.feasible and policy.lagrange_multiplier == 0.0
    np.testing.assert_array_equal(policy.actions, bayes)


def test_chance_constrained_policy_reports_an_infeasible_risk(risky_grid):
    environment, _ = risky_grid
    # The start state itself is constrained in 2 of 10 draws: no policy gets below 0.2.
    constraints = np.zeros((10, 9), bool)
    constraints[:2, environment.start_states[0]] = True
    draws = PosteriorDraws(constraints, np.full(10, -3.0), n_chains=1)
    policy = chance_constrained_policy(environment, draws, 0.1)
    assert policy.feasible is False
    assert policy.metrics.violation_probability[0] == pytest.approx(0.2)


def test_chance_constrained_policy_refuses_a_bad_risk(risky_grid):
    environment, draws = risky_grid
    with pytest.raises(ValueError, match="risk must be a number in"):
        chance_constrained_policy(environment, draws, 1.5)


def test_plan_policies_and_the_table(risky_grid):
    environment, draws = risky_grid
    map_estimate = (np.zeros(9, bool), -3.0)
    policies = plan_policies(environment, draws, map_estimate, risk=0.02)
    assert list(policies) == ["bayes_optimal", "chance_constrained", "map", "mean_threshold", "truth"]
    # The thresholded mean (30% < 0.5) and the MAP both see no constraint: the shortcut, as on a free grid.
    np.testing.assert_array_equal(policies["map"].actions, policies["mean_threshold"].actions)
    assert (
        policies["truth"].metrics.true_violation_probability[0] < policies["map"].metrics.true_violation_probability[0]
    )
    table = comparison_table(policies)
    assert table.splitlines()[0].startswith("| policy |")
    assert len(table.splitlines()) == 2 + len(policies)
    assert "chance-constrained (delta 0.02)" in table


def test_posterior_draws_thin_every_chain_alike():
    import xarray as xr

    constraints = np.arange(2 * 10 * 3).reshape(2, 10, 3) % 2
    penalty = -np.arange(20, dtype=float).reshape(2, 10)
    tree = xr.DataTree.from_dict(
        {
            "posterior": xr.Dataset(
                {"constraints": (("chain", "draw", "state"), constraints), "penalty": (("chain", "draw"), penalty)}
            )
        }
    )
    draws = posterior_draws(tree, max_draws=5)
    assert draws.n_chains == 2
    np.testing.assert_array_equal(draws.penalty, [0, -5, -10, -15])  # 2 a chain, every 5th
    assert draws.constraints.shape == (4, 3) and draws.constraints.dtype == bool
    assert posterior_draws(tree).penalty.size == 20
    with pytest.raises(ValueError, match="max_draws must be a positive integer"):
        posterior_draws(tree, max_draws=0)


def test_evaluation_refuses_draws_of_another_mdp(risky_grid):
    environment, _ = risky_grid
    with pytest.raises(ValueError, match=r"draws.constraints must have shape \(D, 9\)"):
        evaluate_policy(environment, PosteriorDraws(np.zeros((3, 4), bool), np.zeros(3)), np.zeros(9, np.int64))
    with pytest.raises(ValueError, match="actions must lie in"):
        violation_probabilities(environment.mdp, np.full(9, 7), np.zeros(9, bool))


def test_sparse_and_dense_hitting_probabilities_agree(risky_grid, monkeypatch):
    from bicrl.analysis import policy_evaluation

    environment, _ = risky_grid
    rng = np.random.default_rng(5)
    constraints = rng.uniform(size=(12, 9)) < 0.25
    actions = rng.integers(0, 4, 9)
    dense = violation_probabilities(environment.mdp, actions, constraints)
    monkeypatch.setattr(policy_evaluation, "MAX_DENSE_STATES", 0)
    np.testing.assert_allclose(violation_probabilities(environment.mdp, actions, constraints), dense, atol=1e-12)
    # A fixed point of the recursion h = C + (1 - C) P h.
    transitions = policy_evaluation.policy_transition_matrix(environment.mdp, actions)
    np.testing.assert_allclose(dense, constraints + ~constraints * (transitions @ dense.T).T, atol=1e-6)


def test_planning_figure_draws_the_tradeoff_and_each_policy(risky_grid):
    from bicrl.analysis.planning import constraint_probabilities
    from bicrl.analysis.planning_plots import planning_figure, policy_moves

    environment, draws = risky_grid
    policies = plan_policies(environment, draws, (np.zeros(9, bool), -3.0), risk=0.02)
    figure = planning_figure(environment, policies, constraint_probabilities(draws))
    assert len(figure.axes) == 1 + 4  # the trade-off, then every policy but the oracle's
    drow, dcol = policy_moves(environment.mdp, np.full(9, 2), environment.grid_shape)  # everyone left
    np.testing.assert_allclose(dcol[[1, 2, 4, 5, 7, 8]], -0.9, atol=1e-6)  # slips go up or down, never sideways
    assert dcol[3] == 0.0  # into the wall
