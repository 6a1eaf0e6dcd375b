"""Active constraint learning (Algorithm 2): query selection, experts, the loop and its warm start."""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest

from bicrl.active import (
    active_learning,
    active_learning_batch,
    boltzmann_expert,
    final_posterior_datatree,
    replay_expert,
    select_query_state,
)
from bicrl.active.information import information_scores
from bicrl.active.loop import INFORMATION_DRAWS
from bicrl.analysis.convergence import convergence
from bicrl.analysis.summary import map_constraints, posterior_mean_constraints, state_vector
from bicrl.model import (
    boltzmann_policy,
    constrained_rewards,
    gridworld,
    make_problem,
    simulate_boltzmann_demonstrations,
)
from bicrl.model.planning import value_iteration
from bicrl.samplers.batch import grid_walk_batch_sampler
from bicrl.samplers.run_settings import make_run_settings
from tests.conftest import true_constraint_vector

# The tests of today's Grid-Walk rounds (batched, pinned by rebuilding a round by hand) name the kernel;
# the gibbs rounds (the default) have tests of their own below.
GRID_WALK = "gridwalk"
STEPS = 200
CHAINS = 2
QUERIES = 3
PAIRS = 4


def _environment():
    return gridworld(
        3, 3, goal=[(0, 0)], start=[(2, 2)], slip=0.1, gamma=0.9, true_constraints=[(1, 1)], true_penalty=-8.0
    )


def _demonstrations(environment, n_trajectories=3, seed=0):
    return simulate_boltzmann_demonstrations(
        jax.random.key(seed),
        environment.mdp,
        true_constraint_vector(environment),
        environment.true_penalty,
        1.0,
        n_trajectories,
        environment.start_states,
    )


def _expert(environment, beta=1.0):
    return boltzmann_expert(environment.mdp, environment.true_constraints, environment.true_penalty, beta)


@pytest.fixture(scope="module")
def experiment():
    environment = _environment()
    demonstrations = _demonstrations(environment)
    result = active_learning(
        make_problem(environment.mdp, demonstrations),
        _expert(environment),
        make_run_settings(num_samples=STEPS, num_chains=CHAINS, seed=3),
        sampler=GRID_WALK,
        n_queries=QUERIES,
        pairs_per_query=PAIRS,
        strategy="variance",  # the paper's Algorithm 2
        true_constraints=environment.true_constraints,
    )
    return environment, demonstrations, result


# --------------------------------------------------------------------------- query selection


def test_variance_picks_the_largest_p_times_one_minus_p():
    counts = np.array([0, 10, 50, 90, 100, 49])
    candidates = np.ones(6, bool)
    for key in jax.random.split(jax.random.key(0), 20):
        assert select_query_state(counts, 100, candidates, "variance", key) == 2


def test_variance_ties_are_broken_at_random_and_exactly():
    # k (n - k) is the same for k = 30 and k = 70: an exact tie, however the mean would round.
    counts = np.array([30, 70, 30, 10, 0])
    candidates = np.array([True, True, False, True, True])
    picks = [
        select_query_state(counts, 100, candidates, "variance", key) for key in jax.random.split(jax.random.key(1), 60)
    ]
    assert set(picks) == {0, 1}  # state 2 ties too but is not a candidate
    assert picks == [
        select_query_state(counts, 100, candidates, "variance", key) for key in jax.random.split(jax.random.key(1), 60)
    ]


def test_random_draws_uniformly_among_candidates_only():
    counts = np.zeros(5, np.int64)
    candidates = np.array([False, True, True, False, True])
    keys = jax.random.split(jax.random.key(2), 3000)
    picks = np.array([select_query_state(counts, 10, candidates, "random", key) for key in keys])
    assert set(picks.tolist()) == {1, 2, 4}
    frequency = np.array([np.mean(picks == state) for state in (1, 2, 4)])
    assert np.all(np.abs(frequency - 1 / 3) < 4 * np.sqrt((1 / 3) * (2 / 3) / picks.size))


def test_information_strategy_asks_at_the_largest_score_among_the_candidates_ties_drawn_uniformly():
    counts = np.zeros(5, np.int64)
    candidates = np.array([True, True, False, True, True])
    scores = np.array([0.1, 0.7, 9.0, 0.7, 0.2])  # state 2 scores highest but may not be asked
    picks = np.array(
        [
            select_query_state(counts, 10, candidates, "information", key, scores)
            for key in jax.random.split(jax.random.key(3), 80)
        ]
    )
    assert set(picks.tolist()) == {1, 3}
    assert abs(np.mean(picks == 1) - 0.5) < 4 * np.sqrt(0.25 / picks.size)


@pytest.mark.parametrize("scores", [np.ones(4), np.array([0.1, np.nan, 0.2, 0.3, 0.1])])
def test_information_scores_of_the_wrong_shape_or_not_finite_are_refused(scores):
    with pytest.raises(ValueError, match="information must hold a finite score"):
        select_query_state(np.zeros(5), 10, np.ones(5, bool), "information", jax.random.key(0), scores)


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        ((np.zeros(3), 10, np.ones(3, bool), "entropy"), "strategy"),
        ((np.zeros(3), 10, np.zeros(3, bool), "random"), "candidates"),
        ((np.zeros(3), 10, np.ones(4, bool), "random"), "candidates"),
        ((np.array([0, 11, 0]), 10, np.ones(3, bool), "variance"), "constraint_counts"),
        ((np.zeros(3), 10, np.ones(3, bool), "information"), "needs the information scores"),
    ],
)
def test_select_query_state_rejects_bad_arguments(arguments, message):
    with pytest.raises(ValueError, match=message):
        select_query_state(*arguments, jax.random.key(0))


# --------------------------------------------------------------------------- experts


def test_boltzmann_expert_draws_from_the_softmax_policy():
    environment = _environment()
    expert = _expert(environment, beta=2.0)
    mdp = environment.mdp
    rewards = constrained_rewards(mdp.rewards, jnp.asarray(true_constraint_vector(environment)), -8.0)
    policy = np.asarray(boltzmann_policy(value_iteration(mdp, rewards).q_values, 2.0))
    n = 20000
    for state in (1, 5, 8):
        actions = expert(state, n, jax.random.key(state))
        assert actions.shape == (n,) and actions.dtype == np.int64
        frequency = np.bincount(actions, minlength=4) / n
        tolerance = 4 * np.sqrt(policy[state] * (1 - policy[state]) / n) + 1e-12
        assert np.all(np.abs(frequency - policy[state]) <= tolerance), (frequency, policy[state])
    np.testing.assert_array_equal(expert(5, 10, jax.random.key(9)), expert(5, 10, jax.random.key(9)))


def test_boltzmann_expert_rejects_bad_arguments():
    environment = _environment()
    mdp = environment.mdp
    with pytest.raises(ValueError, match="constraints"):
        boltzmann_expert(mdp, np.zeros(8), -1.0)
    with pytest.raises(ValueError, match="penalty"):
        boltzmann_expert(mdp, np.zeros(9), np.nan)
    with pytest.raises(ValueError, match="beta"):
        boltzmann_expert(mdp, np.zeros(9), -1.0, beta=-2.0)
    expert = boltzmann_expert(mdp, np.zeros(9), -1.0)
    with pytest.raises(ValueError, match="state"):
        expert(9, 3, jax.random.key(0))
    with pytest.raises(ValueError, match="n must"):
        expert(2, 0, jax.random.key(0))


# --------------------------------------------------------------------------- the loop


def test_each_round_adds_one_query_of_pairs_at_a_non_terminal_state(experiment):
    environment, demonstrations, result = experiment
    metrics, queries = result.metrics, result.queries
    np.testing.assert_array_equal(metrics.round, np.arange(QUERIES + 1))
    np.testing.assert_array_equal(metrics.n_pairs, demonstrations.n_pairs + PAIRS * np.arange(QUERIES + 1))
    assert metrics.queried_state[0] == -1
    np.testing.assert_array_equal(queries.round, np.repeat(np.arange(1, QUERIES + 1), PAIRS))
    np.testing.assert_array_equal(queries.state, np.repeat(metrics.queried_state[1:], PAIRS))
    assert not np.any(np.asarray(environment.mdp.terminal)[queries.state])
    # The data are the initial pairs followed by the answers, query q in trajectory max(initial) + q.
    data = result.demonstrations
    n_initial = demonstrations.n_pairs
    np.testing.assert_array_equal(np.asarray(data.state[:n_initial]), np.asarray(demonstrations.state))
    np.testing.assert_array_equal(np.asarray(data.state[n_initial:]), queries.state)
    np.testing.assert_array_equal(np.asarray(data.action[n_initial:]), queries.action)
    base = int(np.max(np.asarray(demonstrations.trajectory)))
    np.testing.assert_array_equal(np.asarray(data.trajectory[n_initial:]), base + queries.round)
    assert result.posterior_mean.shape == (QUERIES + 1, 9)
    assert result.final_samples["constraints"].shape == (CHAINS, STEPS, 9)
    assert result.stop_reason == "budget" and result.n_queries_asked == QUERIES


def test_variance_queries_the_most_uncertain_state_of_the_previous_round(experiment):
    environment, _, result = experiment
    terminal = np.asarray(environment.mdp.terminal)
    for round_ in range(1, QUERIES + 1):
        draws = CHAINS * STEPS  # the query pools the round's chains
        counts = np.rint(result.posterior_mean[round_ - 1] * draws).astype(np.int64)
        score = np.where(terminal, -1, counts * (draws - counts))
        assert score[result.metrics.queried_state[round_]] == score.max()


def test_metrics_are_those_of_each_round_posterior(experiment):
    environment, _, result = experiment
    truth = environment.true_constraints
    metrics = result.metrics
    mean = result.posterior_mean
    np.testing.assert_allclose(metrics.variance_sum, np.sum(mean * (1 - mean), axis=1))
    last_top = np.argsort(-mean[-1], kind="stable")[: int(truth.sum())]
    assert metrics.top_m_tpr[-1] == np.mean(truth[last_top])
    # The MAP is the best of the chains' MAP estimates.
    best = int(np.argmax(result.final_map_log_joint))
    assert result.final_map_log_joint.shape == (CHAINS,)
    map_mask = result.final_map["constraints"][best].astype(bool)
    assert metrics.map_tpr[-1] == np.sum(map_mask & truth) / truth.sum()
    assert metrics.map_fpr[-1] == np.sum(map_mask & ~truth) / np.sum(~truth)
    np.testing.assert_allclose(metrics.map_tpr + metrics.map_fnr, 1.0)
    assert metrics.map_penalty[-1] == pytest.approx(float(result.final_map["penalty"][best]))
    assert metrics.penalty_mean[-1] == pytest.approx(float(np.mean(result.final_samples["penalty"])), rel=1e-5)
    assert np.all(metrics.wall_time > 0)


def test_same_seed_same_result_and_replay_reproduces_it(experiment):
    environment, demonstrations, result = experiment
    replayed = active_learning(
        make_problem(environment.mdp, demonstrations),
        replay_expert(result.queries),
        make_run_settings(num_samples=STEPS, num_chains=CHAINS, seed=3),
        sampler=GRID_WALK,
        n_queries=QUERIES,
        pairs_per_query=PAIRS,
        strategy="variance",
        true_constraints=environment.true_constraints,
    )
    for field in ("round", "state", "action"):
        np.testing.assert_array_equal(getattr(replayed.queries, field), getattr(result.queries, field))
    np.testing.assert_array_equal(replayed.posterior_mean, result.posterior_mean)
    np.testing.assert_array_equal(replayed.final_samples["penalty"], result.final_samples["penalty"])


def test_replay_expert_refuses_answers_it_does_not_hold(experiment):
    _, _, result = experiment
    expert = replay_expert(result.queries)
    first_state = int(result.queries.state[0])
    other = (first_state + 1) % 9
    with pytest.raises(ValueError, match="round 1 asked"):
        expert(other, PAIRS, jax.random.key(0))
    expert = replay_expert(result.queries)
    with pytest.raises(ValueError, match="round 1 asked 5 pairs"):
        expert(first_state, 5, jax.random.key(0))


@pytest.fixture(scope="module")
def informed():
    """The default strategy, several chains, no stopping rule: the run the stopping tests cut short."""
    environment = _environment()
    demonstrations = _demonstrations(environment, 2, seed=4)
    problem = make_problem(environment.mdp, demonstrations)
    settings = make_run_settings(num_samples=STEPS, num_chains=CHAINS, seed=8)
    result = active_learning(
        problem, _expert(environment), settings, sampler=GRID_WALK, n_queries=QUERIES, pairs_per_query=PAIRS
    )
    return environment, problem, settings, result


def test_later_rounds_start_each_chain_from_a_draw_of_its_own_previous_chain(informed):
    """Rebuild round 1 by hand from the documented key schedule and compare bitwise."""
    environment, problem, _, result = informed
    demonstrations = problem.demonstrations
    expert = _expert(environment)
    sample = grid_walk_batch_sampler(environment.mdp, num_samples=STEPS)
    round_keys = jax.random.split(jax.random.key(8), QUERIES + 1)
    length = demonstrations.n_pairs + QUERIES * PAIRS
    key_sampler, *_ = jax.random.split(round_keys[0], 4)
    first = sample(jax.random.split(key_sampler, CHAINS), [demonstrations] * CHAINS, length=length)
    np.testing.assert_array_equal(np.asarray(first.samples["constraints"]).mean(axis=(0, 1)), result.posterior_mean[0])
    key_sampler, key_select, key_expert, key_start = jax.random.split(round_keys[1], 4)
    draws = {name: np.asarray(value) for name, value in first.samples.items()}
    counts = draws["constraints"].sum(axis=(0, 1))
    # The default strategy scores every state on evenly thinned draws of the round, pooled over its chains.
    pooled = CHAINS * STEPS
    keep = np.unique(np.linspace(0, pooled - 1, min(INFORMATION_DRAWS, pooled)).astype(int))
    scores = information_scores(
        environment.mdp,
        draws["constraints"].reshape(pooled, 9)[keep],
        draws["penalty"].reshape(pooled)[keep],
        1.0,
        PAIRS,
    )
    candidates = ~np.asarray(environment.mdp.terminal)
    assert result.metrics.best_information[0] == pytest.approx(scores[candidates].max())
    state = select_query_state(counts, pooled, candidates, "information", key_select, scores)
    assert state == result.metrics.queried_state[1]
    answer = expert(state, PAIRS, key_expert)
    np.testing.assert_array_equal(answer, result.queries.action[:PAIRS])
    # The initial pairs and round 1's answers, for every chain.
    data = [jax.tree.map(lambda field: field[: demonstrations.n_pairs + PAIRS], result.demonstrations)] * CHAINS
    # Chain c goes on from a draw of its own chain's second half, picked with the round's key.
    picks = np.asarray(jax.random.randint(key_start, (CHAINS,), STEPS // 2, STEPS))
    starts = {name: value[np.arange(CHAINS), picks] for name, value in draws.items()}
    second = sample(jax.random.split(key_sampler, CHAINS), data, init_params=starts, length=length)
    np.testing.assert_array_equal(np.asarray(second.samples["constraints"]).mean(axis=(0, 1)), result.posterior_mean[1])
    # ... and not what a start from the previous round's MAP (every chain at one point) would give.
    best = int(np.argmax(np.asarray(first.map_log_joint)))
    at_map = {
        name: np.repeat(np.asarray(value)[best : best + 1], CHAINS, axis=0)
        for name, value in first.map_estimate.items()
    }
    from_map = sample(jax.random.split(key_sampler, CHAINS), data, init_params=at_map, length=length)
    assert not np.array_equal(np.asarray(from_map.samples["penalty"]), np.asarray(second.samples["penalty"]))


def _confidence_level(mean):
    """The smallest EPS for which every posterior mean lies within EPS of 0 or 1."""
    return float(np.max(np.minimum(mean, 1.0 - mean)))


def _assert_same_rounds(short, full, n_rounds):
    # The round a stopping rule ends scores no next query (best_information); all else is the full run's.
    for field in short.metrics._fields:
        if field not in ("wall_time", "best_information"):
            np.testing.assert_array_equal(getattr(short.metrics, field), getattr(full.metrics, field)[:n_rounds])
    np.testing.assert_array_equal(short.metrics.best_information[:-1], full.metrics.best_information[: n_rounds - 1])
    np.testing.assert_array_equal(short.posterior_mean, full.posterior_mean[:n_rounds])
    np.testing.assert_array_equal(short.queries.action, full.queries.action[: (n_rounds - 1) * PAIRS])


def test_until_confident_stops_at_the_first_round_whose_means_are_all_within_eps(informed):
    environment, problem, settings, full = informed
    levels = [_confidence_level(mean) for mean in full.posterior_mean]
    epsilon = min(levels[1:])  # reached after at least one query (checked next), so the run stops early
    assert levels[0] > epsilon and 0 < epsilon < 0.5, levels
    stop = next(round_ for round_, level in enumerate(levels) if level <= epsilon)
    result = active_learning(
        problem,
        _expert(environment),
        settings,
        sampler=GRID_WALK,
        n_queries=QUERIES,
        pairs_per_query=PAIRS,
        until_confident=epsilon,
    )
    assert (result.stop_reason, result.n_queries_asked) == ("until_confident", stop)
    _assert_same_rounds(result, full, stop + 1)
    assert np.isnan(result.metrics.best_information[-1])  # confident: no query scored
    assert result.convergence == full.convergence[: stop + 1]


def test_min_information_stops_before_a_query_worth_less_than_the_threshold(informed):
    environment, problem, settings, full = informed
    best = full.metrics.best_information
    assert np.all(np.isfinite(best[:-1])) and np.isnan(best[-1])  # the last round scores no next query
    threshold = float(best[0])  # round 0's best query is asked; the first later one below it is not
    stop = next((round_ for round_ in range(1, QUERIES) if best[round_] < threshold), None)
    assert stop is not None, best
    result = active_learning(
        problem,
        _expert(environment),
        settings,
        sampler=GRID_WALK,
        n_queries=QUERIES,
        pairs_per_query=PAIRS,
        min_information=threshold,
    )
    assert (result.stop_reason, result.n_queries_asked) == ("min_information", stop)
    _assert_same_rounds(result, full, stop + 1)
    assert result.metrics.best_information[-1] == best[stop] < threshold  # the query it did not ask


def test_random_strategy_and_a_batch_of_experiments():
    environment = _environment()
    problems = [make_problem(environment.mdp, _demonstrations(environment, 2, seed=seed)) for seed in (5, 6)]
    results = active_learning_batch(
        problems,
        [_expert(environment)] * 2,
        [make_run_settings(num_samples=100, seed=seed) for seed in (1, 2)],
        sampler=GRID_WALK,
        n_queries=2,
        pairs_per_query=3,
        strategy="random",
        true_constraints=[environment.true_constraints, None],
    )
    assert len(results) == 2
    for result, problem in zip(results, problems, strict=True):
        assert result.demonstrations.n_pairs == problem.demonstrations.n_pairs + 6
        assert not np.any(np.asarray(environment.mdp.terminal)[result.queries.state])
    assert np.all(np.isfinite(results[0].metrics.map_tpr))
    assert np.all(np.isnan(results[1].metrics.map_tpr)) and np.all(np.isnan(results[1].metrics.top_m_fpr))
    assert np.all(np.isfinite(results[1].metrics.variance_sum))


@pytest.mark.slow
def test_a_hierarchical_prior_is_carried_through_the_rounds():
    environment = _environment()
    result = active_learning(
        make_problem(environment.mdp, _demonstrations(environment, 2), constraint_prior=dist.Beta(1.0, 9.0)),
        _expert(environment),
        make_run_settings(num_samples=50, seed=0),
        sampler=GRID_WALK,
        n_queries=1,
        pairs_per_query=2,
    )
    probability = result.final_samples["constraint_probability"]
    assert probability.shape == (1, 50) and np.all((probability > 0) & (probability < 1))
    assert "constraint_probability" in result.final_map
    tree = final_posterior_datatree(result, environment.grid_shape)
    assert tree["posterior"]["constraint_probability"].shape == (1, 50)


def test_final_posterior_datatree_matches_the_result(experiment):
    environment, _, result = experiment
    tree = final_posterior_datatree(result, environment.grid_shape, {"strategy": "variance"})
    assert tree["posterior"]["constraints"].shape == (CHAINS, STEPS, 3, 3)
    np.testing.assert_allclose(state_vector(posterior_mean_constraints(tree)), result.posterior_mean[-1])
    mask, penalty = map_constraints(tree)
    best = int(np.argmax(result.final_map_log_joint))
    np.testing.assert_array_equal(state_vector(mask), result.final_map["constraints"][best].astype(bool))
    assert penalty == pytest.approx(float(result.final_map["penalty"][best]))
    assert tree.attrs["strategy"] == "variance"
    np.testing.assert_allclose(tree["sample_stats"]["lp"].values, result.final_log_joint)


def test_every_round_gets_the_verdict_of_bicrl_infer_over_its_chains(experiment):
    _, _, result = experiment
    assert len(result.convergence) == QUERIES + 1
    last = convergence(final_posterior_datatree(result))  # states by id, as the loop names them
    assert result.convergence[-1] == last and last.n_chains == CHAINS and last.n_draws == STEPS
    metrics = result.metrics
    assert metrics.converged.dtype == bool
    for index, verdict in enumerate(result.convergence):
        assert (metrics.converged[index], metrics.max_rhat[index]) == (verdict.converged, verdict.max_rhat)
        assert (metrics.min_ess_bulk[index], metrics.min_ess_tail[index]) == (
            verdict.min_ess_bulk,
            verdict.min_ess_tail,
        )
    # The variance strategy scores no query and has no stopping rule: no information recorded.
    assert np.all(np.isnan(metrics.best_information))


def _bad_expert(state, n, rng_key):
    return np.zeros(n + 1, np.int64)


# Problem and run settings are validated when they are made, the rest by active_learning.
BAD_ARGUMENTS = [
    ({"n_queries": -1}, "n_queries"),
    ({"pairs_per_query": 0}, "pairs_per_query"),
    ({"strategy": "entropy"}, "strategy"),
    ({"seed": -1}, "seed must be an integer >= 0"),
    ({"seed": 2**32}, r"seed must be an integer in \[0, 4294967295\]"),
    ({"true_constraints": np.zeros(4)}, r"true_constraints\[0\]"),
    ({"expert": "oracle"}, "expert must be a callable"),
    ({"expert": _bad_expert}, "expert: must return 2 integer"),
    ({"penalty_prior": dist.Normal(0.0, 1.0)}, "penalty"),
    ({"num_samples": 0}, "num_samples"),
    ({"num_warmup": 5}, r"run_settings\[0\]: active learning runs Grid Walk without warm-up"),
    ({"min_information": -0.1}, "min_information must be a finite number of nats >= 0"),
    ({"min_information": np.inf}, "min_information must be"),
    ({"min_information": "0.1"}, "min_information must be"),
    ({"until_confident": 0.5}, r"until_confident must be a number in \(0, 0.5\)"),
    ({"until_confident": 0.0}, "until_confident must be"),
    ({"until_confident": np.nan}, "until_confident must be"),
    ({"problem": "a grid"}, "problem must be a Problem"),
]
_PROBLEM_ARGUMENTS = ("beta", "penalty_prior", "constraint_prior")
_RUN_ARGUMENTS = ("num_samples", "num_warmup", "num_chains", "seed")


@pytest.mark.parametrize(("change", "message"), BAD_ARGUMENTS)
def test_bad_arguments_are_value_errors(change, message):
    environment = _environment()
    demonstrations = _demonstrations(environment, 1)
    arguments = {
        "expert": _expert(environment),
        "sampler": GRID_WALK,
        "n_queries": 1,
        "pairs_per_query": 2,
        "num_samples": 5,
        **change,
    }
    expert = arguments.pop("expert")
    problem_arguments = {key: arguments.pop(key) for key in _PROBLEM_ARGUMENTS if key in arguments}
    run_arguments = {key: arguments.pop(key) for key in _RUN_ARGUMENTS if key in arguments}
    with pytest.raises(ValueError, match=message):
        problem = arguments.pop("problem", None) or make_problem(environment.mdp, demonstrations, **problem_arguments)
        active_learning(problem, expert, make_run_settings(**run_arguments), **arguments)


def test_answers_must_be_the_requested_number_of_action_ids():
    from bicrl.active.experts import checked_answer

    np.testing.assert_array_equal(checked_answer([1, 3], 2, 4, state=5), [1, 3])
    with pytest.raises(ValueError, match="expert: must return 2 integer"):
        checked_answer(np.zeros(2), 2, 4, state=5)
    with pytest.raises(ValueError, match="expert: must return 2 integer"):
        checked_answer([[1, 2]], 2, 4, state=5)
    with pytest.raises(ValueError, match="expert: returned an action outside"):
        checked_answer([0, 4], 2, 4, state=5)


def test_batch_argument_counts_must_agree():
    environment = _environment()
    problems = [make_problem(environment.mdp, _demonstrations(environment, 1))] * 2
    settings = [make_run_settings(num_samples=5, seed=seed) for seed in (0, 1)]
    experts = [_expert(environment)] * 2
    common = {"sampler": GRID_WALK, "n_queries": 1, "pairs_per_query": 1}
    with pytest.raises(ValueError, match="experts must be 2"):
        active_learning_batch(problems, experts[:1], settings, **common)
    with pytest.raises(ValueError, match="run_settings has 1"):
        active_learning_batch(problems, experts, settings[:1], **common)
    with pytest.raises(ValueError, match="true_constraints has 1"):
        active_learning_batch(problems, experts, settings, true_constraints=[None], **common)
    with pytest.raises(ValueError, match="problems must be a non-empty sequence of Problem"):
        active_learning_batch(problems[0], experts, settings, **common)
    with pytest.raises(ValueError, match="run_settings must be a sequence of 2 RunSettings"):
        active_learning_batch(problems, experts, settings[0], **common)
    with pytest.raises(ValueError, match=r"run_settings\[1\]: num_samples 6 differs from run_settings\[0\]'s 5"):
        active_learning_batch(problems, experts, [settings[0], make_run_settings(num_samples=6)], **common)
    with pytest.raises(ValueError, match=r"run_settings\[1\]: num_chains 2 differs from run_settings\[0\]'s 1"):
        active_learning_batch(
            problems, experts, [settings[0], make_run_settings(num_samples=5, num_chains=2)], **common
        )


def test_batch_experiments_share_one_model():
    """The experiments run on one compiled sampler: their MDP, beta and priors must agree."""
    environment = _environment()
    demonstrations = _demonstrations(environment, 1)
    first = make_problem(environment.mdp, demonstrations, penalty_prior=dist.Uniform(-20.0, 0.0))
    # Equal values in other objects are the same model.
    same = make_problem(_environment().mdp, demonstrations, penalty_prior=dist.Uniform(-20.0, 0.0))
    settings = [make_run_settings(num_samples=5, seed=seed) for seed in (0, 1)]
    experts = [_expert(environment)] * 2
    common = {"sampler": GRID_WALK, "n_queries": 0, "pairs_per_query": 1}
    assert len(active_learning_batch([first, same], experts, settings, **common)) == 2
    for other in (
        first._replace(beta=2.0),
        first._replace(penalty_prior=dist.Uniform(-10.0, 0.0)),
        first._replace(penalty_prior=None),
        make_problem(environment.mdp._replace(gamma=0.5), demonstrations, penalty_prior=dist.Uniform(-20.0, 0.0)),
    ):
        with pytest.raises(ValueError, match=r"problems\[1\]: its MDP, beta and priors must be those of problems\[0\]"):
            active_learning_batch([first, other], experts, settings, **common)


@pytest.mark.slow
def test_a_warm_started_round_samples_the_exact_posterior(float64):
    """The last round's chain, started from a draw of the previous round's, targets the posterior of all its data."""
    from bicrl.analysis.exact import exact_posterior
    from tests.samplers.posterior_checks import assert_matches_exact

    environment = gridworld(
        2, 3, goal=[(0, 0)], start=[(1, 2)], slip=0.2, gamma=0.9, true_constraints=[(0, 1)], true_penalty=-4.0
    )
    demonstrations = _demonstrations(environment, 3, seed=1)
    prior = dist.Uniform(-20.0, 0.0)
    result = active_learning(
        make_problem(environment.mdp, demonstrations, penalty_prior=prior),
        _expert(environment),
        make_run_settings(num_samples=30000, seed=5),
        sampler=GRID_WALK,
        n_queries=2,
        pairs_per_query=3,
        flip_ratio=1.0,
        step_size=3.0,
    )
    exact = exact_posterior(environment.mdp, result.demonstrations, penalty_prior=prior)
    tree = final_posterior_datatree(result, environment.grid_shape)
    assert_matches_exact(tree, exact, environment.grid_shape)
