"""Per-task penalties (issue 16, item 5): gibbs against the enumeration, and a sweep's cost against one shared penalty.

The problem is tests/samplers/test_task_penalties_exact.py's (float64): two tasks of a 2 x 3
grid, true penalties -2 and -12. For each seed, gibbs (4 chains x 2000 sweeps) is compared with
the enumeration (the worst |error| / MCSE over the bits, the tasks' penalties and the location);
then the same number of sweeps with one shared penalty, for the cost of the per-task moves.

    PYTHONPATH=. python benchmarks/task_penalties.py [SEED ...]
"""

from __future__ import annotations

import sys
import time
import warnings

import jax

jax.config.update("jax_enable_x64", True)

import arviz as az  # noqa: E402
import numpy as np  # noqa: E402

from bicrl.analysis.convert import mcmc_to_datatree  # noqa: E402
from bicrl.model import make_multitask_problem  # noqa: E402
from bicrl.samplers.registry import run_sampler  # noqa: E402
from bicrl.samplers.run_settings import make_run_settings  # noqa: E402
from tests.samplers.test_task_penalties_exact import PRIORS, enumerate_hierarchical, tasks_with_two_penalties  # noqa: E402

SWEEPS = 2000


def worst_z(tree, exact) -> float:
    posterior = tree["posterior"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mcse = az.mcse(tree, var_names=["constraints", "penalty", "penalty_location"])
    bits = np.abs(posterior["constraints"].values.reshape(4, -1, 6).mean(axis=(0, 1)) - exact.constraint_marginals)
    bits = bits / mcse["constraints"].values.reshape(6)
    penalties = np.abs(posterior["penalty"].values.mean(axis=(0, 1)) - exact.penalty_means) / mcse["penalty"].values
    location = abs(float(posterior["penalty_location"].mean()) - exact.location_mean) / float(mcse["penalty_location"])
    return float(np.nanmax(np.concatenate([bits[np.isfinite(bits)], penalties, [location]])))


def main(seeds) -> None:
    tasks = tasks_with_two_penalties()
    started = time.perf_counter()
    exact = enumerate_hierarchical(tasks)
    print(
        f"enumeration {time.perf_counter() - started:.1f} s: E[penalty] {np.round(exact.penalty_means, 3)}, "
        f"E[location] {exact.location_mean:.3f}, marginals {np.round(exact.constraint_marginals, 4)}"
    )
    mdps, demonstrations = [environment.mdp for environment, _ in tasks], [pairs for _, pairs in tasks]
    hierarchical, _ = make_multitask_problem(mdps, demonstrations, task_penalties="hierarchical", **PRIORS)
    shared_priors = {name: prior for name, prior in PRIORS.items() if name != "penalty_spread_prior"}
    shared, _ = make_multitask_problem(mdps, demonstrations, **shared_priors)
    for seed in seeds:
        settings = make_run_settings(num_samples=SWEEPS, num_chains=4, seed=seed)
        started = time.perf_counter()
        mcmc = run_sampler("gibbs", hierarchical, settings, init="prior")
        wall = time.perf_counter() - started
        tree = mcmc_to_datatree(mcmc, (2, 3), task_names=hierarchical.task_names)
        means = np.round(tree["posterior"]["penalty"].values.mean(axis=(0, 1)), 3)
        z = worst_z(tree, exact)
        print(f"seed {seed}: hierarchical {wall:.1f} s, E[penalty] {means}, worst |error| / MCSE {z:.2f}")
        started = time.perf_counter()
        run_sampler("gibbs", shared, settings, init="prior")
        print(f"seed {seed}: shared {time.perf_counter() - started:.1f} s")


if __name__ == "__main__":
    main([int(seed) for seed in sys.argv[1:]] or [3, 4])
