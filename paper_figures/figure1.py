"""Paper Figure 1: posterior mean constraints on the 8 x 10 gridworld (the core demo setting).

The paper's Section 4.1 run: ``paper_gridworld()`` (goal (0, 0), start (7, 9), slip 0.1,
gamma 0.95, six true constraints with reward -10), 40 Boltzmann demonstrations with
beta 1, Grid Walk for 4000 steps (flip ratio 20, step size 1), priors Uniform(-30, 0) x
Bernoulli(0.5). Drawn with the library's :func:`bicrl.analysis.plots.figure1`.

Run from the repository root::

    .venv/bin/python paper_figures/figure1.py [--seed 0] [--out paper_figures/output]

Writes ``figure1.png`` and ``figure1.json`` (posterior mean penalty, the classification
rates of the MAP and of the top-6 states, the posterior mean map, timings).

With ``--default`` the same data are inferred as ``bicrl infer`` does with no options
instead (4 chains of ``gibbs``, 200 warm-up + 800 sweeps, constraint prior Beta(1, 9)),
with the convergence verdict, into ``figure1_default.png`` and ``figure1_default.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import jax
import numpy as np
import numpyro  # noqa: F401  # before arviz (see the project's API notes)

from bicrl.analysis.convert import mcmc_to_datatree
from bicrl.analysis.plots import figure1
from bicrl.analysis.summary import (
    classification_metrics,
    map_constraints,
    posterior_mean_constraints,
    posterior_mean_penalty,
    state_vector,
    top_m_constraints,
)
from bicrl.compilation_cache import enable_compilation_cache
from bicrl.io import atomic_write
from bicrl.model import make_problem, paper_constraint_prior, paper_gridworld, simulate_boltzmann_demonstrations
from bicrl.samplers.run import run_grid_walk
from bicrl.samplers.run_settings import make_run_settings

N_TRAJECTORIES = 40
BETA = 1.0
STEPS = 4000
FLIP_RATIO = 20.0
STEP_SIZE = 1.0
DEFAULT_OUT = Path(__file__).resolve().parent / "output"


def parse_arguments(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="seed of the demonstrations and the sampler")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder (must exist or be creatable)")
    parser.add_argument("--default", action="store_true", help="the library's default inference instead")
    return parser.parse_args(argv)


DEFAULT_CHAINS = 4


def sample(options, environment, demonstrations):
    """The paper's Grid-Walk chain, or with ``--default`` the library's default inference."""
    if not options.default:
        return run_grid_walk(
            make_problem(environment.mdp, demonstrations, beta=BETA, constraint_prior=paper_constraint_prior()),
            make_run_settings(num_samples=STEPS, seed=options.seed),
            flip_ratio=FLIP_RATIO,
            step_size=STEP_SIZE,
        )
    import numpyro.distributions as dist

    from bicrl.samplers.registry import run_sampler

    # The gibbs kernel's own draws and warm-up (make_run_settings leaves them to the registry).
    return run_sampler(
        "gibbs",
        make_problem(environment.mdp, demonstrations, beta=BETA, constraint_prior=dist.Beta(1.0, 9.0)),
        make_run_settings(num_chains=DEFAULT_CHAINS, seed=options.seed),
    )


def main(argv=None) -> dict:
    options = parse_arguments(argv)
    if options.default:
        # Before anything starts JAX: one CPU device per core, so that the chains run side by side.
        numpyro.set_host_device_count(min(DEFAULT_CHAINS, os.cpu_count() or 1))
        enable_compilation_cache()
    name = "figure1_default" if options.default else "figure1"
    options.out.mkdir(parents=True, exist_ok=True)
    environment = paper_gridworld()
    truth = np.asarray(environment.true_constraints, dtype=bool)
    demonstrations = simulate_boltzmann_demonstrations(
        jax.random.key(options.seed),
        environment.mdp,
        truth.astype(np.int32),
        environment.true_penalty,
        BETA,
        N_TRAJECTORIES,
        environment.start_states,
    )

    started = time.perf_counter()
    mcmc = sample(options, environment, demonstrations)
    mcmc.get_samples()["penalty"].block_until_ready()
    sampling_seconds = time.perf_counter() - started

    tree = mcmc_to_datatree(mcmc, environment.grid_shape)
    posterior_mean = state_vector(posterior_mean_constraints(tree))
    penalty = tree["posterior"]["penalty"].values.reshape(-1)
    map_constraints_grid, map_penalty = map_constraints(tree)
    map_mask = state_vector(map_constraints_grid)
    top_mask = top_m_constraints(posterior_mean, int(truth.sum()))

    figure = figure1(posterior_mean, environment, demonstrations)
    if options.default:
        from bicrl.samplers.registry import KERNELS

        how = f"gibbs, {DEFAULT_CHAINS} chains x {KERNELS['gibbs'].default_samples} sweeps, Beta(1, 9)"
    else:
        how = f"Grid Walk {STEPS} steps"
    figure.suptitle(
        f"BICRL, {N_TRAJECTORIES} Boltzmann demonstrations (beta {BETA:g}), {how}: "
        f"E[penalty] = {posterior_mean_penalty(tree):.2f} (true {environment.true_penalty:g})"
    )
    png = atomic_write(options.out / f"{name}.png", lambda temporary: figure.savefig(temporary, dpi=120))

    numbers = {
        "setting": {
            "environment": "paper_gridworld() (8 x 10, slip 0.1, gamma 0.95, 6 constraints, reward -10)",
            "trajectories": N_TRAJECTORIES,
            "beta": BETA,
            "steps": STEPS,
            "chains": 1,
            "flip_ratio": FLIP_RATIO,
            "step_size": STEP_SIZE,
            "priors": "penalty Uniform(-30, 0), constraints Bernoulli(0.5)",
            "init": "all_off",
            "seed": options.seed,
        },
        "state_action_pairs": demonstrations.n_pairs,
        "penalty": {
            "true": environment.true_penalty,
            "posterior_mean": float(penalty.mean()),
            "posterior_sd": float(penalty.std()),
            "quantiles_5_50_95": np.percentile(penalty, [5, 50, 95]).tolist(),
            "map": map_penalty,
        },
        "map": classification_metrics(map_mask, truth),
        "top_6_by_posterior_mean": classification_metrics(top_mask, truth),
        "posterior_mean_map": np.asarray(posterior_mean).reshape(environment.grid_shape).round(3).tolist(),
        "sampling_seconds_including_compilation": sampling_seconds,
    }
    if options.default:
        from bicrl.analysis.convergence import convergence

        verdict = convergence(tree)
        numbers["setting"] |= {
            "chains": DEFAULT_CHAINS,
            "sampler": "gibbs (library defaults)",
            "priors": "penalty Uniform(-30, 0), constraints Beta(1, 9)",
            "init": "prior",
        }
        for key in ("steps", "flip_ratio", "step_size"):
            numbers["setting"].pop(key)
        numbers["convergence"] = verdict.as_attributes()
    atomic_write(
        options.out / f"{name}.json", lambda temporary: temporary.write_text(json.dumps(numbers, indent=2) + "\n")
    )
    print(json.dumps({key: numbers[key] for key in ("penalty", "map", "top_6_by_posterior_mean")}, indent=2))
    print(f"Wrote {png} and {options.out / (name + '.json')} ({sampling_seconds:.1f} s sampling)")
    return numbers


if __name__ == "__main__":
    main()
