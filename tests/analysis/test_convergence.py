"""The convergence verdict on synthetic posteriors whose answer is known."""

import numpy as np
import pytest

from bicrl.analysis.convergence import MAX_RHAT, convergence, format_convergence
from bicrl.analysis.convert import samples_to_datatree

N_CHAINS, N_DRAWS, N_STATES = 4, 1000, 6


def _tree(penalty, constraints, conditional=None):
    stats = {"lp": np.zeros(penalty.shape)}
    if conditional is not None:
        stats["conditional_probability"] = conditional
    return samples_to_datatree({"penalty": penalty, "constraints": constraints}, stats, grid_shape=(2, 3))


def _independent_draws(seed=0, p=0.3):
    rng = np.random.default_rng(seed)
    penalty = rng.normal(-10.0, 2.0, (N_CHAINS, N_DRAWS))
    constraints = (rng.random((N_CHAINS, N_DRAWS, N_STATES)) < p).astype(np.int32)
    return penalty, constraints


def test_independent_chains_converge():
    verdict = convergence(_tree(*_independent_draws()))
    assert verdict.converged, verdict
    assert verdict.max_rhat <= MAX_RHAT and verdict.min_ess_bulk >= 400 and verdict.never_moved == 0
    assert "Verdict: converged" in format_convergence(verdict)


def test_a_bit_that_never_moved_is_unconverged():
    penalty, constraints = _independent_draws()
    constraints[..., 4] = 0
    verdict = convergence(_tree(penalty, constraints))
    assert not verdict.converged
    assert verdict.never_moved == 1
    assert verdict.max_rhat == np.inf
    assert verdict.worst == "constraints[1, 1]"
    assert "never changed" in verdict.cause
    assert "NOT converged" in format_convergence(verdict)


def test_a_pinned_bit_with_its_conditional_recorded_is_judged_by_the_conditional():
    penalty, constraints = _independent_draws()
    constraints[..., 4] = 0
    rng = np.random.default_rng(1)
    conditional = np.full((N_CHAINS, N_DRAWS, N_STATES), 0.3) + rng.normal(0.0, 0.01, (N_CHAINS, N_DRAWS, N_STATES))
    conditional[..., 4] = 1e-6 * rng.random((N_CHAINS, N_DRAWS))
    verdict = convergence(_tree(penalty, constraints, conditional))
    assert verdict.converged, verdict
    assert verdict.never_moved == 0


def test_an_exactly_constant_conditional_is_known_exactly():
    penalty, constraints = _independent_draws()
    rng = np.random.default_rng(2)
    conditional = np.full((N_CHAINS, N_DRAWS, N_STATES), 0.3) + rng.normal(0.0, 0.01, (N_CHAINS, N_DRAWS, N_STATES))
    conditional[..., 0] = 0.0
    assert convergence(_tree(penalty, constraints, conditional)).converged


def test_chains_in_different_modes_are_named_as_the_cause():
    penalty, constraints = _independent_draws()
    penalty[0] += 12.0
    verdict = convergence(_tree(penalty, constraints))
    assert not verdict.converged
    assert verdict.worst == "penalty"
    assert "different modes" in verdict.cause
    assert verdict.chain_penalty_means[0] == pytest.approx(-(10.0 - 12.0), abs=0.3)


def test_too_few_effective_draws_asks_for_a_longer_run():
    rng = np.random.default_rng(3)
    # A slow AR(1) penalty: every chain explores the same law, but with few effective draws.
    penalty = np.zeros((N_CHAINS, N_DRAWS))
    for t in range(1, N_DRAWS):
        penalty[:, t] = 0.995 * penalty[:, t - 1] + rng.normal(0.0, 0.1, N_CHAINS)
    _, constraints = _independent_draws()
    verdict = convergence(_tree(penalty, constraints))
    assert not verdict.converged
    assert verdict.min_ess_bulk < 400
    assert "--steps" in verdict.remedy


def test_a_small_disagreement_with_enough_effective_draws_is_named_by_its_r_hat():
    penalty, constraints = _independent_draws()
    penalty[0] += 0.8  # 0.4 sd: the chains overlap, but split R-hat sees it (1.014 here)
    verdict = convergence(_tree(penalty, constraints))
    assert not verdict.converged and verdict.worst == "penalty"
    assert MAX_RHAT < verdict.max_rhat < 1.1 and verdict.min_ess_bulk >= 400
    assert "differ slightly" in verdict.cause and "R-hat" in verdict.cause
    assert "too few effective draws" not in verdict.cause
    assert "--steps" in verdict.remedy


def test_one_chain_never_converges():
    penalty, constraints = _independent_draws()
    verdict = convergence(_tree(penalty[:1], constraints[:1]))
    assert not verdict.converged
    assert "--chains 4" in verdict.remedy


def test_attributes_are_netcdf_scalars():
    attributes = convergence(_tree(*_independent_draws())).as_attributes()
    assert attributes["convergence"] == "converged"
    assert all(isinstance(value, (str, int, float)) for value in attributes.values())


def test_warm_up_restarts_are_reported_with_their_bounds_and_survive_a_posterior_file(tmp_path):
    from bicrl.io import read_posterior, write_posterior

    tree = _tree(*_independent_draws())
    assert convergence(tree).restarted_chains == ()
    tree.attrs.update({"warmup_restarts": [0, 2, 0, 1], "warmup_log_mass_bound": [24.0, -37.2, 23.5, -9.6]})
    path = tmp_path / "posterior.nc"
    write_posterior(path, tree)
    verdict = convergence(read_posterior(path))
    assert verdict.converged
    assert verdict.restarted_chains == (1, 3)
    assert verdict.restart_log_mass_bounds == pytest.approx((-37.2, -9.6))
    text = format_convergence(verdict)
    assert "chain(s) 1, 3 restarted from another chain" in text and "e^-37, e^-10" in text
    assert text.splitlines()[-1].startswith("Verdict: converged")


def _conditionals(seed, level=0.3):
    rng = np.random.default_rng(seed)
    return np.full((N_CHAINS, N_DRAWS, N_STATES), level) + rng.normal(0.0, 0.01, (N_CHAINS, N_DRAWS, N_STATES))


def test_a_rare_bit_every_chain_agrees_on_is_not_judged_by_its_r_hat():
    # The conditional of a bit at about 1e-7 whose scale differs between chains (as when it is a steep function of
    # the penalty, and one chain made an excursion): its rank R-hat is large, its mean is 1e-7 in every chain.
    penalty, constraints = _independent_draws()
    conditional = _conditionals(4)
    rng = np.random.default_rng(5)
    conditional[..., 2] = 1e-7 * rng.random((N_CHAINS, N_DRAWS)) * np.array([1.0, 1.0, 1.0, 3.0])[:, None]
    tree = _tree(penalty, constraints, conditional)
    from bicrl.analysis.convergence import bit_diagnostics

    assert bit_diagnostics(tree).rhat[2] > 1.1  # what a per-bit R-hat would have judged
    verdict = convergence(tree)
    assert verdict.converged, verdict
    assert verdict.disagreeing_bits == 0
    assert "every chain agrees" in format_convergence(verdict)


def test_a_rare_bit_one_chain_finds_common_is_unconverged():
    penalty, constraints = _independent_draws()
    conditional = _conditionals(6)
    conditional[..., 2] = 1e-4
    conditional[3, :, 2] = 0.12  # pooled mean 0.03, below the band; chain 3 puts it inside
    verdict = convergence(_tree(penalty, constraints, conditional))
    assert not verdict.converged
    assert verdict.disagreeing_bits == 1
    assert "disagree" in verdict.cause and "--warmup" in verdict.remedy
    assert "1 the chains disagree on" in format_convergence(verdict)
    assert verdict.as_attributes()["convergence_disagreeing_bits"] == 1


def test_a_rare_bit_one_chain_puts_across_the_band_by_monte_carlo_error_alone_is_judged_by_its_r_hat():
    # Independent conditionals of mean 0.04 (sd 0.06), chain 3's of mean 0.051: its mean lies across the band's
    # edge, by far less than the draws' spread. R-hat and ESS judge it, as for an uncertain bit, and pass.
    penalty, constraints = _independent_draws()
    conditional = _conditionals(8)
    rng = np.random.default_rng(9)
    means = np.array([0.04, 0.04, 0.04, 0.051])[:, None]
    conditional[..., 2] = rng.beta(0.4 * means / 0.04, 9.6 * np.ones_like(means), (N_CHAINS, N_DRAWS))
    from bicrl.analysis.convergence import bit_diagnostics, straddling_bits

    diagnostics = bit_diagnostics(_tree(penalty, constraints, conditional))
    assert diagnostics.mean[2] < 0.05 and diagnostics.chain_mean[3, 2] > 0.05 and straddling_bits(diagnostics)[2]
    verdict = convergence(_tree(penalty, constraints, conditional))
    assert verdict.converged, verdict
    assert verdict.disagreeing_bits == 0
    # With too few effective draws the same bit fails, on its ESS: it is judged as an uncertain bit.
    sticky = np.repeat(conditional[:, : N_DRAWS // 50], 50, axis=1)
    assert not convergence(_tree(penalty, constraints, sticky)).converged


def test_a_near_certain_bit_one_chain_doubts_is_unconverged():
    penalty, constraints = _independent_draws()
    conditional = _conditionals(7)
    conditional[..., 5] = 1.0 - 1e-4
    conditional[0, :, 5] = 0.85  # pooled mean 0.96
    verdict = convergence(_tree(penalty, constraints, conditional))
    assert not verdict.converged and verdict.disagreeing_bits == 1


def test_a_rare_bit_that_never_moved_still_counts_as_unsampled():
    # 0/1 draws, no conditional: a bit at 0 in every draw of every chain is rare *and* never sampled.
    penalty, constraints = _independent_draws()
    constraints[..., 3] = 0
    verdict = convergence(_tree(penalty, constraints))
    assert not verdict.converged and verdict.never_moved == 1 and verdict.max_rhat == np.inf


def test_a_shared_rationality_scale_whose_chains_disagree_is_unconverged():
    penalty, constraints = _independent_draws()
    rng = np.random.default_rng(3)
    beta = np.exp(rng.normal(0.0, 0.3, (N_CHAINS, N_DRAWS, 2)))
    # Chain 0's scale sits apart from the others: only the scale's R-hat can see it.
    scale = np.exp(rng.normal(0.0, 0.3, (N_CHAINS, N_DRAWS)) + np.array([2.0, 0.0, 0.0, 0.0])[:, None])
    tree = samples_to_datatree(
        {"penalty": penalty, "constraints": constraints, "beta": beta, "beta_scale": scale},
        {"lp": np.zeros(penalty.shape)},
        grid_shape=(2, 3),
        demonstrator_names=["alice", "bob"],
    )
    verdict = convergence(tree)
    assert not verdict.converged
    assert verdict.worst == "beta_scale"


def test_every_task_s_penalty_and_the_hyperparameters_are_judged():
    # Per-task penalties: one task's chains disagree, and the verdict names that task.
    rng = np.random.default_rng(3)
    _, constraints = _independent_draws()
    penalty = rng.normal(-10.0, 2.0, (N_CHAINS, N_DRAWS, 2))
    penalty[0, :, 1] -= 8.0
    samples = {
        "constraints": constraints,
        "penalty": penalty,
        "penalty_location": rng.normal(-10.0, 1.0, (N_CHAINS, N_DRAWS)),
        "penalty_spread": rng.gamma(4.0, 1.0, (N_CHAINS, N_DRAWS)),
    }
    tree = samples_to_datatree(samples, {"lp": np.zeros((N_CHAINS, N_DRAWS))}, grid_shape=(2, 3), task_names=["a", "b"])
    verdict = convergence(tree)
    assert not verdict.converged and verdict.worst == "penalty[b]"
    assert len(verdict.chain_penalty_means) == N_CHAINS
    penalty[0, :, 1] += 8.0
    stats = {"lp": np.zeros((N_CHAINS, N_DRAWS))}
    agreeing = samples_to_datatree({**samples, "penalty": penalty}, stats, grid_shape=(2, 3), task_names=["a", "b"])
    assert convergence(agreeing).converged
