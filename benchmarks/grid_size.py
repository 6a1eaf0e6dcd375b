"""Benchmark 3: grid size (8 x 10 up to 100 x 100) at the paper's constraint density and pairs per state.

Run: ``.venv/bin/python benchmarks/grid_size.py [--sizes 8x10 32x32 64x64 100x100] [--steps 4000]``

Each size runs in its own subprocess (so that its peak memory is its own): simulate the
demonstrations (:func:`workloads.scaled_workload`), run Grid Walk through
:func:`bicrl.samplers.run.run_grid_walk` (1 chain), then continue the chain for the same
number of steps after compilation. Reports the sampling time after compilation, the time
per step, the compile-and-first-run time, and the process's peak resident memory
(``ru_maxrss``, which includes the JAX runtime itself: see the 8 x 10 row for that floor).

Writes ``benchmarks/results/grid_size.{csv,md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time


def measure(rows: int, cols: int, steps: int) -> dict:
    import jax

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from workloads import PAPER_BETA, scaled_workload

    from bicrl.model import make_problem, paper_constraint_prior
    from bicrl.samplers.run import run_grid_walk
    from bicrl.samplers.run_settings import make_run_settings

    environment, demonstrations = scaled_workload(rows, cols)
    started = time.perf_counter()
    problem = make_problem(environment.mdp, demonstrations, beta=PAPER_BETA, constraint_prior=paper_constraint_prior())
    mcmc = run_grid_walk(problem, make_run_settings(num_samples=steps, seed=1))
    jax.block_until_ready(mcmc.get_samples())
    first = time.perf_counter() - started
    mcmc.post_warmup_state = mcmc.last_state
    started = time.perf_counter()
    mcmc.run(
        mcmc.last_state.rng_key,
        environment.mdp,
        demonstrations,
        extra_fields=("potential_energy", "accept_prob"),
        **problem.model_kwargs(),
    )
    jax.block_until_ready(mcmc.get_samples())
    after = time.perf_counter() - started
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {
        "grid": f"{rows}x{cols}",
        "states": rows * cols,
        "pairs": demonstrations.n_pairs,
        "constraints": int(environment.true_constraints.sum()),
        "steps": steps,
        "first_run_s": first,
        "after_compile_s": after,
        "us_per_step": after / steps * 1e6,
        "peak_rss_mib": peak_kib / 1024,
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="*", default=["8x10", "32x32", "64x64", "100x100"])
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    options = parser.parse_args()
    if options.worker is not None:
        rows, cols = (int(n) for n in options.worker.split("x"))
        print(json.dumps(measure(rows, cols, options.steps)))
        return

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from workloads import write_table

    results = []
    for size in options.sizes:
        output = subprocess.run(
            [sys.executable, __file__, "--steps", str(options.steps), "--worker", size],
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        results.append(json.loads(output.strip().splitlines()[-1]))
        print(results[-1], flush=True)
    print(write_table("grid_size", results, f"Benchmark 3: grid size ({options.steps} Grid-Walk steps, 1 chain)"))


if __name__ == "__main__":
    main()
