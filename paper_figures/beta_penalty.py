"""A learned rationality: the joint posterior of ``beta`` and ``penalty`` (issue 16), an ArviZ pair plot.

``paper_gridworld()`` (8 x 10, goal (0, 0), start (7, 9), slip 0.1, gamma 0.95, six
constraints with reward -10); a few Boltzmann demonstrations of rationality 1; the
library's default kernel (4 chains of ``gibbs``, 400 warm-up + 2000 sweeps, priors
Uniform(-30, 0) x Beta(1, 9)) with ``beta ~ LogNormal(0, 1)`` latent instead of fixed.

Only the penalty and ``beta`` scale the rewards the demonstrator responds to: a larger
``|penalty|`` seen by a less rational demonstrator explains an avoided cell about as well
as a smaller one seen by a more rational one, so the two trade off along a ridge.

Run from the repository root::

    .venv/bin/python paper_figures/beta_penalty.py [--seed 0] [--trajectories 10] [--steps 2000] [--warmup 400]

Writes ``beta_penalty.png`` (``az.plot_pair`` of ``beta`` and ``penalty``) and
``beta_penalty.json`` (posterior means, sds, their correlation and the convergence verdict).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np
import numpyro  # noqa: F401  # before arviz (see the project's API notes)
import numpyro.distributions as dist

from bicrl.analysis.convergence import convergence
from bicrl.analysis.convert import mcmc_to_datatree
from bicrl.io import atomic_write
from bicrl.model import make_problem, paper_gridworld, simulate_boltzmann_demonstrations
from bicrl.samplers.registry import run_sampler
from bicrl.samplers.run_settings import make_run_settings

BETA = 1.0
BETA_PRIOR = "LogNormal(0, 1)"
DEFAULT_OUT = Path(__file__).resolve().parent / "output"


def parse_arguments(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="seed of the demonstrations and the sampler")
    parser.add_argument("--trajectories", type=int, default=10, help="Boltzmann demonstrations (beta 1)")
    parser.add_argument("--steps", type=int, default=2000, help="kept sweeps per chain")
    parser.add_argument("--warmup", type=int, default=400, help="warm-up sweeps per chain")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder (must exist or be creatable)")
    return parser.parse_args(argv)


def main(argv=None) -> dict:
    # Here, after numpyro: ArviZ imported first breaks az.from_numpyro (the project's API notes).
    import arviz as az

    options = parse_arguments(argv)
    options.out.mkdir(parents=True, exist_ok=True)
    environment = paper_gridworld()
    truth = np.asarray(environment.true_constraints, dtype=np.int32)
    key_demos, key_run = jax.random.split(jax.random.key(options.seed))
    demonstrations = simulate_boltzmann_demonstrations(
        key_demos,
        environment.mdp,
        truth,
        environment.true_penalty,
        BETA,
        options.trajectories,
        environment.start_states,
    )
    problem = make_problem(environment.mdp, demonstrations, beta_prior=dist.LogNormal(0.0, 1.0))
    seed = int(jax.random.randint(key_run, (), 0, 2**31 - 1))
    started = time.perf_counter()
    mcmc = run_sampler(
        "gibbs",
        problem,
        make_run_settings(num_samples=options.steps, num_warmup=options.warmup, num_chains=4, seed=seed),
    )
    elapsed = time.perf_counter() - started
    tree = mcmc_to_datatree(mcmc, grid_shape=environment.grid_shape)

    plot = az.plot_pair(tree, var_names=["beta", "penalty"], marginal=True)
    png = atomic_write(options.out / "beta_penalty.png", lambda temporary: plot.savefig(temporary, dpi=110))

    posterior = tree["posterior"]
    beta = posterior["beta"].values.ravel()
    penalty = posterior["penalty"].values.ravel()
    verdict = convergence(tree)
    record = {
        "setting": (
            f"paper_gridworld, {options.trajectories} Boltzmann trajectories (beta {BETA}), seed {options.seed}; "
            f"gibbs 4 chains x ({options.warmup} + {options.steps}), Uniform(-30, 0) x Beta(1, 9), beta ~ {BETA_PRIOR}"
        ),
        "pairs": int(demonstrations.n_pairs),
        "beta_mean": float(beta.mean()),
        "beta_sd": float(beta.std()),
        "penalty_mean": float(penalty.mean()),
        "penalty_sd": float(penalty.std()),
        "correlation_beta_penalty": float(np.corrcoef(beta, penalty)[0, 1]),
        "correlation_log_beta_log_abs_penalty": float(np.corrcoef(np.log(beta), np.log(-penalty))[0, 1]),
        "beta_mean_per_chain": [float(m) for m in posterior["beta"].values.mean(axis=1)],
        "beta_ess_bulk": float(az.ess(tree, var_names=["beta"])["beta"]),
        "beta_rhat": float(az.rhat(tree, var_names=["beta"])["beta"]),
        "converged": bool(verdict.converged),
        "sampling_seconds": round(elapsed, 1),
    }
    json_path = atomic_write(
        options.out / "beta_penalty.json", lambda temporary: temporary.write_text(json.dumps(record, indent=2) + "\n")
    )
    print(json.dumps(record, indent=2))
    print(f"Wrote {png}, {json_path}")
    return record


if __name__ == "__main__":
    main()
