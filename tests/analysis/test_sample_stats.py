"""sample_stats per move type: acceptance rates, swap rates and HMC statistics from the diagnostic fields."""

import numpy as np
import numpyro.distributions as dist
import pytest

from bicrl.analysis.convert import mcmc_to_datatree, rates_between_draws
from bicrl.model import gridworld, make_demonstrations, make_problem
from bicrl.samplers.registry import extra_fields, run_sampler
from bicrl.samplers.run_settings import make_run_settings


@pytest.fixture(scope="module")
def tiny_problem():
    environment = gridworld(2, 2, goal=[(0, 0)], start=[(1, 1)], slip=0.1, gamma=0.9)
    demonstrations = make_demonstrations([3, 2, 3, 1], [0, 0, 2, 0], None, n_states=4, n_actions=4)
    return make_problem(environment.mdp, demonstrations, penalty_prior=dist.Uniform(-10.0, 0.0))


def _run(name, problem, diagnostics, num_samples=120, num_warmup=0, **settings):
    run_settings = make_run_settings(num_samples=num_samples, num_warmup=num_warmup, num_chains=2, seed=5)
    return run_sampler(name, problem, run_settings, diagnostics=diagnostics, **settings)


def test_rates_between_draws_difference_the_counters():
    accepted = np.array([[[1], [1], [3], [3]]])
    proposed = np.array([[[2], [2], [5], [6]]])
    np.testing.assert_array_equal(rates_between_draws(accepted, proposed, True)[0, :, 0], [0.5, np.nan, 2 / 3, 0.0])
    # After a warm-up the counts before the first kept draw are unknown.
    np.testing.assert_array_equal(rates_between_draws(accepted, proposed, False)[0, :, 0], [np.nan, np.nan, 2 / 3, 0])


def test_diagnostic_fields_are_collected_only_when_asked_for():
    assert extra_fields("gridwalk") == ("potential_energy", "accept_prob")
    assert "stats.flip_accepts" in extra_fields("gridwalk", diagnostics=True)
    assert "swaps.accepts" in extra_fields("tempered", diagnostics=True)
    assert "inner.hmc_state.diverging" in extra_fields("dhmcgibbs", diagnostics=True)


def test_grid_walk_records_each_move_types_acceptance_without_changing_the_draws(tiny_problem):
    plain = _run("gridwalk", tiny_problem, diagnostics=False, flip_ratio=2.0)
    mcmc = _run("gridwalk", tiny_problem, diagnostics=True, flip_ratio=2.0)
    for site, draws in plain.get_samples(group_by_chain=True).items():
        np.testing.assert_array_equal(mcmc.get_samples(group_by_chain=True)[site], draws, err_msg=site)
    stats = mcmc_to_datatree(mcmc, grid_shape=(2, 2))["sample_stats"]
    flip, penalty = stats["flip_rate"].values, stats["penalty_accept_rate"].values
    # One move a step: each draw is either a flip or a penalty move, accepted (1) or not (0).
    assert np.array_equal(np.isnan(flip), ~np.isnan(penalty))
    assert set(np.unique(flip[~np.isnan(flip)])) <= {0.0, 1.0} and np.nanmin(penalty) < np.nanmax(penalty)
    counters = mcmc.last_state.stats
    expected = np.asarray(counters.flip_accepts) / np.asarray(counters.flip_proposals)
    np.testing.assert_allclose(np.nanmean(flip, axis=1), expected)


# The tempered kernel's programs: in the slow run, which CI runs too.
@pytest.mark.slow
def test_tempering_records_the_swap_rate_of_each_pair(tiny_problem):
    mcmc = _run("tempered", tiny_problem, diagnostics=True, num_samples=60, temperatures=(1.0, 0.5, 0.0))
    swap_rate = mcmc_to_datatree(mcmc, grid_shape=(2, 2))["sample_stats"]["swap_rate"]
    assert swap_rate.dims == ("chain", "draw", "swap_pair") and swap_rate.sizes["swap_pair"] == 2
    # Even-odd swaps: step i (1-based draw i + 1) offers the pairs of parity i, so pair 0 at even draws.
    offered = ~np.isnan(swap_rate.values)
    np.testing.assert_array_equal(offered[0, :, 0], np.arange(60) % 2 == 0)
    np.testing.assert_array_equal(offered[0, :, 1], np.arange(60) % 2 == 1)
    swaps = mcmc.last_state.swaps
    expected = np.asarray(swaps.accepts) / np.asarray(swaps.proposals)
    np.testing.assert_allclose(swap_rate.mean("draw").values, expected)


# Two tempered programs (with and without the diagnostics): in the slow run, which CI runs too; Grid Walk's
# case above checks the same bookkeeping in the default suite.
@pytest.mark.slow
def test_tempering_records_the_cold_replicas_acceptance_per_move_type_without_changing_the_draws(tiny_problem):
    settings = {"num_samples": 60, "temperatures": (1.0, 0.5, 0.0), "flip_ratio": 2.0}
    plain = _run("tempered", tiny_problem, diagnostics=False, **settings)
    mcmc = _run("tempered", tiny_problem, diagnostics=True, **settings)
    for site, draws in plain.get_samples(group_by_chain=True).items():
        np.testing.assert_array_equal(mcmc.get_samples(group_by_chain=True)[site], draws, err_msg=site)
    stats = mcmc_to_datatree(mcmc, grid_shape=(2, 2))["sample_stats"]
    flip, penalty = stats["flip_rate"].values, stats["penalty_accept_rate"].values
    # One move of the t = 1 replica a step: a flip or a penalty move, accepted (1) or not (0).
    assert np.array_equal(np.isnan(flip), ~np.isnan(penalty))
    assert set(np.unique(flip[~np.isnan(flip)])) <= {0.0, 1.0}
    counters = mcmc.last_state.stats
    assert np.all(np.asarray(counters.flip_proposals) + np.asarray(counters.penalty_proposals) == 60)
    np.testing.assert_allclose(
        np.nanmean(flip, axis=1), np.asarray(counters.flip_accepts) / np.asarray(counters.flip_proposals)
    )
    np.testing.assert_allclose(np.asarray(mcmc.last_state.mean_accept_prob), np.asarray(counters.mean_accept_prob))


@pytest.mark.slow
def test_hmc_kernels_record_numpyros_statistics(tiny_problem):
    mcmc = _run("dhmcgibbs", tiny_problem, diagnostics=True, num_samples=4, num_warmup=4)
    stats = mcmc_to_datatree(mcmc, grid_shape=(2, 2))["sample_stats"]
    assert stats["diverging"].dtype == bool and stats["diverging"].shape == (2, 4)
    assert np.all(stats["step_size"].values > 0) and np.all(stats["n_steps"].values >= 1)
    assert np.all(np.isfinite(stats["energy"].values))
    # NUTS: a tree of depth d has between 2^(d - 1) and 2^d - 1 leapfrog steps.
    depth, n_steps = stats["tree_depth"].values, stats["n_steps"].values
    assert np.all(2 ** (depth - 1) <= n_steps) and np.all(n_steps <= 2**depth - 1)


@pytest.mark.slow
def test_mixed_hmc_has_no_tree_depth(tiny_problem):
    mcmc = _run("mixedhmc", tiny_problem, diagnostics=True, num_samples=4, num_warmup=4)
    stats = mcmc_to_datatree(mcmc, grid_shape=(2, 2))["sample_stats"]
    assert "n_steps" in stats and "tree_depth" not in stats
