"""Benchmark 1: the paper workload (8 x 10 grid, 40 demonstrations, beta 1, 4000 Grid-Walk steps, 1 chain).

Run: ``.venv/bin/python benchmarks/paper_workload.py [--repeats 5] [--demo-repeats 3]``

Measured in one process (medians over repeats; the continuation runs, the hand-written
scan and the warm solves interleaved, one call of each per round, so that their ratios
compare them under the same host load):

- the 4000 steps through ``numpy.infer.MCMC``'s interface as users run them
  (:func:`bicrl.samplers.run.run_grid_walk`, i.e. :class:`~bicrl.samplers.chunked.ChunkedMCMC`
  with :class:`~bicrl.samplers.GridWalk`): the first run (compilation included) and
  continuation runs after compilation, with the progress bar off and on;
- the same steps of the kernel in a hand-written jitted ``lax.scan`` (what the NumPyro
  machinery is compared with), and plain ``numpyro.infer.MCMC.run`` (which compiles again
  on every run);
- one warm-started value-iteration solve in the library, from the states a continuation of
  the chain visits (each from its own V, after a random one-bit flip or a penalty move,
  mixed 20:1 as Grid Walk proposes them: the solves the chain makes), and one cold solve in
  plain numpy (dense, vectorised);
- ``bicrl demo`` end to end (import, compile, sample, write, plot) in a subprocess.

Writes ``benchmarks/results/paper_workload.{csv,md}``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np
from numpyro.infer import MCMC

from bicrl.model import constrained_rewards, dense_transitions, make_problem, paper_constraint_prior
from bicrl.model.planning import value_iteration
from bicrl.samplers import GridWalk
from bicrl.samplers.run import run_grid_walk
from bicrl.samplers.run_settings import make_run_settings

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from workloads import (  # noqa: E402
    PAPER_BETA,
    PAPER_STEPS,
    REFERENCE_SECONDS_PER_STEP,
    interleaved_median_seconds,
    median_seconds,
    numpy_value_iteration,
    paper_workload,
    write_table,
)


def warm_solves(mdp, constraints, penalties, values, flip_ratio: float = 20.0):
    """A compiled function making ``n`` warm-started solves from the chain's own states, and ``n``.

    ``constraints`` (n, S), ``penalties`` (n,) and ``values`` (n, S) are the states a timed
    run visited, with their value functions: solve ``i`` starts from ``values[i]`` and
    solves a random one-bit flip or penalty move (20:1) of state ``i``, which is the solve
    that step ``i + 1`` of the chain makes.
    """
    n = constraints.shape[0]
    key_site, key_kind, key_noise = jax.random.split(jax.random.key(0), 3)
    sites = jax.random.randint(key_site, (n,), 0, mdp.n_states)
    is_flip = jax.random.uniform(key_kind, (n,)) < flip_ratio / (flip_ratio + 1)
    noise = jax.random.normal(key_noise, (n,))

    @jax.jit
    def solves():
        def body(total, inputs):
            current, penalty, warm, site, flip, step = inputs
            proposal = jnp.where(flip, current.at[site].set(1 - current[site]), current)
            rewards = constrained_rewards(mdp.rewards, proposal, jnp.where(flip, penalty, penalty + step))
            return total + value_iteration(mdp, rewards, warm).values[0], None

        return jax.lax.scan(body, 0.0, (constraints, penalties, values, sites, is_flip, noise))[0]

    solves()
    return solves, n


def demo_seconds(repeats: int) -> float:
    times = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as folder:
            start = time.perf_counter()
            subprocess.run(
                [sys.executable, "-m", "bicrl.cli", "demo", "--out", folder],
                check=True,
                stdout=subprocess.DEVNULL,
            )
            times.append(time.perf_counter() - start)
    return float(np.median(times))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--demo-repeats", type=int, default=3, help="0 skips the end-to-end demo")
    options = parser.parse_args()

    environment, demonstrations = paper_workload()
    mdp = environment.mdp
    args = (mdp, demonstrations)
    steps = PAPER_STEPS

    # The paper's prior, stated: the model's default is the library's Beta(1, 9).
    problem = make_problem(mdp, demonstrations, beta=PAPER_BETA, constraint_prior=paper_constraint_prior())
    model_kwargs = problem.model_kwargs()
    started = time.perf_counter()
    mcmc = run_grid_walk(problem, make_run_settings(num_samples=steps, seed=1))
    jax.block_until_ready(mcmc.get_samples())
    first_run = time.perf_counter() - started

    def continue_run(progress_bar: bool):
        mcmc.progress_bar = progress_bar
        mcmc.post_warmup_state = mcmc.last_state
        mcmc.run(mcmc.last_state.rng_key, *args, extra_fields=("potential_energy", "accept_prob"), **model_kwargs)
        return mcmc.get_samples()["penalty"]

    def continue_run_with_bar():
        with open(os.devnull, "w") as devnull:
            stderr, sys.stderr = sys.stderr, devnull
            try:
                return continue_run(True)
            finally:
                sys.stderr = stderr

    continue_run(False)
    continue_run_with_bar()

    kernel = GridWalk()
    state = kernel.init(jax.random.key(1), 0, None, args, model_kwargs)
    scan = jax.jit(
        lambda s: jax.lax.scan(lambda s, _: (kernel.sample(s, args, model_kwargs), s.z["penalty"]), s, None, steps)
    )
    jax.block_until_ready(scan(state))

    # The states of one more continuation, with their value functions: the solves it made.
    mcmc.post_warmup_state = mcmc.last_state
    mcmc.run(mcmc.last_state.rng_key, *args, extra_fields=("value_function",), **model_kwargs)
    visited = mcmc.get_samples()
    solves, n_solves = warm_solves(
        mdp, visited["constraints"], visited["penalty"], mcmc.get_extra_fields()["value_function"]
    )

    # Interleaved (one call of each per round): the ratios below compare runs under the same host load.
    seconds = interleaved_median_seconds(
        {
            "after_compile": lambda: continue_run(False),
            "with_bar": continue_run_with_bar,
            "hand_written": lambda: scan(state),
            "solves": solves,
        },
        options.repeats,
    )
    after_compile, with_bar, hand_written = seconds["after_compile"], seconds["with_bar"], seconds["hand_written"]
    warm_solve = seconds["solves"] / n_solves

    def plain_numpyro():
        plain = MCMC(GridWalk(), num_warmup=0, num_samples=steps, progress_bar=False)
        plain.run(jax.random.key(1), *args, **model_kwargs)
        return plain.get_samples()["penalty"]

    numpyro_run = median_seconds(plain_numpyro, max(1, options.repeats // 2))
    truth = jnp.asarray(environment.true_constraints, jnp.int32)
    rewards = np.asarray(constrained_rewards(mdp.rewards, truth, -10.0), np.float64)
    dense = dense_transitions(mdp).reshape(mdp.n_states * mdp.n_actions, mdp.n_states)
    terminal = np.asarray(mdp.terminal)
    numpy_solve = median_seconds(lambda: numpy_value_iteration(dense, rewards, terminal, 0.95), options.repeats * 20)
    demo = demo_seconds(options.demo_repeats) if options.demo_repeats > 0 else float("nan")

    per_step = after_compile / steps
    rows = [
        {"quantity": "first run_grid_walk, 4000 steps, compilation included (s)", "value": first_run},
        {"quantity": "compilation and set-up (first run - later run) (s)", "value": first_run - after_compile},
        {"quantity": "4000 steps through MCMC (ChunkedMCMC + GridWalk) after compilation (s)", "value": after_compile},
        {"quantity": "  per step (us)", "value": per_step * 1e6},
        {"quantity": "  the same with the progress bar on (s)", "value": with_bar},
        {"quantity": "hand-written jitted lax.scan of the kernel, 4000 steps (s)", "value": hand_written},
        {"quantity": "plain numpyro.infer.MCMC.run, 4000 steps (compiles every run) (s)", "value": numpyro_run},
        {"quantity": "one warm-started solve in the library (us)", "value": warm_solve * 1e6},
        {"quantity": "one cold solve in plain numpy, dense (us)", "value": numpy_solve * 1e6},
        {"quantity": "ratio: per step / one warm solve", "value": per_step / warm_solve},
        {"quantity": "ratio: MCMC after compilation / hand-written scan", "value": after_compile / hand_written},
        {"quantity": "ratio: progress bar on / off", "value": with_bar / after_compile},
        {"quantity": "ratio: reference's best 0.039 s / per step", "value": REFERENCE_SECONDS_PER_STEP[0] / per_step},
        {"quantity": "bicrl demo end to end, subprocess (s)", "value": demo},
    ]
    print(write_table("paper_workload", rows, "Benchmark 1: paper workload (8 x 10, 40 demos, 4000 steps, 1 chain)"))


if __name__ == "__main__":
    main()
