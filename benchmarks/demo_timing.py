"""The demo workload (paper Figure 1 setting): Grid Walk 4000 steps vs one value-iteration solve.

Run: ``.venv/bin/python benchmarks/demo_timing.py [--repeats 5] [--csv out.csv]``

Prints, as medians over repeats in one process: the 4000 Grid-Walk steps through
``numpyro.infer.MCMC`` (which re-jits on every ``run``, so this includes compilation),
the same 4000 steps of the kernel in a jitted ``lax.scan`` after compilation, one cold
value-iteration solve in the library (jitted), one cold solve in plain numpy (dense,
vectorised), and the ratios.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np
from numpyro.infer import MCMC

from bicrl.model import constrained_rewards, dense_transitions, paper_gridworld, simulate_boltzmann_demonstrations
from bicrl.model.planning import value_iteration
from bicrl.samplers import GridWalk


def numpy_value_iteration(dense, rewards, terminal, gamma, tolerance=1e-6):
    values = rewards.copy()
    while True:
        q_values = rewards[:, None] + np.where(terminal[:, None], 0.0, gamma * dense @ values)
        new_values = q_values.max(axis=1)
        if np.max(np.abs(new_values - values)) <= tolerance * (1 + np.max(np.abs(values))):
            return new_values
        values = new_values


def timed(function, repeats):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(function())
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--csv", default=None)
    options = parser.parse_args()

    environment = paper_gridworld()
    truth = jnp.asarray(environment.true_constraints, jnp.int32)
    demonstrations = simulate_boltzmann_demonstrations(
        jax.random.key(0), environment.mdp, truth, -10.0, 1.0, 40, environment.start_states
    )
    args = (environment.mdp, demonstrations)
    kernel = GridWalk()

    def through_mcmc():
        mcmc = MCMC(GridWalk(), num_warmup=0, num_samples=options.steps, progress_bar=False)
        mcmc.run(jax.random.key(1), *args)
        return mcmc.get_samples()["penalty"]

    state = kernel.init(jax.random.key(1), 0, None, args, {})
    scan = jax.jit(
        lambda state: jax.lax.scan(
            lambda s, _: (kernel.sample(s, args, {}), s.z["penalty"]), state, None, options.steps
        )
    )
    jax.block_until_ready(scan(state))

    rewards = constrained_rewards(environment.mdp.rewards, truth, -10.0)
    solve = jax.jit(lambda rewards: value_iteration(environment.mdp, rewards).values)
    jax.block_until_ready(solve(rewards))
    dense = dense_transitions(environment.mdp)
    numpy_rewards = np.asarray(rewards, np.float64)
    terminal = np.asarray(environment.mdp.terminal)

    rows = {
        "mcmc_run_4000_steps_s (includes re-jit)": timed(through_mcmc, options.repeats),
        "scan_4000_steps_after_compile_s": timed(lambda: scan(state), options.repeats),
        "library_cold_solve_s": timed(lambda: solve(rewards), options.repeats * 20),
        "numpy_cold_solve_s": timed(
            lambda: numpy_value_iteration(dense, numpy_rewards, terminal, 0.95), options.repeats * 20
        ),
    }
    per_step = rows["scan_4000_steps_after_compile_s"] / options.steps
    rows["scan_per_step_us"] = per_step * 1e6
    rows["per_step / library cold solve"] = per_step / rows["library_cold_solve_s"]
    rows["per_step / numpy cold solve"] = per_step / rows["numpy_cold_solve_s"]
    for name, value in rows.items():
        print(f"{name:45s} {value:12.6g}")
    if options.csv:
        with open(options.csv, "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(["quantity", "value"])
            writer.writerows(rows.items())


if __name__ == "__main__":
    main()
