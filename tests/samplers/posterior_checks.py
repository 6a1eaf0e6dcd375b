"""Comparison of sampled and exact posteriors within Monte Carlo standard errors."""

import arviz as az
import numpy as np

from bicrl.analysis.convert import flat_constraints


def assert_matches_exact(tree, exact, grid_shape=None, n_mcse=4.0, extra_sites=()):
    """Every constraint marginal and E[penalty] within ``n_mcse`` MCSE (from ArviZ ESS) of ``exact``."""
    mcse = az.mcse(tree, var_names=["constraints", "penalty", *extra_sites])  # the posterior node
    means = tree["posterior"].mean(dim=("chain", "draw"))
    sampled_marginals = flat_constraints(means["constraints"].values, grid_shape)
    marginal_mcse = flat_constraints(mcse["constraints"].values, grid_shape)
    # A bit that never moved has no MCSE: the test must then be rerun with a better budget.
    assert np.all(np.isfinite(marginal_mcse)) and np.all(marginal_mcse > 0), marginal_mcse
    errors = np.abs(sampled_marginals - exact.constraint_marginals)
    report = (
        f"sampled {np.round(sampled_marginals, 4)}\nexact   {np.round(exact.constraint_marginals, 4)}\n"
        f"mcse    {np.round(marginal_mcse, 4)}\n"
        f"penalty sampled {float(means['penalty']):.4f} exact {exact.penalty_mean:.4f} "
        f"mcse {float(mcse['penalty']):.4f}"
    )
    assert np.all(errors <= n_mcse * marginal_mcse), report
    assert abs(float(means["penalty"]) - exact.penalty_mean) <= n_mcse * float(mcse["penalty"]), report
    if "constraint_probability" in extra_sites:
        error = abs(float(means["constraint_probability"]) - exact.constraint_probability_mean)
        assert error <= n_mcse * float(mcse["constraint_probability"]), report
    if "beta" in extra_sites:
        sampled_beta = float(tree["posterior"]["beta"].mean())
        report += f"\nbeta sampled {sampled_beta:.4f} exact {exact.rationality_mean:.4f} mcse {float(mcse['beta']):.4f}"
        assert abs(sampled_beta - exact.rationality_mean) <= n_mcse * float(mcse["beta"]), report
    return report
