"""The model's DataTree groups: prior, observed data, pointwise log-likelihood, constant data, and ArviZ's LOO."""

import warnings

import arviz_stats as azs
import numpy as np
import numpyro.distributions as dist
import pytest

from bicrl.analysis.convert import samples_to_datatree
from bicrl.analysis.model_groups import add_model_groups, pair_loo_view, pointwise_log_likelihood
from bicrl.model import gridworld, make_problem
from bicrl.model.bicrl_model import constraint_log_likelihood
from bicrl.samplers.registry import run_sampler
from bicrl.samplers.run_settings import make_run_settings
from tests.problems import demonstrations_of_the_truth


def _problem(n_trajectories=12):
    environment = gridworld(
        3, 4, goal=[(0, 0)], start=[(2, 3)], slip=0.1, gamma=0.9, true_constraints=[(1, 1), (1, 2)], true_penalty=-5.0
    )
    return environment, demonstrations_of_the_truth(environment, n_trajectories)


def _draws(n_states, n_chains=2, n_draws=50, seed=0):
    rng = np.random.default_rng(seed)
    return {
        "constraints": (rng.random((n_chains, n_draws, n_states)) < 0.3).astype(np.int32),
        "penalty": rng.uniform(-15.0, -0.5, (n_chains, n_draws)).astype(np.float32),
    }


def test_pointwise_log_likelihoods_add_up_to_the_models_likelihood():
    environment, demonstrations = _problem()
    draws = _draws(environment.mdp.n_states, n_chains=1, n_draws=6)
    constraints, penalty = draws["constraints"][0], draws["penalty"][0]
    per_pair, per_trajectory, converged = pointwise_log_likelihood(
        environment.mdp, demonstrations, constraints, penalty, 2.0
    )
    assert per_pair.shape == (6, demonstrations.n_pairs) and per_trajectory.shape == (6, 12)
    assert np.all(converged) and np.all(per_pair <= 0.0)
    ids = np.asarray(demonstrations.trajectory)
    for draw in range(6):
        total, _ = constraint_log_likelihood(environment.mdp, demonstrations, constraints[draw], penalty[draw], 2.0)
        np.testing.assert_allclose(per_pair[draw].sum(), float(total), rtol=1e-5)
        grouped = [per_pair[draw, ids == trajectory].sum() for trajectory in np.unique(ids)]
        np.testing.assert_allclose(per_trajectory[draw], grouped, rtol=1e-5)


def test_the_groups_describe_the_data_the_environment_and_the_prior():
    environment, demonstrations = _problem()
    tree = samples_to_datatree(_draws(environment.mdp.n_states), {"lp": np.zeros((2, 50))}, grid_shape=(3, 4))
    add_model_groups(tree, environment, demonstrations, {"constraint_prior": dist.Beta(1.0, 9.0)}, prior_draws=4000)

    observed = tree["observed_data"]
    np.testing.assert_array_equal(observed["state"].values, np.asarray(demonstrations.state))
    visits = np.bincount(np.asarray(demonstrations.state), minlength=12).reshape(3, 4)
    np.testing.assert_array_equal(observed["visits"].values, visits)

    constant = tree["constant_data"]
    np.testing.assert_array_equal(constant["next_state"].values, np.asarray(environment.mdp.next_state))
    np.testing.assert_array_equal(constant["true_constraints"].values.reshape(-1), environment.true_constraints)
    assert float(constant["true_penalty"]) == -5.0

    prior = tree["prior"]
    assert prior["constraints"].dims == ("chain", "draw", "row", "col")
    # Beta(1, 9): every bit is on with prior probability 0.1 (Monte Carlo error about 0.0015).
    assert abs(float(prior["constraints"].mean()) - 0.1) < 0.006
    assert abs(float(prior["constraint_probability"].mean()) - 0.1) < 0.006
    penalty = prior["penalty"].values
    assert np.all((penalty > -30.0) & (penalty < 0.0)) and abs(penalty.mean() + 15.0) < 0.5

    assert tree["log_likelihood"]["demonstrations"].dims == ("chain", "draw", "trajectory")
    np.testing.assert_array_equal(tree["log_likelihood"]["trajectory"].values, np.unique(demonstrations.trajectory))
    np.testing.assert_allclose(
        tree["pair_log_likelihood"]["demonstrations"].sum("pair").values,
        tree["log_likelihood"]["demonstrations"].sum("trajectory").values,
        rtol=1e-5,
    )
    assert tree["log_likelihood"].attrs["thinned_by"] == 1

    predictive = tree["posterior_predictive"]["visits"]
    assert predictive.dims == ("chain", "draw", "row", "col") and predictive.shape[:2] == (2, 50)
    assert tree["posterior_predictive"].attrs["thinned_by"] == 1
    # Every simulated trajectory starts at the start (2, 3), which is not terminal; none visits the goal.
    assert np.all(predictive.values[..., 2, 3] >= 12)
    assert np.all(predictive.values[..., 0, 0] == 0)


def test_ppc_and_prior_posterior_plots_run_on_the_groups():
    import arviz as az

    environment, demonstrations = _problem()
    tree = samples_to_datatree(_draws(environment.mdp.n_states), {"lp": np.zeros((2, 50))}, grid_shape=(3, 4))
    add_model_groups(tree, environment, demonstrations, {}, prior_draws=200, predictive_draws=20)
    assert tree["posterior_predictive"].sizes["draw"] == 10
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # ArviZ suggests discrete variants for counts
        az.plot_ppc_dist(tree, var_names=["visits"])
        az.plot_prior_posterior(tree, var_names=["penalty"])


def test_the_pointwise_values_are_thinned_when_they_would_not_fit():
    environment, demonstrations = _problem()
    tree = samples_to_datatree(_draws(environment.mdp.n_states), {"lp": np.zeros((2, 50))}, grid_shape=(3, 4))
    limit = 2 * 17 * demonstrations.n_pairs  # room for 17 of the 50 draws: every third
    add_model_groups(tree, environment, demonstrations, {}, prior_draws=10, max_pointwise_values=limit)
    assert tree["log_likelihood"].attrs["thinned_by"] == 3
    np.testing.assert_array_equal(tree["log_likelihood"]["draw"].values, np.arange(0, 50, 3))
    assert tree["pair_log_likelihood"]["demonstrations"].size <= limit


@pytest.mark.slow
def test_loo_and_compare_prefer_the_prior_that_can_explain_the_data():
    """A penalty prior confined to (-0.5, 0) cannot make the constraints costly: LOO must say so, clearly."""
    from bicrl.analysis.convert import mcmc_to_datatree

    environment, demonstrations = _problem(n_trajectories=30)
    trees, pareto_k = {}, {}
    for name, settings in {
        "default penalty prior": {},
        "mild penalties only": {"penalty_prior": dist.Uniform(-0.5, 0.0)},
    }.items():
        mcmc = run_sampler(
            "gibbs",
            make_problem(environment.mdp, demonstrations, **settings),
            make_run_settings(num_samples=400, num_warmup=200, num_chains=4, seed=0),
        )
        tree = mcmc_to_datatree(mcmc, environment.grid_shape, environment=environment, demonstrations=demonstrations)
        trees[name] = tree
        for rate in ("flip_rate", "pair_flip_rate", "penalty_accept_prob"):  # per move type, every draw
            values = tree["sample_stats"][rate].values
            assert values.shape == (4, 400) and np.all((values >= 0.0) & (values <= 1.0)), rate
        with warnings.catch_warnings():
            # ArviZ warns when a Pareto k is above 0.7: that is measured below, per model.
            warnings.simplefilter("ignore", UserWarning)
            pareto_k[name] = azs.loo(tree).pareto_k.values
            assert np.isfinite(azs.loo(pair_loo_view(tree)).elpd)
    # PSIS is reliable for every trajectory under the model that fits.
    assert np.all(pareto_k["default penalty prior"] < 0.7), pareto_k
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        table = azs.compare(trees, round_to=None)
    assert table.index[0] == "default penalty prior"
    worse = table.loc["mild penalties only"]
    # (ArviZ 1.x reports the difference to the best model as a negative number.)
    assert -worse["elpd_diff"] > 4.0 * worse["dse"], table
