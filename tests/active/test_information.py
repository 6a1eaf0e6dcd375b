"""The information score of a query: exact against enumeration of answer sequences."""

import itertools
import math

import jax
import numpy as np
import pytest

from bicrl.active.information import answer_counts, information_scores, policy_information
from bicrl.model import gridworld
from bicrl.model.draw_policies import log_policies_of_draws


def _brute_force_information(log_policies, n_answers):
    """I(a_1..a_M; theta) by summing over every answer sequence, float64 numpy."""
    policies = np.exp(np.asarray(log_policies, np.float64))  # (D, S, A)
    n_draws, n_states, n_actions = policies.shape
    information = np.zeros(n_states)
    for s in range(n_states):
        marginal_entropy = 0.0
        conditional_entropy = 0.0
        for sequence in itertools.product(range(n_actions), repeat=n_answers):
            per_draw = np.prod(policies[:, s, list(sequence)], axis=1)  # (D,)
            mean = per_draw.mean()
            if mean > 0:
                marginal_entropy -= mean * np.log(mean)
            positive = per_draw > 0
            conditional_entropy -= np.sum(per_draw[positive] * np.log(per_draw[positive])) / n_draws
        information[s] = marginal_entropy - conditional_entropy
    return information


@pytest.mark.parametrize(("n_answers", "n_actions"), [(1, 4), (3, 4), (10, 4), (2, 5), (4, 1)])
def test_answer_counts_are_every_count_vector_once_with_its_number_of_orders(n_answers, n_actions):
    counts, log_multinomial = answer_counts(n_answers, n_actions)
    assert counts.shape == (math.comb(n_answers + n_actions - 1, n_actions - 1), n_actions)
    assert np.all(counts.sum(axis=1) == n_answers) and np.all(counts >= 0)
    assert len({tuple(row) for row in counts}) == counts.shape[0]
    # Every one of the A^M sequences has exactly one count vector.
    np.testing.assert_allclose(np.exp(log_multinomial).sum(), n_actions**n_answers, rtol=1e-9)


@pytest.mark.parametrize(("n_answers", "n_actions"), [(0, 4), (1, 0), (True, 4), (200, 6)])
def test_bad_query_sizes_are_value_errors(n_answers, n_actions):
    with pytest.raises(ValueError, match="n_answers|n_actions|count vectors"):
        answer_counts(n_answers, n_actions)


@pytest.mark.parametrize("n_answers", [1, 2, 3])
def test_information_equals_the_sum_over_answer_sequences(float64, n_answers):
    rng = np.random.default_rng(n_answers)
    logits = rng.normal(size=(6, 4, 3)) * 2.0
    logits[:, 3] = logits[0, 3]  # state 3: every draw has the same policy
    log_policies = logits - np.log(np.exp(logits).sum(axis=-1, keepdims=True))
    expected = _brute_force_information(log_policies, n_answers)
    got = np.asarray(policy_information(log_policies, n_answers))
    np.testing.assert_allclose(got, expected, atol=1e-10)
    assert got[3] == pytest.approx(0.0, abs=1e-12)
    # More answers never tell less, and never more than the answers' own entropy or log(#draws).
    assert np.all(got <= min(n_answers * np.log(3), np.log(6)) + 1e-12)


def test_more_answers_tell_more_but_with_diminishing_returns(float64):
    rng = np.random.default_rng(0)
    logits = rng.normal(size=(8, 5, 4))
    log_policies = logits - np.log(np.exp(logits).sum(axis=-1, keepdims=True))
    scores = np.stack([np.asarray(policy_information(log_policies, m)) for m in (1, 2, 4, 8)])
    assert np.all(np.diff(scores, axis=0) > 0)
    assert np.all(np.diff(scores, axis=0)[-1] < np.diff(scores, axis=0)[0] * 4)  # 4 more answers vs 1 more
    assert np.all(scores[-1] <= np.log(8) + 1e-12)


def test_a_deterministic_answer_is_handled_without_nan(float64):
    # beta Q far apart: probabilities 0 in float64 (log -inf) must count as 0, not NaN.
    log_policies = np.array([[[0.0, -np.inf]], [[np.log(0.5), np.log(0.5)]]])
    got = np.asarray(policy_information(log_policies, 2))
    np.testing.assert_allclose(got, _brute_force_information(log_policies, 2), atol=1e-12)


def test_answers_inform_at_the_neighbours_of_an_uncertain_state_more_than_at_the_state_itself():
    # Half the draws constrain the centre of a 3 x 3 grid: an answer at the centre weighs the
    # rewards of its successors, its own reward shifts all its actions alike (issue 15).
    environment = gridworld(3, 3, goal=[(0, 0)], start=[(2, 2)], slip=0.1, gamma=0.9)
    centre = 4
    constraints = np.zeros((8, 9), np.int32)
    constraints[::2, centre] = 1
    penalty = np.full(8, -8.0, np.float32)
    scores = information_scores(environment.mdp, constraints, penalty, beta=2.0, n_answers=5)
    assert scores.shape == (9,) and np.all(np.isfinite(scores)) and np.all(scores >= 0)
    neighbours = [1, 3, 5, 7]
    assert scores[neighbours].max() > 5 * scores[centre]
    assert scores[0] == pytest.approx(0.0, abs=1e-5)  # the goal is terminal: one answer whatever C


def test_scores_match_the_log_policies_of_the_draws():
    environment = gridworld(3, 3, goal=[(0, 0)], start=[(2, 2)], slip=0.1, gamma=0.9)
    rng = np.random.default_rng(3)
    constraints = rng.integers(0, 2, size=(70, 9)).astype(np.int32)  # more than one solve block
    penalty = -rng.uniform(1, 20, size=70).astype(np.float32)
    log_policies, converged = log_policies_of_draws(environment.mdp, constraints, penalty, beta=1.0)
    assert log_policies.shape == (70, 9, 4) and converged.all()
    expected = np.asarray(jax.jit(policy_information, static_argnums=1)(log_policies, 3))
    np.testing.assert_allclose(information_scores(environment.mdp, constraints, penalty, 1.0, 3), expected, rtol=1e-5)
