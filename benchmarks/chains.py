"""Benchmark 2: many chains on the paper workload, vectorised and spread over devices.

Run: ``.venv/bin/python benchmarks/chains.py [--repeats 3] [--devices 2 4]``

For 1, 4, 16 and 64 Grid-Walk chains of 4000 steps (after compilation, through
:func:`bicrl.samplers.run.run_kernel`): seconds, and the ratio to one chain measured in
the same process (each process times its own one chain, one run of each setting per
round, so that drifts of the host's load hit all alike), with ``chain_method``
"vectorized" (one batched kernel) and "sequential" (``lax.map``). Then ``"parallel"`` in
subprocesses whose JAX sees N host devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=N``): on CPU every chain is its own
asynchronous call on device ``chain % N`` (see :class:`~bicrl.samplers.chunked.ChunkedMCMC`);
the N "devices" share the machine's cores. On a multi-GPU host the chain axis is sharded
over every GPU instead.

Writes ``benchmarks/results/chains.{csv,md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

CHAIN_COUNTS = (1, 4, 16, 64)


def measure(chain_counts, repeats: int, chain_method: str = "vectorized") -> dict:
    """Seconds of one chain and of each chain count, interleaved, in this process."""
    import jax

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from workloads import PAPER_BETA, PAPER_STEPS, interleaved_median_seconds, paper_workload

    from bicrl.model import make_problem, paper_constraint_prior
    from bicrl.samplers import GridWalk
    from bicrl.samplers.run import run_kernel
    from bicrl.samplers.run_settings import make_run_settings

    environment, demonstrations = paper_workload()
    args = (environment.mdp, demonstrations)
    problem = make_problem(*args, beta=PAPER_BETA, constraint_prior=paper_constraint_prior())
    runs = {}
    for chains in (1, *chain_counts):
        method = "vectorized" if chains == 1 else chain_method
        run_settings = make_run_settings(num_samples=PAPER_STEPS, num_chains=chains, seed=1)
        mcmc = run_kernel(GridWalk(), problem, run_settings, chain_method=method)

        def again(mcmc=mcmc):
            mcmc.post_warmup_state = mcmc.last_state
            mcmc.run(
                mcmc.last_state.rng_key,
                *args,
                extra_fields=("potential_energy", "accept_prob"),
                **problem.model_kwargs(),
            )
            return mcmc.get_samples()["penalty"]

        again()  # untimed: the timed runs then reuse everything compiled
        runs[chains] = again
    seconds = interleaved_median_seconds(runs, repeats)
    return {"devices": len(jax.devices()), "one_chain": seconds.pop(1), "seconds": seconds}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--devices", type=int, nargs="*", default=[2, 4])
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    options = parser.parse_args()
    if options.worker is not None:
        method, counts = options.worker.split(":")
        result = measure([int(c) for c in counts.split(",")], options.repeats, method)
        print(json.dumps(result))
        return

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from workloads import write_table

    rows = []

    def add_rows(result, method):
        one_chain = result["one_chain"]
        for chains, seconds in result["seconds"].items():
            rows.append(
                {
                    "chains": int(chains),
                    "devices": result["devices"],
                    "chain_method": method,
                    "seconds_4000_steps": seconds,
                    "one_chain_seconds": one_chain,
                    "ratio_to_1_chain": seconds / one_chain,
                    "us_per_chain_step": seconds / 4000 / int(chains) * 1e6,
                }
            )

    for method in ("vectorized", "sequential"):
        add_rows(measure(CHAIN_COUNTS[1:], options.repeats, method), method)
    for devices in options.devices:
        environment = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}"}
        worker = [sys.executable, __file__, "--repeats", str(options.repeats), "--worker"]
        output = subprocess.run(
            [*worker, f"parallel:{','.join(map(str, CHAIN_COUNTS[1:]))}"],
            env=environment,
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        add_rows(json.loads(output.strip().splitlines()[-1]), "parallel")
    print(write_table("chains", rows, "Benchmark 2: chains (paper workload, 4000 Grid-Walk steps after compilation)"))


if __name__ == "__main__":
    main()
