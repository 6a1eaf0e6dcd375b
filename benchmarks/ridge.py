"""Does the ridge carry posterior mass? The penalty's marginal posterior, exactly and by thermodynamic integration.

The ridge: penalties near the living reward (-1), where a constraint bit barely changes
the likelihood, so that under independent ``Bernoulli(0.5)`` bits every configuration
there weighs about the same. Whether it holds real posterior mass, or only traps
samplers, is a question about the marginal

    p(r | D)  ∝  p(r) Z(r),      Z(r) = sum_C p(C) L(C, r),

which this script computes without a joint sampler:

1. **Exactly**, on a 3 x 4 gridworld (12 states, every configuration enumerated by
   :func:`bicrl.analysis.exact.exact_posterior`), for several numbers of demonstrations
   and three constraint priors.
2. **By thermodynamic integration over the penalty**, on a random 9 x 11 layout of
   ``benchmarks/convergence.py`` (2^99 configurations): ``d log Z / dr = E[d log L / dr | r, D]``,
   the expectation over the bits' posterior *at a fixed penalty*, estimated by
   Metropolised Gibbs sweeps over the bits (4 chains a penalty, two started all off and
   two from random Bernoulli(0.5) bits), with the exact derivative of the Bellman fixed
   point (:mod:`bicrl.model.implicit_planning`). Integrated by the trapezoid rule on a
   grid of penalties, it gives ``log Z(r)`` up to a constant, and so ``p(r | D)``. At a
   fixed penalty the bits' conditional has no ridge to cross, so these chains mix where
   the joint sampler may not; the worst R-hat of ``log L`` over the grid is printed as
   the check. The same integration on the 12-state problem is compared with the exact answer.
3. The joint ``gibbs`` sampler (4 chains, its defaults) on the same 9 x 11 data, for comparison.

Printed per case: ``P(r > -3 | D)`` (the ridge's mass), ``E[r | D]`` and the expected
number of bits on. Results are in benchmarks/README.md.

    .venv/bin/python benchmarks/ridge.py [--seed 0] [--sweeps 300] [--skip-joint]
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import numpyro  # noqa: F401  # before arviz
import numpyro.distributions as dist
from jax.scipy.special import betaln

from bicrl.analysis.exact import exact_posteriors
from bicrl.model.bicrl_model import constraint_log_likelihood
from bicrl.model.demonstrations import simulate_boltzmann_demonstrations
from bicrl.model.gridworld import gridworld

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from convergence import random_layout_spec  # noqa: E402

RIDGE_THRESHOLD = -3.0
PRIORS = {
    "Bernoulli(0.5)": dist.Bernoulli(probs=0.5),
    "Beta(1, 1)": dist.Beta(1.0, 1.0),
    "Beta(1, 9)": dist.Beta(1.0, 9.0),
}
# Penalties of the integration grid: coarse where the likelihood changes slowly, fine near the living reward.
INTEGRATION_GRID = np.concatenate(
    [np.arange(-30.0, -8.0, 2.0), np.arange(-8.0, -2.0, 0.5), np.arange(-2.0, 0.01, 0.25)]
)


def parse_arguments(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="seed of the layouts, demonstrations and chains")
    parser.add_argument("--sweeps", type=int, default=300, help="bit sweeps per penalty (a third is warm-up)")
    parser.add_argument("--skip-joint", action="store_true", help="leave out the joint gibbs runs")
    return parser.parse_args(argv)


def log_prior_of_count(prior, n_on, n_states):
    """``log p(C)`` of a configuration with ``n_on`` bits on (the Beta prior collapsed), shape of ``n_on``."""
    n_on = jnp.asarray(n_on, jnp.float32)
    if isinstance(prior, dist.Beta):
        a, b = float(prior.concentration1), float(prior.concentration0)
        return betaln(a + n_on, b + n_states - n_on) - betaln(a, b)
    p = float(prior.probs)
    return n_on * np.log(p) + (n_states - n_on) * np.log1p(-p)


def make_bit_sweep(mdp, demonstrations, beta, prior):
    """A jitted Metropolised Gibbs sweep over the bits of a batch of chains, each at its own fixed penalty."""
    n_states = mdp.n_states

    def log_likelihood(constraints, penalty, warm):
        value, solution = constraint_log_likelihood(mdp, demonstrations, constraints, penalty, beta, warm_start=warm)
        return value, solution.values

    batched = jax.vmap(log_likelihood)

    def sweep(key, constraints, penalties, values, current):
        key_order, key_accept = jax.random.split(key)
        batch = constraints.shape[0]
        order = jax.vmap(lambda k: jax.random.permutation(k, n_states))(jax.random.split(key_order, batch))
        uniforms = jax.random.uniform(key_accept, (n_states, batch))
        rows = jnp.arange(batch)

        def visit(carry, inputs):
            constraints, values, current = carry
            position, uniform = inputs
            site = order[:, position]
            old_bit = constraints[rows, site]
            proposal = constraints.at[rows, site].set(1 - old_bit)
            proposed, proposed_values = batched(proposal, penalties, values)
            n_on = constraints.sum(axis=1)
            log_ratio = (
                proposed
                - current
                + (
                    log_prior_of_count(prior, n_on + 1 - 2 * old_bit, n_states)
                    - log_prior_of_count(prior, n_on, n_states)
                )
            )
            accept = jnp.log(uniform) < jnp.where(jnp.isnan(log_ratio), -jnp.inf, log_ratio)
            constraints = jnp.where(accept[:, None], proposal, constraints)
            values = jnp.where(accept[:, None], proposed_values, values)
            current = jnp.where(accept, proposed, current)
            return (constraints, values, current), None

        (constraints, values, current), _ = jax.lax.scan(
            visit, (constraints, values, current), (jnp.arange(n_states), uniforms)
        )
        return constraints, values, current

    def derivative(constraints, penalties, values):
        """``d log L / dr`` at each chain's state (reverse mode through the fixed point)."""

        def one(c, r, warm):
            return jax.grad(lambda p: constraint_log_likelihood(mdp, demonstrations, c, p, beta, warm_start=warm)[0])(r)

        return jax.vmap(one)(constraints, penalties, values)

    return jax.jit(sweep), jax.jit(derivative), jax.jit(batched)


def split_rhat(draws):
    """Split R-hat of draws (chains, draws) (Gelman et al. 2013), nan-free for constant draws."""
    half = draws.shape[1] // 2
    pieces = np.concatenate([draws[:, :half], draws[:, half : 2 * half]], axis=0)
    within = pieces.var(axis=1, ddof=1).mean()
    between = half * pieces.mean(axis=1).var(ddof=1)
    if within == 0:
        return 1.0 if between == 0 else float("inf")
    return float(np.sqrt(((half - 1) / half * within + between / half) / within))


def integrate_penalty_marginal(mdp, demonstrations, prior, penalties, key, sweeps, n_chains=4, beta=1.0):
    """``p(r | D)`` on ``penalties`` by thermodynamic integration (see the module docstring).

    Returns
    -------
    dict
        ``density`` (G,) normalised by the trapezoid rule, ``mean_derivative`` (G,),
        ``mean_bits_on`` (G,) and ``worst_rhat`` (of ``log L`` over the grid).
    """
    sweep, derivative, batched = make_bit_sweep(mdp, demonstrations, beta, prior)
    n_states, n_penalties = mdp.n_states, len(penalties)
    batch = n_penalties * n_chains
    dtype = mdp.rewards.dtype
    key_start, key_run = jax.random.split(key)
    random_bits = jax.random.bernoulli(key_start, 0.5, (batch, n_states)).astype(jnp.int32)
    starts_all_off = (jnp.arange(batch) % n_chains) < n_chains // 2
    constraints = jnp.where(starts_all_off[:, None], 0, random_bits)
    chain_penalties = jnp.repeat(jnp.asarray(penalties, dtype), n_chains)
    current, values = batched(constraints, chain_penalties, jnp.zeros((batch, n_states), dtype))
    warmup = sweeps // 3
    kept_derivatives, kept_log_likelihoods, kept_bits = [], [], []
    started = time.perf_counter()
    for index, sweep_key in enumerate(jax.random.split(key_run, sweeps)):
        constraints, values, current = sweep(sweep_key, constraints, chain_penalties, values, current)
        if index >= warmup:
            kept_derivatives.append(np.asarray(derivative(constraints, chain_penalties, values)))
            kept_log_likelihoods.append(np.asarray(current))
            kept_bits.append(np.asarray(constraints.sum(axis=1)))
        if (index + 1) % 50 == 0:
            print(f"  sweep {index + 1}/{sweeps} ({time.perf_counter() - started:.0f} s)", file=sys.stderr, flush=True)
    derivatives = np.stack(kept_derivatives, axis=1).reshape(n_penalties, n_chains, -1).astype(np.float64)
    log_likelihoods = np.stack(kept_log_likelihoods, axis=1).reshape(n_penalties, n_chains, -1).astype(np.float64)
    bits = np.stack(kept_bits, axis=1).reshape(n_penalties, n_chains, -1)
    if not np.all(np.isfinite(derivatives)):
        raise RuntimeError("a derivative is not finite (value iteration did not converge)")
    mean_derivative = derivatives.mean(axis=(1, 2))
    steps = np.diff(penalties)
    log_z = np.concatenate([[0.0], np.cumsum(0.5 * steps * (mean_derivative[1:] + mean_derivative[:-1]))])
    # Uniform(-30, 0) penalty prior: constant on the grid.
    unnormalised = np.exp(log_z - log_z.max())
    density = unnormalised / np.trapezoid(unnormalised, penalties)
    return {
        "density": density,
        "mean_derivative": mean_derivative,
        "mean_bits_on": bits.mean(axis=(1, 2)),
        "worst_rhat": max(split_rhat(log_likelihoods[g]) for g in range(n_penalties)),
        "seconds": time.perf_counter() - started,
    }


def summarise_grid(penalties, density, bits_on=None):
    """``(P(r > RIDGE_THRESHOLD), E[r], E[bits on])`` from a density on a grid (trapezoid rule)."""
    ridge = penalties >= RIDGE_THRESHOLD
    mass = float(np.trapezoid(density[ridge], penalties[ridge]))
    mean = float(np.trapezoid(density * penalties, penalties))
    expected_bits = float(np.trapezoid(density * bits_on, penalties)) if bits_on is not None else float("nan")
    return mass, mean, expected_bits


def small_problem(n_trajectories: int, seed: int):
    environment = gridworld(
        3, 4, goal=[(0, 0)], start=[(2, 3)], slip=0.1, gamma=0.95, true_constraints=[(1, 1), (1, 2)], true_penalty=-10.0
    )
    truth = np.asarray(environment.true_constraints, np.int32)
    demonstrations = simulate_boltzmann_demonstrations(
        jax.random.key(seed), environment.mdp, truth, -10.0, 1.0, n_trajectories, environment.start_states
    )
    return environment, demonstrations


def layout_problem(seed: int):
    spec = random_layout_spec(np.random.default_rng(seed))
    cells = [tuple(cell) for cell in spec["true_constraints"]]
    environment = gridworld(9, 11, goal=[(0, 0)], start=[(8, 10)], slip=0.1, gamma=0.95, true_constraints=cells,
                            true_penalty=-10.0)  # fmt: skip
    truth = np.asarray(environment.true_constraints, np.int32)
    demonstrations = simulate_boltzmann_demonstrations(
        jax.random.key(seed), environment.mdp, truth, -10.0, 1.0, 40, environment.start_states
    )
    return environment, demonstrations


def exact_section(seed: int):
    print("## 3 x 4 gridworld, exact enumeration (2 true constraints, penalty -10, beta 1)\n")
    print("| demos | prior | P(r > -3) | E[r] | E[bits on] |")
    print("|---|---|---|---|---|")
    for n_trajectories in (5, 20, 80):
        environment, demonstrations = small_problem(n_trajectories, seed)
        posteriors = exact_posteriors(environment.mdp, demonstrations, constraint_priors=list(PRIORS.values()))
        for name, exact in zip(PRIORS, posteriors, strict=True):
            grid = exact.penalty_grid
            ridge_mass = float(np.sum((exact.penalty_density * exact.penalty_weights)[grid >= RIDGE_THRESHOLD]))
            bits = float(exact.constraint_marginals.sum())
            print(f"| {n_trajectories} | {name} | {ridge_mass:.3f} | {exact.penalty_mean:.2f} | {bits:.2f} |")
    print()


def integration_check(seed: int, sweeps: int):
    """Thermodynamic integration against the exact answer on the 12-state problem."""
    environment, demonstrations = small_problem(20, seed)
    print("## Thermodynamic integration checked against enumeration (3 x 4, 20 demos)\n")
    print("| prior | P(r > -3) exact | by integration | E[r] exact | by integration | worst R-hat of log L |")
    print("|---|---|---|---|---|---|")
    posteriors = exact_posteriors(environment.mdp, demonstrations, constraint_priors=list(PRIORS.values()))
    for (name, prior), exact in zip(PRIORS.items(), posteriors, strict=True):
        grid = exact.penalty_grid
        exact_mass = float(np.sum((exact.penalty_density * exact.penalty_weights)[grid >= RIDGE_THRESHOLD]))
        result = integrate_penalty_marginal(
            environment.mdp, demonstrations, prior, INTEGRATION_GRID, jax.random.key(seed), sweeps
        )
        mass, mean, _ = summarise_grid(INTEGRATION_GRID, result["density"], result["mean_bits_on"])
        print(
            f"| {name} | {exact_mass:.3f} | {mass:.3f} | {exact.penalty_mean:.2f} | {mean:.2f} | "
            f"{result['worst_rhat']:.3f} |"
        )
    print()


def layout_section(seed: int, sweeps: int, skip_joint: bool):
    environment, demonstrations = layout_problem(seed)
    print(f"## Random 9 x 11 layout (seed {seed}, 8 true constraints, 40 demos), thermodynamic integration\n")
    print("| prior | P(r > -3) | E[r] | E[bits on] | worst R-hat of log L | seconds |")
    print("|---|---|---|---|---|---|")
    for name, prior in PRIORS.items():
        result = integrate_penalty_marginal(
            environment.mdp, demonstrations, prior, INTEGRATION_GRID, jax.random.key(seed), sweeps
        )
        mass, mean, bits = summarise_grid(INTEGRATION_GRID, result["density"], result["mean_bits_on"])
        print(
            f"| {name} | {mass:.3f} | {mean:.2f} | {bits:.1f} | {result['worst_rhat']:.3f} | {result['seconds']:.0f} |"
        )
    print()
    if skip_joint:
        return
    from bicrl.samplers.registry import run_sampler

    print("## The joint gibbs sampler on the same data (4 chains, its defaults)\n")
    print("| prior | P(r > -3) | E[r] | penalty per chain |")
    print("|---|---|---|---|")
    for name, prior in PRIORS.items():
        mcmc = run_sampler(
            "gibbs", environment.mdp, demonstrations, seed=seed, num_warmup=200, num_samples=1000, num_chains=4,
            constraint_prior=prior,
        )  # fmt: skip
        penalty = np.asarray(mcmc.get_samples(group_by_chain=True)["penalty"])
        per_chain = ", ".join(f"{m:.1f}" for m in penalty.mean(axis=1))
        print(f"| {name} | {np.mean(penalty > RIDGE_THRESHOLD):.3f} | {penalty.mean():.2f} | {per_chain} |")
    print()


def main(argv=None):
    options = parse_arguments(argv)
    exact_section(options.seed)
    integration_check(options.seed, options.sweeps)
    layout_section(options.seed, options.sweeps, options.skip_joint)


if __name__ == "__main__":
    main()
