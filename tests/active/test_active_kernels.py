"""Active learning with a registered kernel chosen by name (default ``gibbs``): rounds, warm starts, verdicts."""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest

from bicrl.active import active_learning, active_learning_batch, boltzmann_expert, final_posterior_datatree
from bicrl.active.loop import WARM_START_WARMUP
from bicrl.analysis.convergence import convergence
from bicrl.model import gridworld, make_problem, simulate_boltzmann_demonstrations
from bicrl.samplers.registry import KERNELS, run_sampler
from bicrl.samplers.run_settings import make_run_settings
from tests.conftest import true_constraint_vector

SAMPLES = 60
WARMUP = 20
CHAINS = 2
QUERIES = 2
PAIRS = 4
SEED = 8


def _environment():
    return gridworld(
        3, 3, goal=[(0, 0)], start=[(2, 2)], slip=0.1, gamma=0.9, true_constraints=[(1, 1)], true_penalty=-8.0
    )


def _demonstrations(environment, n_trajectories, seed):
    return simulate_boltzmann_demonstrations(
        jax.random.key(seed),
        environment.mdp,
        true_constraint_vector(environment),
        environment.true_penalty,
        1.0,
        n_trajectories,
        environment.start_states,
    )


def _expert(environment):
    return boltzmann_expert(environment.mdp, environment.true_constraints, environment.true_penalty, 1.0)


@pytest.fixture(scope="module")
def gibbs_run():
    """The default sampler (no ``sampler=``) on a 3 x 3 grid: a few sweeps, two chains, two queries."""
    environment = _environment()
    problem = make_problem(environment.mdp, _demonstrations(environment, 2, seed=4))
    settings = make_run_settings(num_samples=SAMPLES, num_warmup=WARMUP, num_chains=CHAINS, seed=SEED)
    result = active_learning(
        problem,
        _expert(environment),
        settings,
        n_queries=QUERIES,
        pairs_per_query=PAIRS,
        true_constraints=environment.true_constraints,
    )
    return environment, problem, result


def test_gibbs_is_the_default_and_every_round_records_its_draws_and_verdict(gibbs_run):
    environment, problem, result = gibbs_run
    n_states = environment.mdp.n_states
    np.testing.assert_array_equal(result.metrics.round, np.arange(QUERIES + 1))
    np.testing.assert_array_equal(
        result.metrics.n_pairs, problem.demonstrations.n_pairs + PAIRS * np.arange(QUERIES + 1)
    )
    assert len(result.convergence) == QUERIES + 1
    assert result.final_samples["constraints"].shape == (CHAINS, SAMPLES, n_states)
    assert result.final_log_joint.shape == result.final_accept_prob.shape == (CHAINS, SAMPLES)
    # Only gibbs records P(C_k = 1 | rest): its presence says which kernel ran.
    conditional = result.final_conditional_probability
    assert conditional.shape == (CHAINS, SAMPLES, n_states)
    assert np.all((conditional >= 0) & (conditional <= 1))
    # The file bicrl active writes carries it, so that its verdict is the last round's.
    tree = final_posterior_datatree(result, environment.grid_shape)
    assert "conditional_probability" in tree["sample_stats"]
    verdict = convergence(tree)
    last = result.convergence[-1]
    assert (verdict.converged, verdict.max_rhat, verdict.min_ess_bulk) == (
        last.converged,
        last.max_rhat,
        last.min_ess_bulk,
    )
    assert result.metrics.max_rhat[-1] == last.max_rhat


def test_each_gibbs_round_is_one_run_sampler_call_warm_started_from_its_own_chains(gibbs_run):
    """Rebuild rounds 0 and 1 from the documented key schedule with run_sampler and compare bitwise."""
    _, problem, result = gibbs_run
    round_keys = jax.random.split(jax.random.key(SEED), QUERIES + 1)
    key_sampler, *_ = jax.random.split(round_keys[0], 4)
    seed = int(jax.random.bits(key_sampler, (), jnp.uint32))
    first = run_sampler(
        "gibbs", problem, make_run_settings(num_samples=SAMPLES, num_warmup=WARMUP, num_chains=CHAINS, seed=seed)
    )
    draws = {name: np.asarray(value) for name, value in first.get_samples(group_by_chain=True).items()}
    np.testing.assert_array_equal(draws["constraints"].mean(axis=(0, 1)), result.posterior_mean[0])

    key_sampler, _, _, key_start = jax.random.split(round_keys[1], 4)
    n_pairs = problem.demonstrations.n_pairs + PAIRS
    data = jax.tree.map(lambda field: field[:n_pairs], result.demonstrations)
    # Chain c goes on from a draw of its own chain's second half, after WARM_START_WARMUP sweeps.
    picks = np.asarray(jax.random.randint(key_start, (CHAINS,), SAMPLES // 2, SAMPLES))
    starts = {name: value[np.arange(CHAINS), picks] for name, value in draws.items()}
    settings = make_run_settings(
        num_samples=SAMPLES,
        num_warmup=WARM_START_WARMUP,
        num_chains=CHAINS,
        seed=int(jax.random.bits(key_sampler, (), jnp.uint32)),
    )
    second = run_sampler("gibbs", problem._replace(demonstrations=data), settings, init_params=starts)
    constraints = np.asarray(second.get_samples(group_by_chain=True)["constraints"])
    np.testing.assert_array_equal(constraints.mean(axis=(0, 1)), result.posterior_mean[1])
    # ... and not the draws of chains started afresh from the kernel's init.
    cold = run_sampler("gibbs", problem._replace(demonstrations=data), settings)
    assert not np.array_equal(np.asarray(cold.get_samples()["penalty"]), np.asarray(second.get_samples()["penalty"]))


@pytest.mark.slow  # about a minute on two CPU cores, most of it compiling for four chains
def test_gibbs_rounds_on_a_tiny_grid_are_judged_converged():
    """The verdict can say "converged" (Grid Walk's rounds never did: bits that never flip)."""
    environment = _environment()
    problem = make_problem(environment.mdp, _demonstrations(environment, 3, seed=0))
    result = active_learning(
        problem,
        _expert(environment),
        make_run_settings(num_samples=400, num_warmup=100, num_chains=4, seed=2),
        n_queries=1,
        pairs_per_query=PAIRS,
    )
    assert result.metrics.converged.tolist() == [True, True], [verdict.cause for verdict in result.convergence]


@pytest.mark.slow  # another kernel's programs to compile: about a minute on two CPU cores
def test_another_kernel_by_name_and_settings_it_has():
    environment = _environment()
    problem = make_problem(environment.mdp, _demonstrations(environment, 1, seed=0))
    (result,) = active_learning_batch(
        [problem],
        [_expert(environment)],
        [make_run_settings(num_samples=10, num_chains=2, seed=1)],
        n_queries=1,
        pairs_per_query=2,
        sampler="informed",
        flip_ratio=2.0,
    )
    assert result.final_samples["constraints"].shape == (2, 10, 9)
    assert result.final_conditional_probability is None  # informed records none


BAD_ARGUMENTS = [
    ({"sampler": "nuts"}, "sampler must be one of gibbs, gridwalk"),
    ({"flip_ratio": 3.0}, "gibbs has no setting 'flip_ratio'"),
    ({"method": "vmap"}, "method: applies to sampler gridwalk only, not gibbs"),
    ({"warm_start_warmup": -1}, "warm_start_warmup must be an integer >= 0"),
    ({"sampler": "gridwalk", "warm_start_warmup": 5}, "warm_start_warmup: gridwalk runs without warm-up"),
]


@pytest.mark.parametrize(("change", "message"), BAD_ARGUMENTS)
def test_bad_kernel_arguments_are_value_errors_before_anything_runs(change, message):
    environment = _environment()
    problem = make_problem(environment.mdp, _demonstrations(environment, 1, seed=0))
    with pytest.raises(ValueError, match=message):
        active_learning_batch(
            [problem],
            [_expert(environment)],
            [make_run_settings(num_samples=5)],
            n_queries=1,
            pairs_per_query=2,
            **change,
        )


def test_the_experiments_share_one_warm_up():
    environment = _environment()
    problems = [make_problem(environment.mdp, _demonstrations(environment, 1, seed=0))] * 2
    settings = [make_run_settings(num_samples=5, num_warmup=warmup) for warmup in (None, 10)]
    default = KERNELS["gibbs"].default_warmup
    message = rf"run_settings\[1\]: num_warmup 10 differs from run_settings\[0\]'s {default}"
    with pytest.raises(ValueError, match=message):
        active_learning_batch(problems, [_expert(environment)] * 2, settings, n_queries=1, pairs_per_query=1)


@pytest.mark.slow
def test_a_warm_started_gibbs_round_samples_the_exact_posterior(float64):
    """The last round's gibbs chains, started from draws of the previous round's, target the posterior of all data."""
    from bicrl.analysis.exact import exact_posterior
    from tests.samplers.posterior_checks import assert_matches_exact

    environment = gridworld(
        2, 3, goal=[(0, 0)], start=[(1, 2)], slip=0.2, gamma=0.9, true_constraints=[(0, 1)], true_penalty=-4.0
    )
    prior = dist.Uniform(-20.0, 0.0)
    result = active_learning(
        make_problem(environment.mdp, _demonstrations(environment, 3, seed=1), penalty_prior=prior),
        _expert(environment),
        make_run_settings(num_samples=3000, num_warmup=100, num_chains=2, seed=5),
        n_queries=2,
        pairs_per_query=3,
    )
    exact = exact_posterior(environment.mdp, result.demonstrations, penalty_prior=prior)
    tree = final_posterior_datatree(result, environment.grid_shape)
    assert_matches_exact(tree, exact, environment.grid_shape)
