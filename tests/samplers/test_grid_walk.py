"""Deterministic unit tests of the Grid-Walk kernel."""

import arviz as az
import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
import pytest
from numpyro.infer import MCMC
from numpyro.infer.util import log_density

from bicrl.model import bicrl_model, gridworld, make_problem, simulate_boltzmann_demonstrations
from bicrl.model.priors import paper_constraint_prior
from bicrl.samplers import GridWalk
from bicrl.samplers.run import run_grid_walk
from bicrl.samplers.run_settings import make_run_settings
from tests.conftest import true_constraint_vector

# Independent bits (the paper's prior): these steps and starts carry no shared probability.
PAPER_PRIOR = {"constraint_prior": paper_constraint_prior()}


@pytest.fixture(scope="module")
def data():
    environment = gridworld(
        3, 3, goal=[(0, 0)], start=[(2, 2)], slip=0.1, gamma=0.9, true_constraints=[(1, 1)], true_penalty=-8.0
    )
    demonstrations = simulate_boltzmann_demonstrations(
        jax.random.key(0), environment.mdp, true_constraint_vector(environment), -8.0, 1.0, 6, environment.start_states
    )
    return environment, demonstrations


def test_one_step_acceptance_probability_is_the_metropolis_ratio(data, float64):
    _, demonstrations = data
    environment = gridworld(3, 3, goal=[(0, 0)], start=[(2, 2)], slip=0.1, gamma=0.9)  # float64 arrays
    args = (environment.mdp, demonstrations)
    kernel = GridWalk(flip_ratio=1.0, step_size=4.0)
    state = kernel.init(jax.random.key(3), 0, None, args, PAPER_PRIOR)
    step = jax.jit(lambda state: kernel.sample(state, args, PAPER_PRIOR))
    # Cold solves from scratch: the warm start must not change the density.
    cold_log_joint = jax.jit(lambda z: log_density(bicrl_model, args, PAPER_PRIOR, z)[0])
    n_accepted = 0
    for _ in range(40):
        new_state = step(state)
        proposal = _proposal(kernel, state)
        in_support = -30.0 <= float(proposal["penalty"]) <= 0.0
        log_ratio = float(cold_log_joint(proposal) - cold_log_joint(state.z))
        expected = min(1.0, float(np.exp(log_ratio))) if in_support else 0.0
        assert float(new_state.accept_prob) == pytest.approx(expected, rel=1e-7, abs=1e-12)
        accepted = not all(np.array_equal(np.asarray(new_state.z[k]), np.asarray(state.z[k])) for k in state.z)
        expected_z = proposal if accepted else state.z
        for name in ("constraints", "penalty"):
            np.testing.assert_array_equal(np.asarray(new_state.z[name]), np.asarray(expected_z[name]))
        assert float(new_state.potential_energy) == pytest.approx(-float(cold_log_joint(new_state.z)), rel=1e-9)
        n_accepted += accepted
        state = new_state
    assert 0 < n_accepted < 40  # both branches were exercised


def _proposal(kernel, state):
    """The proposal GridWalk makes from ``state`` (same key splitting as the kernel)."""
    _, key_move, key_site, key_noise, _, _ = jax.random.split(state.rng_key, 6)
    constraints = state.z["constraints"]
    is_flip = jax.random.uniform(key_move) < kernel.flip_ratio / (kernel.flip_ratio + 1.0)
    site = jax.random.randint(key_site, (), 0, constraints.shape[0])
    if bool(is_flip):
        return {**state.z, "constraints": constraints.at[site].set(1 - constraints[site])}
    noise = jax.random.normal(key_noise, dtype=state.z["penalty"].dtype)
    return {**state.z, "penalty": state.z["penalty"] + kernel.step_size * noise}


def _nan_below_model(mdp, demonstrations, warm_start=None):
    """A stub with the BICRL sites whose log joint is NaN for penalty < -5."""
    with numpyro.plate("state", mdp.n_states):
        numpyro.sample("constraints", dist.Bernoulli(0.5))
    penalty = numpyro.sample("penalty", dist.Uniform(-30.0, 0.0))
    numpyro.factor("log_likelihood", jnp.where(penalty < -5.0, jnp.nan, 0.0))
    numpyro.deterministic("value_function", jnp.zeros(mdp.n_states) if warm_start is None else warm_start)


def test_nan_and_out_of_support_proposals_are_rejected(data):
    environment, demonstrations = data
    kernel = GridWalk(_nan_below_model, flip_ratio=0.2, step_size=3.0)
    mcmc = MCMC(kernel, num_warmup=0, num_samples=2000, progress_bar=False)
    mcmc.run(
        jax.random.key(1),
        environment.mdp,
        demonstrations,
        init_params={"constraints": jnp.zeros(9, jnp.int32), "penalty": jnp.asarray(-2.0)},
    )
    penalty = np.asarray(mcmc.get_samples()["penalty"])
    assert penalty.min() >= -5.0 and penalty.max() <= 0.0
    assert 0 < int(mcmc.last_state.stats.penalty_accepts) < int(mcmc.last_state.stats.penalty_proposals)


# In the slow run (CI runs it): the pinned hashes of tests/samplers/test_draw_hashes.py fix Grid Walk's draws
# for a seed in the default suite.
@pytest.mark.slow
def test_same_seed_same_draws(data):
    environment, demonstrations = data
    problem = make_problem(environment.mdp, demonstrations)
    first = run_grid_walk(problem, make_run_settings(num_samples=300, num_chains=2, seed=5))
    second = run_grid_walk(problem, make_run_settings(num_samples=300, num_chains=2, seed=5))
    for name in ("constraints", "penalty"):
        np.testing.assert_array_equal(np.asarray(first.get_samples()[name]), np.asarray(second.get_samples()[name]))
    # The two chains got different keys.
    penalty = np.asarray(first.get_samples(group_by_chain=True)["penalty"])
    assert not np.array_equal(penalty[0], penalty[1])


def test_initialisation_strategies(data):
    environment, demonstrations = data
    args = (environment.mdp, demonstrations)
    keys = jax.random.split(jax.random.key(2), 16)
    all_off = GridWalk().init(keys, 0, None, args, PAPER_PRIOR)
    assert int(all_off.z["constraints"].sum()) == 0
    penalties = np.asarray(all_off.z["penalty"])
    assert penalties.shape == (16,) and np.all((penalties > -30) & (penalties < 0)) and np.unique(penalties).size == 16
    prior = GridWalk(init="prior").init(keys, 0, None, args, PAPER_PRIOR)
    assert 0 < int(prior.z["constraints"].sum()) < 16 * 9
    # Every kernel starts from the same prior draws for a seed: the penalty draw is shared.
    np.testing.assert_array_equal(penalties, np.asarray(prior.z["penalty"]))
    start = {"constraints": jnp.ones(9, jnp.int32), "penalty": -4.0}
    explicit = GridWalk().init(jax.random.key(0), 0, start, args, PAPER_PRIOR)
    assert int(explicit.z["constraints"].sum()) == 9 and float(explicit.z["penalty"]) == -4.0
    np.testing.assert_array_equal(np.asarray(explicit.map_estimate.z["constraints"]), np.ones(9))


def test_bad_settings_and_start():
    with pytest.raises(ValueError, match="flip_ratio"):
        GridWalk(flip_ratio=0.0)
    with pytest.raises(ValueError, match="step_size"):
        GridWalk(step_size=-1.0)
    with pytest.raises(ValueError, match="init must be one of"):
        GridWalk(init="random")


def test_a_start_outside_the_prior_is_refused(data):
    environment, demonstrations = data
    with pytest.raises(ValueError, match="init_params"):
        GridWalk().init(
            jax.random.key(0),
            0,
            {"constraints": jnp.zeros(9, jnp.int32), "penalty": 3.0},
            (environment.mdp, demonstrations),
            PAPER_PRIOR,
        )


def test_move_counts_and_map_tracking(data):
    environment, demonstrations = data
    problem = make_problem(environment.mdp, demonstrations)
    mcmc = run_grid_walk(problem, make_run_settings(num_samples=4000, seed=1), flip_ratio=3.0)
    last = mcmc.last_state
    proposals = int(last.stats.flip_proposals) + int(last.stats.penalty_proposals)
    assert proposals == 4000
    # Binomial(4000, 3/4): 5 standard deviations is about 137.
    assert abs(int(last.stats.flip_proposals) - 3000) < 140
    lp = -np.asarray(mcmc.get_extra_fields()["potential_energy"])
    assert float(-last.map_estimate.potential_energy) == pytest.approx(lp.max(), rel=1e-6)
    assert int(last.stats.flip_accepts) <= int(last.stats.flip_proposals)


# In the slow run (CI runs it): NumPyro's own MCMC with Grid Walk's batched chains is also run by
# tests/samplers/test_mcmc_contract.py; this case adds the progress bar and ArviZ's converter.
@pytest.mark.slow
def test_works_under_mcmc_with_chains_progress_bar_and_arviz(data):
    environment, demonstrations = data
    mcmc = MCMC(GridWalk(), num_warmup=50, num_samples=100, num_chains=3, chain_method="vectorized", progress_bar=True)
    mcmc.run(jax.random.key(0), environment.mdp, demonstrations, extra_fields=("potential_energy", "accept_prob"))
    samples = mcmc.get_samples(group_by_chain=True)
    assert samples["constraints"].shape == (3, 100, 9) and samples["constraints"].dtype == jnp.int32
    tree = az.from_numpyro(mcmc)
    assert set(tree["sample_stats"].data_vars) >= {"lp", "acceptance_rate"}
    single = MCMC(GridWalk(), num_warmup=0, num_samples=50, progress_bar=True)
    single.run(jax.random.key(0), environment.mdp, demonstrations)
    assert single.get_samples()["penalty"].shape == (50,)
