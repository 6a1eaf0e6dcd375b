"""Paper Figure 4: active (information, variance) vs random queries, classification rates after each query.

``paper_gridworld()`` (8 x 10, goal (0, 0), start (7, 9), slip 0.1, gamma 0.95, six
constraints with reward -10). 10 experiments, each with its own 10 Boltzmann
demonstrations (beta 1); each experiment runs active learning (paper Algorithm 2) with
M_Q = 10 queries of M_D = 10 state-action pairs from a simulated Boltzmann expert (beta
1), once with each strategy: ``information`` (bicrl's default: the state whose answers
carry the most information, :mod:`bicrl.active.information`), ``variance`` (the paper's)
and ``random``, from the same initial data and seed (a paired comparison). Every round
runs Grid Walk for 4000 steps (library defaults: flip ratio 20, step size 1, priors
Uniform(-30, 0) x Bernoulli(0.5); round 0 starts with every bit off, later rounds from
a draw of the previous round's one chain). The 10 experiments of a strategy run in lockstep as one batch
(:func:`bicrl.active.active_learning_batch`, one compilation).

Run from the repository root::

    .venv/bin/python paper_figures/figure4.py [--seed 0] [--out paper_figures/output]

Writes ``figure4.png`` (TPR, FPR, FNR of the MAP and of the top-6 states by posterior mean
after each query, mean over the experiments with standard-error bands), ``figure4.csv``
(strategy, round, the mean and sd of every rate and of the summed posterior variance) and
``figure4.json`` (settings, per-experiment rates, timings).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import time
from pathlib import Path

import jax
import numpy as np
import numpyro  # noqa: F401  # before arviz (see the project's API notes)
from matplotlib.figure import Figure

from bicrl.active import active_learning_batch, boltzmann_expert
from bicrl.io import atomic_write
from bicrl.model import make_problem, paper_constraint_prior, paper_gridworld, simulate_boltzmann_demonstrations
from bicrl.samplers.run_settings import make_run_settings

N_EXPERIMENTS = 10
N_TRAJECTORIES = 10
N_QUERIES = 10
PAIRS_PER_QUERY = 10
BETA = 1.0
STEPS = 4000
STRATEGIES = ("information", "variance", "random")
RATES = ("map_tpr", "map_fpr", "map_fnr", "top_m_tpr", "top_m_fpr", "top_m_fnr")
DEFAULT_OUT = Path(__file__).resolve().parent / "output"


def parse_arguments(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="seed of the demonstrations, samplers and experts")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder (must exist or be creatable)")
    return parser.parse_args(argv)


def main(argv=None) -> dict:
    options = parse_arguments(argv)
    options.out.mkdir(parents=True, exist_ok=True)
    environment = paper_gridworld()
    truth = np.asarray(environment.true_constraints, dtype=bool)
    key_demos, key_seeds = jax.random.split(jax.random.key(options.seed))
    demonstrations = [
        simulate_boltzmann_demonstrations(
            key,
            environment.mdp,
            truth.astype(np.int32),
            environment.true_penalty,
            BETA,
            N_TRAJECTORIES,
            environment.start_states,
        )
        for key in jax.random.split(key_demos, N_EXPERIMENTS)
    ]
    seeds = np.asarray(jax.random.randint(key_seeds, (N_EXPERIMENTS,), 0, 2**31 - 1)).tolist()
    expert = boltzmann_expert(environment.mdp, truth, environment.true_penalty, BETA)
    problems = [
        make_problem(environment.mdp, data, beta=BETA, constraint_prior=paper_constraint_prior())
        for data in demonstrations
    ]
    run_settings = [make_run_settings(num_samples=STEPS, seed=seed) for seed in seeds]

    results, seconds = {}, {}
    for strategy in STRATEGIES:
        started = time.perf_counter()
        results[strategy] = active_learning_batch(
            problems,
            [expert] * N_EXPERIMENTS,
            run_settings,
            n_queries=N_QUERIES,
            pairs_per_query=PAIRS_PER_QUERY,
            strategy=strategy,
            true_constraints=[truth] * N_EXPERIMENTS,
            sampler="gridwalk",  # the paper's Figure 4: Grid Walk, no warm-up, all experiments in one batch
        )
        seconds[strategy] = time.perf_counter() - started
    # rates[strategy][name]: (experiments, rounds)
    rates = {
        strategy: {
            name: np.stack([getattr(result.metrics, name) for result in runs])
            for name in (*RATES, "variance_sum", "map_penalty")
        }
        for strategy, runs in results.items()
    }
    rounds = np.arange(N_QUERIES + 1)

    figure = Figure(figsize=(13, 7), layout="constrained")
    axes = figure.subplots(2, 3, sharex=True)
    colors = {"information": "tab:green", "variance": "tab:purple", "random": "tab:gray"}
    for row, estimate in enumerate(("map", "top_m")):
        for col, rate in enumerate(("tpr", "fpr", "fnr")):
            ax = axes[row, col]
            for strategy in STRATEGIES:
                values = rates[strategy][f"{estimate}_{rate}"]
                mean = values.mean(axis=0)
                error = values.std(axis=0, ddof=1) / np.sqrt(values.shape[0])
                ax.plot(rounds, mean, marker="o", color=colors[strategy], label=strategy)
                ax.fill_between(rounds, mean - error, mean + error, color=colors[strategy], alpha=0.2)
            label = "MAP" if estimate == "map" else "top-6 by posterior mean"
            ax.set_title(f"{rate.upper()} of the {label}")
            ax.set_ylim(-0.02, 1.02 if rate != "fpr" else None)
            if row == 1:
                ax.set_xlabel(f"query (x {PAIRS_PER_QUERY} state-action pairs)")
    axes[0, 0].legend()
    figure.suptitle(
        f"Active vs random queries: mean (band: standard error) of {N_EXPERIMENTS} experiments, "
        f"{N_TRAJECTORIES} initial demonstrations each"
    )
    png = atomic_write(options.out / "figure4.png", lambda temporary: figure.savefig(temporary, dpi=110))

    buffer = io.StringIO(newline="")
    writer = csv.writer(buffer, lineterminator="\n")
    names = (*RATES, "variance_sum")
    writer.writerow(["strategy", "round", *(f"{name}_{stat}" for name in names for stat in ("mean", "sd"))])
    for strategy in STRATEGIES:
        for round_ in rounds:
            cells = []
            for name in names:
                values = rates[strategy][name][:, round_]
                cells += [f"{values.mean():.4f}", f"{values.std(ddof=1):.4f}"]
            writer.writerow([strategy, int(round_), *cells])
    csv_path = atomic_write(options.out / "figure4.csv", lambda temporary: temporary.write_text(buffer.getvalue()))

    numbers = {
        "setting": {
            "environment": "paper_gridworld() (8 x 10, slip 0.1, gamma 0.95, 6 constraints, reward -10)",
            "experiments": N_EXPERIMENTS,
            "initial_trajectories": N_TRAJECTORIES,
            "queries": N_QUERIES,
            "pairs_per_query": PAIRS_PER_QUERY,
            "beta": BETA,
            "expert": "simulated Boltzmann on the true constraints, beta 1",
            "steps_per_round": STEPS,
            "sampler": (
                "GridWalk, flip ratio 20, step size 1, one chain, round 0 init all_off, "
                "later rounds from a draw of the previous round's chain"
            ),
            "priors": "penalty Uniform(-30, 0), constraints Bernoulli(0.5)",
            "seed": options.seed,
            "experiment_seeds": seeds,
        },
        "mean_after_each_query": {
            strategy: {name: rates[strategy][name].mean(axis=0).round(4).tolist() for name in (*RATES, "variance_sum")}
            for strategy in STRATEGIES
        },
        "per_experiment_after_last_query": {
            strategy: {name: rates[strategy][name][:, -1].round(4).tolist() for name in (*RATES, "map_penalty")}
            for strategy in STRATEGIES
        },
        "seconds_including_compilation": {strategy: round(value, 2) for strategy, value in seconds.items()},
    }
    json_path = atomic_write(
        options.out / "figure4.json", lambda temporary: temporary.write_text(json.dumps(numbers, indent=2) + "\n")
    )
    for strategy in STRATEGIES:
        means = numbers["mean_after_each_query"][strategy]
        print(
            f"{strategy:>8}: MAP TPR {means['map_tpr'][0]:.2f} -> {means['map_tpr'][-1]:.2f}, "
            f"FPR {means['map_fpr'][0]:.3f} -> {means['map_fpr'][-1]:.3f}; top-6 TPR {means['top_m_tpr'][0]:.2f} -> "
            f"{means['top_m_tpr'][-1]:.2f} ({seconds[strategy]:.1f} s)"
        )
    print(f"Wrote {png}, {csv_path}, {json_path}")
    return numbers


if __name__ == "__main__":
    main()
