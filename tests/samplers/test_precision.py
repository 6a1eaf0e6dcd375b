"""float32 (JAX's default) and float64 give the same posterior on the demo setting.

The paper's Figure 1 setting (:func:`~bicrl.model.paper_gridworld`, 40 Boltzmann
trajectories with beta 1, ``Uniform(-30, 0)`` and ``Bernoulli(0.5)`` priors) is sampled twice
with Grid Walk, once in each precision, from the same demonstrations. Every constraint
marginal and E[penalty] must agree within 4 combined Monte Carlo standard errors
(``sqrt(mcse32^2 + mcse64^2)``, ArviZ's ESS-based MCSE of each run).

Kernel settings. The demo's flip ratio 20 moves the penalty once in 21 steps with step 1,
while its posterior spans about 10 units (90% interval about [-18, -9]): in a few thousand
steps its ESS is a handful and no MCSE is trustworthy. Here the flip ratio is 3 and the
penalty step 4 (a quarter of the proposals move the penalty, about a third of those are
accepted), which gave a penalty ESS of a few thousand over 8 chains x 10,000 draws, with
every chain's quantiles alike. A wider step (8, flip ratio 2) let one chain in eight jump to
penalties near -28, a plateau about 15 nats below the main mode that it left only slowly
(R-hat 1.17): a mixing failure, not a precision effect.

Starting point. Every chain starts with all bits off and penalty -15. A chain that starts
(or wanders) at a penalty above the nominal reward -1 turns many bits on for free and then
stays on that ridge: a metastable mode about 65 nats below the main one, of negligible
posterior mass, that one chain in eight entered from a prior draw in a trial run. Where a
chain ends up is not a property of the precision, so the comparison starts every chain in
the main mode.
"""

from __future__ import annotations

import arviz as az
import jax
import numpy as np
import pytest

from bicrl.analysis.convert import flat_constraints, mcmc_to_datatree
from bicrl.model import (
    make_demonstrations,
    make_problem,
    paper_constraint_prior,
    paper_gridworld,
    simulate_boltzmann_demonstrations,
)
from bicrl.samplers.run import run_grid_walk
from bicrl.samplers.run_settings import make_run_settings

N_CHAINS = 8
N_SAMPLES = 10_000
N_MCSE = 4.0


def _demonstrations_as_ids():
    environment = paper_gridworld()
    demonstrations = simulate_boltzmann_demonstrations(
        jax.random.key(0),
        environment.mdp,
        environment.true_constraints.astype(np.int32),
        environment.true_penalty,
        1.0,
        40,
        environment.start_states,
    )
    return np.asarray(demonstrations.state), np.asarray(demonstrations.action)


def _posterior_summary(states, actions, seed):
    """Means and MCSEs of the constraint marginals and the penalty, in the current precision."""
    environment = paper_gridworld()
    n_states = environment.mdp.n_states
    demonstrations = make_demonstrations(states, actions, None, n_states=n_states, n_actions=4)
    mcmc = run_grid_walk(
        make_problem(environment.mdp, demonstrations, constraint_prior=paper_constraint_prior()),
        make_run_settings(num_samples=N_SAMPLES, num_warmup=1000, num_chains=N_CHAINS, seed=seed),
        flip_ratio=3.0,
        step_size=4.0,
        init_params={
            "constraints": np.zeros((N_CHAINS, n_states), np.int32),
            "penalty": np.full(N_CHAINS, -15.0, np.asarray(environment.mdp.rewards).dtype),
        },
    )
    tree = mcmc_to_datatree(mcmc, grid_shape=environment.grid_shape)
    means = tree["posterior"].mean(dim=("chain", "draw"))
    mcse = az.mcse(tree, var_names=["constraints", "penalty"])
    rhat = az.rhat(tree, var_names=["penalty"])
    return {
        "marginals": flat_constraints(means["constraints"].values, environment.grid_shape),
        "marginals_mcse": flat_constraints(mcse["constraints"].values, environment.grid_shape),
        "penalty": float(means["penalty"]),
        "penalty_mcse": float(mcse["penalty"]),
        "penalty_rhat": float(rhat["penalty"]),
        "dtype": np.asarray(mcmc.get_samples()["penalty"]).dtype,
    }


@pytest.mark.slow
def test_float32_and_float64_give_the_same_posterior_on_the_demo_setting():
    states, actions = _demonstrations_as_ids()
    # Both precisions set explicitly: a test module that flips the global x64 flag must not turn
    # the float32 run into a second float64 run.
    with jax.enable_x64(False):
        single = _posterior_summary(states, actions, seed=11)
    with jax.enable_x64(True):
        double = _posterior_summary(states, actions, seed=12)
    assert (single["dtype"], double["dtype"]) == (np.float32, np.float64)

    report = (
        f"E[penalty]: float32 {single['penalty']:.3f} +- {single['penalty_mcse']:.3f} (R-hat "
        f"{single['penalty_rhat']:.3f}), float64 {double['penalty']:.3f} +- {double['penalty_mcse']:.3f} "
        f"(R-hat {double['penalty_rhat']:.3f})"
    )
    for run in (single, double):
        assert run["penalty_rhat"] < 1.05, report  # converged: otherwise the MCSEs mean nothing
    penalty_tolerance = N_MCSE * np.hypot(single["penalty_mcse"], double["penalty_mcse"])
    assert abs(single["penalty"] - double["penalty"]) <= penalty_tolerance, report

    combined = np.hypot(single["marginals_mcse"], double["marginals_mcse"])
    difference = np.abs(single["marginals"] - double["marginals"])
    # A bit that never moved in either run has no MCSE: then both runs must agree exactly.
    frozen = ~(combined > 0)
    assert np.all(difference[frozen] == 0), (np.flatnonzero(frozen), single["marginals"][frozen])
    worst = int(np.argmax(np.where(frozen, 0, difference / np.where(frozen, 1, combined))))
    print(report, f"; largest marginal difference {difference.max():.4f} (state {int(np.argmax(difference))})")
    assert np.all(difference[~frozen] <= N_MCSE * combined[~frozen]), (
        f"{report}; worst state {worst}: float32 {single['marginals'][worst]:.4f}, "
        f"float64 {double['marginals'][worst]:.4f}, combined MCSE {combined[worst]:.4f}"
    )
