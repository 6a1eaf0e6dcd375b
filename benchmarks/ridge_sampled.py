"""Does the ridge carry posterior mass on 99 states? Chains started in both modes, under Bernoulli(0.5).

The exact answer (``benchmarks/ridge.py``) needs a grid small enough to enumerate. On the
9 x 11 layouts of ``benchmarks/convergence.py`` (8 true constraints, penalty -10, 40
Boltzmann demonstrations with beta 1) this script asks the sampler instead, in a way that
does not depend on where a chain starts: per layout, 4 chains of ``gibbs`` under the paper's
``Bernoulli(0.5)`` bits, **two started at the truth** (the true bits, penalty -10) and **two
on the ridge** (every bit off, penalty -0.5, just above the living reward -1), with no
annealing and no warm-up restarts (so each chain is a plain Markov chain at the posterior
from its start), 4 joint moves per sweep (flip a bit and redraw the penalty: the move that
crosses between the two), 200 warm-up + 2000 kept sweeps.

If chains from both starts end in one mode, the posterior's mass is there. If each stays
where it started, the chains alone say nothing of the modes' masses, so a bound does: the
ridge's mass is at most its prior mass times the largest likelihood in it, and the whole
posterior's mass is at least that of one bit vector with the penalty integrated out
(:func:`mass_bound`; the bound the warm-up restarts use, :mod:`bicrl.samplers.restarts`).
The same layouts are then run with the default ``Beta(1, 9)`` prior.

Printed per layout and prior: the per-chain mean penalty, ``P(r > -3)`` and mean number of
bits on, the worst split R-hat over the penalty and every bit (the verdict of ``bicrl infer``), the
likelihood gap between the best bit vector (penalty integrated out) and the best ridge point
found, and the log of the bound on the ridge's share. Results in
benchmarks/README.md ("The ridge").

    .venv/bin/python benchmarks/ridge_sampled.py [--layouts 3] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpyro

numpyro.set_host_device_count(2)  # before JAX starts: the chains run side by side on 2 cores

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import numpyro.distributions as dist  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

from convergence import random_layout_spec  # noqa: E402

from bicrl.analysis.convergence import convergence  # noqa: E402
from bicrl.analysis.convert import mcmc_to_datatree  # noqa: E402
from bicrl.compilation_cache import enable_compilation_cache  # noqa: E402
from bicrl.model import gridworld, make_problem  # noqa: E402
from bicrl.model.bicrl_model import constraint_log_likelihood  # noqa: E402
from bicrl.model.demonstrations import simulate_boltzmann_demonstrations  # noqa: E402
from bicrl.samplers.registry import run_sampler  # noqa: E402
from bicrl.samplers.run_settings import make_run_settings  # noqa: E402

RIDGE_THRESHOLD = -3.0
RIDGE_START_PENALTY = -0.5
TRUE_PENALTY = -10.0
PRIORS = {"Bernoulli(0.5)": dist.Bernoulli(probs=0.5), "Beta(1, 9)": dist.Beta(1.0, 9.0)}


def parse_arguments(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layouts", type=int, default=3, help="random 9 x 11 layouts")
    parser.add_argument("--seed", type=int, default=0, help="seed of the layouts, demonstrations and chains")
    parser.add_argument("--draws", type=int, default=2000, help="kept sweeps per chain")
    return parser.parse_args(argv)


def layout_problem(spec: dict, rng_key):
    environment = gridworld(
        spec["rows"],
        spec["cols"],
        goal=[tuple(cell) for cell in spec["goal"]],
        start=[tuple(cell) for cell in spec["start"]],
        slip=spec["slip"],
        gamma=spec["gamma"],
        true_constraints=[tuple(cell) for cell in spec["true_constraints"]],
        true_penalty=spec["true_penalty"],
    )
    truth = np.asarray(environment.true_constraints, np.int32)
    demonstrations = simulate_boltzmann_demonstrations(
        rng_key, environment.mdp, truth, TRUE_PENALTY, 1.0, 40, environment.start_states
    )
    return environment, truth, demonstrations


def starts(truth: np.ndarray, prior) -> dict:
    """Two chains at the truth, two on the ridge (bits off, penalty just above the living reward)."""
    n_states = truth.shape[0]
    constraints = np.stack([truth, truth, np.zeros(n_states, np.int32), np.zeros(n_states, np.int32)])
    params = {
        "constraints": jnp.asarray(constraints, jnp.int32),
        "penalty": jnp.asarray([TRUE_PENALTY, TRUE_PENALTY, RIDGE_START_PENALTY, RIDGE_START_PENALTY]),
    }
    if isinstance(prior, dist.Beta):
        on = constraints.mean(axis=1)
        params["constraint_probability"] = jnp.asarray(np.clip(on, 0.01, 0.99))
    return params


def log_bits_prior(constraints: np.ndarray, prior) -> float:
    """``log P(C)``: independent bits, or Beta-binomial with the shared probability integrated out."""
    n_states, n_on = constraints.shape[-1], float(constraints.sum())
    if isinstance(prior, dist.Beta):
        a, b = float(prior.concentration1), float(prior.concentration0)
        betaln = jax.scipy.special.betaln
        return float(betaln(a + n_on, b + n_states - n_on) - betaln(a, b))
    p = float(prior.probs)
    return n_on * np.log(p) + (n_states - n_on) * np.log1p(-p)


def mass_bound(mdp, demonstrations, tree, prior, thin: int = 20, most: int = 400) -> tuple[float, float]:
    """A bound on the ridge's share of the posterior, from what the chains found (README, "The ridge").

    The mass of the ridge ``{r > -3}`` is at most its prior mass ``P(r > -3)`` times the
    largest likelihood in it, and the whole posterior's mass is at least that of the
    distinct bit vectors the chains visited away from the ridge, each with the penalty
    integrated out: ``sum_C P(C) E_r[L(C, r)]`` (quadrature on 100 cells of equal prior mass
    of Uniform(-30, 0)). The largest likelihood is the largest the chains found at
    ``r > -3``; both use every ``thin``-th draw, at most ``most`` distinct bit vectors.

    Returns
    -------
    log_bound : float
        ``log P(r > -3) + max l - log sum_C P(C) E_r L(C, r)``.
    gap : float
        The likelihood part for the best single vector: ``max_C log E_r L(C, r) - max l`` (nats).
    """
    evaluate = jax.jit(
        jax.vmap(lambda c, r: constraint_log_likelihood(mdp, demonstrations, c, r, 1.0)[0], in_axes=(0, 0))
    )
    constraints = np.asarray(tree["posterior"]["constraints"]).reshape(4, -1, mdp.n_states)
    penalty = np.asarray(tree["posterior"]["penalty"])
    thinned_bits = constraints[:, ::thin].reshape(-1, mdp.n_states)
    thinned_penalty = penalty[:, ::thin].reshape(-1)
    on_ridge = thinned_penalty > RIDGE_THRESHOLD
    if not on_ridge.any() or on_ridge.all():
        return float("nan"), float("nan")
    ridge_ll = np.asarray(evaluate(jnp.asarray(thinned_bits[on_ridge]), jnp.asarray(thinned_penalty[on_ridge])))
    distinct = np.unique(thinned_bits[~on_ridge], axis=0)[:most]
    n_cells = 100
    grid = -30.0 + 30.0 * (np.arange(n_cells) + 0.5) / n_cells
    log_masses, integrated = [], []
    for bits in distinct:
        grid_ll = np.asarray(evaluate(jnp.asarray(np.repeat(bits[None], n_cells, 0)), jnp.asarray(grid)))
        integrated.append(float(jax.scipy.special.logsumexp(grid_ll) - np.log(n_cells)))
        log_masses.append(log_bits_prior(bits, prior) + integrated[-1])
    ridge_prior = np.log((0.0 - RIDGE_THRESHOLD) / 30.0)
    log_evidence = float(jax.scipy.special.logsumexp(np.asarray(log_masses)))
    return float(ridge_prior + np.nanmax(ridge_ll) - log_evidence), float(max(integrated) - np.nanmax(ridge_ll))


def main(argv=None):
    options = parse_arguments(argv)
    enable_compilation_cache()
    rng = np.random.default_rng(options.seed)
    specs = [random_layout_spec(rng) for _ in range(options.layouts)]
    keys = jax.random.split(jax.random.key(options.seed), options.layouts)
    print("Chains: truth, truth, ridge, ridge.\n")
    print(
        "| layout | prior | E[r] per chain | P(r > -3) per chain | bits on per chain | worst R-hat "
        "| likelihood gap (nats) | log bound on the ridge's share |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for index, (spec, key) in enumerate(zip(specs, keys, strict=True)):
        environment, truth, demonstrations = layout_problem(spec, key)
        for name, prior in PRIORS.items():
            problem = make_problem(environment.mdp, demonstrations, constraint_prior=prior)
            mcmc = run_sampler(
                "gibbs",
                problem,
                make_run_settings(num_samples=options.draws, num_warmup=200, num_chains=4, seed=options.seed + index),
                init_params=starts(truth, prior),
                anneal=0.0,
                restart_mass=0.0,
                joint_moves=4,
            )
            tree = mcmc_to_datatree(mcmc, grid_shape=environment.grid_shape)
            penalty = np.asarray(tree["posterior"]["penalty"])
            bits = np.asarray(tree["posterior"]["constraints"]).reshape(4, penalty.shape[1], -1).sum(axis=-1)
            verdict = convergence(tree)
            log_bound, gap = mass_bound(environment.mdp, demonstrations, tree, prior)
            cells = [
                " / ".join(f"{value:.1f}" for value in penalty.mean(axis=1)),
                " / ".join(f"{value:.2f}" for value in (penalty > RIDGE_THRESHOLD).mean(axis=1)),
                " / ".join(f"{value:.0f}" for value in bits.mean(axis=1)),
            ]
            print(
                f"| {index} | {name} | {cells[0]} | {cells[1]} | {cells[2]} | {verdict.max_rhat:.3f} | {gap:.1f} "
                f"| {log_bound:.1f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
