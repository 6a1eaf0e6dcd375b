"""GibbsSweep: settings, the penalty grid, the recorded conditionals, and the exact posterior (slow)."""

import jax
import numpy as np
import numpyro.distributions as dist
import pytest

from bicrl.analysis.exact import exact_posterior
from bicrl.model import gridworld, make_problem
from bicrl.model.mdp import sibling_states
from bicrl.samplers.gibbs import GibbsSweep
from bicrl.samplers.penalty_grid import penalty_cells
from bicrl.samplers.registry import run_sampler
from bicrl.samplers.run_settings import make_run_settings
from tests.problems import demonstrations_of_the_truth


@pytest.mark.parametrize(
    ("settings", "fragment"),
    [
        ({"grid_size": 1}, "grid_size must be an integer >= 2"),
        ({"grid_size": 2.5}, "grid_size must be an integer >= 2"),
        ({"penalty_moves": 0}, "penalty_moves must be an integer >= 1"),
        ({"pair_moves": -1}, "pair_moves must be None or an integer >= 0"),
        ({"pair_moves": 1.5}, "pair_moves must be None or an integer >= 0"),
        ({"pair_moves": True}, "pair_moves must be None or an integer >= 0"),
        ({"joint_moves": -1}, "joint_moves must be an integer >= 0"),
        ({"walk_moves": -1}, "walk_moves must be an integer >= 0"),
        ({"anneal": 1.5}, "anneal must lie in [0, 1]"),
        ({"anneal": float("nan")}, "anneal must lie in [0, 1]"),
        ({"restart_mass": 1.0}, "restart_mass must lie in [0, 1)"),
        ({"restart_mass": -0.1}, "restart_mass must lie in [0, 1)"),
        ({"restart_mass": float("nan")}, "restart_mass must lie in [0, 1)"),
        ({"init": "random"}, "init must be one of"),
        ({"walk_step_size": 0.0}, "step_size must be finite and > 0"),
    ],
)
def test_bad_settings_are_refused(settings, fragment):
    with pytest.raises(ValueError, match=fragment.replace("[", r"\[").replace("]", r"\]").replace(")", r"\)")):
        GibbsSweep(**settings)


def test_penalty_cells_are_prior_quantile_midpoints():
    cells = penalty_cells(dist.Uniform(-30.0, 0.0), 3, np.float32)
    np.testing.assert_allclose(np.asarray(cells), [-25.0, -15.0, -5.0], rtol=1e-6)


def _problem():
    environment = gridworld(
        2, 3, goal=[(0, 0)], start=[(1, 2)], slip=0.2, gamma=0.9, true_constraints=[(0, 1)], true_penalty=-4.0
    )
    return environment, demonstrations_of_the_truth(environment, 4)


def test_recorded_conditionals_are_probabilities_and_every_bit_is_visited():
    environment, demonstrations = _problem()
    mcmc = run_sampler(
        "gibbs",
        make_problem(environment.mdp, demonstrations),
        make_run_settings(num_samples=20, num_warmup=5, num_chains=2, seed=0),
    )
    conditional = np.asarray(mcmc.get_extra_fields(group_by_chain=True)["conditional_probability"])
    assert conditional.shape == (2, 20, environment.mdp.n_states)
    assert np.all((conditional >= 0.0) & (conditional <= 1.0))
    # Visited every sweep: a bit's conditional changes as the rest of the state moves.
    assert np.all(np.ptp(conditional, axis=1) > 0.0)
    penalty = np.asarray(mcmc.get_samples()["penalty"])
    assert np.all((penalty > -30.0) & (penalty < 0.0))


# A long compile-bound case: in the slow run, which CI runs too (benchmarks/README.md, "Wall time of the test suite").
@pytest.mark.slow
def test_warm_up_checks_come_at_the_end_of_annealing_and_halfway_to_the_end_of_warm_up():
    environment, demonstrations = _problem()
    mcmc = run_sampler(
        "gibbs",
        make_problem(environment.mdp, demonstrations),
        make_run_settings(num_samples=2, num_warmup=2, num_chains=2, seed=0),
    )
    assert mcmc.sampler.chain_check_steps(200) == (100, 150)
    assert mcmc.sampler.chain_check_steps(3) == (1, 2)
    assert mcmc.sampler.chain_check_steps(1) == ()
    for settings, steps in (({"anneal": 0.0}, (1, 100)), ({"restart_mass": 0.0}, ())):
        kernel = GibbsSweep(**settings)
        # Whether the penalty prior has a grid is known once init has found it.
        kernel.init(jax.random.key(0), 200, None, (environment.mdp, demonstrations), {})
        assert kernel.chain_check_steps(200) == steps


def _trapped(state, chain, log_likelihood):
    """``state`` with ``chain``'s likelihood (current and on its grid) set to ``log_likelihood``."""
    return state._replace(
        log_likelihood=state.log_likelihood.at[chain].set(log_likelihood),
        grid_log_likelihood=state.grid_log_likelihood.at[chain].set(log_likelihood),
    )


def test_a_chain_whose_region_holds_almost_no_mass_is_restarted_from_another_and_keeps_its_key():
    environment, demonstrations = _problem()
    mcmc = run_sampler(
        "gibbs",
        make_problem(environment.mdp, demonstrations),
        make_run_settings(num_samples=2, num_warmup=3, num_chains=3, seed=3),
    )
    state = mcmc.last_state
    assert np.all(np.isfinite(np.asarray(state.grid_log_likelihood)))
    # Its region holds at most e^(lowest - best evidence) of the mass: far below 1e-3.
    lowest = float(np.max(state.log_likelihood)) - 200.0
    checked = mcmc.sampler.check_chains(_trapped(state, 2, lowest))
    restarts = np.asarray(checked.restarts) - np.asarray(state.restarts)
    np.testing.assert_array_equal(restarts, [0, 0, 1])
    log_likelihood = np.asarray(state.log_likelihood)
    source = int(np.flatnonzero(log_likelihood[:2] == float(checked.log_likelihood[2]))[0])
    for name in ("constraints", "penalty"):
        np.testing.assert_array_equal(checked.z[name][2], state.z[name][source])
        np.testing.assert_array_equal(checked.z[name][:2], state.z[name][:2])
    np.testing.assert_array_equal(checked.value_function[2], state.value_function[source])
    np.testing.assert_array_equal(jax.random.key_data(checked.rng_key), jax.random.key_data(state.rng_key))
    bound = np.asarray(checked.log_mass_bound)
    assert bound[2] < np.log(1e-3) < min(bound[0], bound[1])
    # A chain only a little below the others stays where it is.
    mild = float(np.min(state.log_likelihood)) - 1.0
    kept = mcmc.sampler.check_chains(_trapped(state, 2, mild))
    np.testing.assert_array_equal(np.asarray(kept.restarts), np.asarray(state.restarts))
    np.testing.assert_array_equal(kept.z["constraints"], state.z["constraints"])


class _RecordingGibbs(GibbsSweep):
    """GibbsSweep that records after how many sweeps each chain check came."""

    def __init__(self, **settings):
        super().__init__(**settings)
        self.checked_at = []

    def check_chains(self, states):
        self.checked_at.append(int(np.asarray(states.i).ravel()[0]))
        return super().check_chains(states)


# Each case compiles the sweep with a recording check (about 35 s): in the slow run, which CI runs too.
@pytest.mark.parametrize(
    ("chain_method", "chunk_size"),
    [
        pytest.param("vectorized", None, marks=pytest.mark.slow),
        pytest.param("parallel", 3, marks=pytest.mark.slow),
        pytest.param("vectorized", 4, marks=pytest.mark.slow),
    ],
)
def test_chunked_mcmc_checks_the_chains_between_chunks_at_the_kernels_steps(chain_method, chunk_size):
    from bicrl.samplers.chunked import ChunkedMCMC

    environment, demonstrations = _problem()
    kernel = _RecordingGibbs()
    mcmc = ChunkedMCMC(
        kernel,
        num_warmup=10,
        num_samples=6,
        num_chains=2,
        chain_method=chain_method,
        progress_bar=False,
        chunk_size=chunk_size,
    )
    mcmc.run(jax.random.key(0), environment.mdp, demonstrations)
    assert kernel.checked_at == [5, 7]
    assert np.asarray(mcmc.get_samples()["penalty"]).shape == (12,)
    # After warmup(), a run starts at the first kept draw: no more checks.
    kernel.checked_at.clear()
    mcmc.warmup(jax.random.key(0), environment.mdp, demonstrations)
    assert kernel.checked_at == [5, 7]
    mcmc.run(jax.random.key(1), environment.mdp, demonstrations)
    assert kernel.checked_at == [5, 7]


@pytest.mark.slow
def test_a_prior_without_quantiles_falls_back_to_random_walk_moves(monkeypatch):
    environment, demonstrations = _problem()
    # Every penalty prior NumPyro offers with support <= 0 has an icdf; pretend this one has none.
    monkeypatch.setattr("bicrl.samplers.penalty_grid.has_quantiles", lambda prior: False)
    mcmc = run_sampler(
        "gibbs",
        make_problem(environment.mdp, demonstrations),
        make_run_settings(num_samples=30, num_warmup=5, num_chains=2, seed=0),
    )
    state = mcmc.last_state
    assert state.grid_values.shape[-2] == 0
    penalty = np.asarray(mcmc.get_samples()["penalty"])
    assert np.all((penalty > -30.0) & (penalty < 0.0))
    assert len(np.unique(penalty)) > 1


@pytest.mark.slow
@pytest.mark.parametrize(
    ("penalty_prior", "constraint_prior"),
    [
        (dist.Uniform(-20.0, 0.0), dist.Bernoulli(0.5)),
        (dist.Uniform(-20.0, 0.0), dist.Beta(1.0, 3.0)),
        # A prior that is not flat: its ratio must cancel in the griddy penalty draw, not count twice.
        (dist.TruncatedNormal(-6.0, 4.0, high=0.0), dist.Beta(1.0, 3.0)),
    ],
)
def test_rao_blackwellised_marginals_match_the_exact_posterior(float64, penalty_prior, constraint_prior):
    environment, demonstrations = _problem()
    priors = {"penalty_prior": penalty_prior, "constraint_prior": constraint_prior}
    exact = exact_posterior(environment.mdp, demonstrations, beta=1.0, **priors)
    mcmc = run_sampler(
        "gibbs",
        make_problem(environment.mdp, demonstrations, **priors),
        make_run_settings(num_samples=1500, num_chains=4, seed=2),
    )
    conditional = np.asarray(mcmc.get_extra_fields(group_by_chain=True)["conditional_probability"])
    import arviz as az
    import xarray as xr

    dataset = xr.Dataset({"p": (("chain", "draw", "state"), conditional)})
    mcse = np.asarray(az.mcse(dataset)["p"])
    estimate = conditional.mean(axis=(0, 1))
    # MCSE floor: a conditional that barely varies has an MCSE near 0; quadrature is good to ~1e-6.
    tolerance = 4.0 * np.maximum(mcse, 1e-4)
    assert np.all(np.abs(estimate - exact.constraint_marginals) <= tolerance), (
        estimate,
        exact.constraint_marginals,
        mcse,
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    ("moves", "penalty_prior"),
    [
        # Each kind of move on its own beside the single flips (two per bit, so that it is tested hard).
        ({"pair_moves": 12, "joint_moves": 0}, dist.Uniform(-20.0, 0.0)),
        ({"pair_moves": 0, "joint_moves": 12}, dist.Uniform(-20.0, 0.0)),
        # Not flat: in a joint move the penalty prior must cancel, the two grids' normalisers must not.
        ({"pair_moves": 0, "joint_moves": 12}, dist.TruncatedNormal(-6.0, 4.0, high=0.0)),
        # Random-walk penalty moves beside the grid's draws (steps out of the support refused).
        ({"pair_moves": 0, "joint_moves": 0, "walk_moves": 8, "walk_step_size": 3.0}, dist.Uniform(-20.0, 0.0)),
    ],
)
def test_pair_and_joint_moves_keep_the_exact_posterior(float64, moves, penalty_prior):
    """The draws (not the conditionals): marginals, E[penalty] and a sibling pair's joint probability."""
    environment, demonstrations = _problem()
    priors = {"penalty_prior": penalty_prior, "constraint_prior": dist.Beta(1.0, 3.0)}
    exact = exact_posterior(environment.mdp, demonstrations, beta=1.0, **priors)
    mcmc = run_sampler(
        "gibbs",
        make_problem(environment.mdp, demonstrations, **priors),
        # The warm-up is fixed (not the kernel's default), so that the draws checked below do not follow the default.
        make_run_settings(num_samples=1000, num_warmup=200, num_chains=4, seed=3),
        **moves,
    )
    state = mcmc.last_state
    rate = (
        state.pair_flip_rate
        if moves["pair_moves"]
        else state.joint_flip_rate
        if moves["joint_moves"]
        else state.penalty_accept_prob
    )
    assert float(np.mean(np.asarray(rate))) > 0.0
    import arviz as az
    import xarray as xr

    samples = mcmc.get_samples(group_by_chain=True)
    constraints = np.asarray(samples["constraints"], float)
    partners, _ = sibling_states(environment.mdp.next_state, environment.mdp.prob)
    first, second = 0, int(partners[0, 0])
    both_on = constraints[..., first] * constraints[..., second]
    on_in_both = (exact.configurations[:, first] == 1) & (exact.configurations[:, second] == 1)
    exact_both_on = float(exact.configuration_probabilities[on_in_both].sum())
    dataset = xr.Dataset(
        {
            "constraints": (("chain", "draw", "state"), constraints),
            "penalty": (("chain", "draw"), np.asarray(samples["penalty"])),
            "both_on": (("chain", "draw"), both_on),
        }
    )
    mcse = az.mcse(dataset)
    estimates = dataset.mean(("chain", "draw"))
    marginal_error = np.abs(np.asarray(estimates["constraints"]) - exact.constraint_marginals)
    assert np.all(marginal_error <= 4.0 * np.maximum(np.asarray(mcse["constraints"]), 1e-3)), marginal_error
    assert abs(float(estimates["penalty"]) - exact.penalty_mean) <= 4.0 * float(mcse["penalty"])
    assert abs(float(estimates["both_on"]) - exact_both_on) <= 4.0 * max(float(mcse["both_on"]), 1e-3)
