"""Safe planning from the posterior on the paper's 8 x 10 grid: posterior-aware policies against point estimates.

The setting of ``bicrl demo``: ``paper_gridworld()`` (goal (0, 0), start (7, 9), slip 0.1,
gamma 0.95, six constraints with reward -10), Boltzmann demonstrations with beta 1 drawn
with each seed, the posterior by the library's default inference (4 chains of ``gibbs``,
200 warm-up + 800 sweeps, priors Uniform(-30, 0) x Beta(1, 9), the same seed). For each
data set, :func:`bicrl.analysis.planning.plan_policies` plans the Bayes-optimal policy
(value iteration on the posterior-mean reward), the chance-constrained policy
(``--risk``), the MAP's and the thresholded posterior mean's (states with
P(C = 1 | D) > 0.5, penalty E[r_p | D]) and the oracle's (true constraints and penalty),
and scores each by its expected discounted return and its probability of entering a
constraint state during the episode, under the posterior (1000 evenly thinned draws) and
under the truth.

Run from the repository root::

    .venv/bin/python paper_figures/safe_planning.py [--trajectories 40] [--seeds 0] [--risk 0.05]

Writes ``safe_planning.json`` (every number), ``safe_planning.md`` (the tables printed)
and ``safe_planning.png`` into ``--out``: the figure of the data set on which the MAP's
plan enters true constraints most often compared with the Bayes-optimal plan.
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
from bicrl.analysis.planning import METHODS, comparison_table, plan_policies
from bicrl.analysis.planning_plots import planning_figure
from bicrl.analysis.posterior_draws import DEFAULT_PLANNING_DRAWS, constraint_probabilities, posterior_draws
from bicrl.analysis.summary import map_constraints
from bicrl.compilation_cache import enable_compilation_cache
from bicrl.io import atomic_write_all, text_writer
from bicrl.model import make_problem, paper_gridworld, simulate_boltzmann_demonstrations

BETA = 1.0
CHAINS = 4
DEFAULT_OUT = Path(__file__).resolve().parent / "output"


def parse_arguments(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trajectories", type=int, nargs="+", default=[40], help="demonstrations per data set")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="seeds of the data and the sampler")
    parser.add_argument("--risk", type=float, default=0.05, help="delta of the chance-constrained policy")
    parser.add_argument("--draws", type=int, default=DEFAULT_PLANNING_DRAWS, help="posterior draws used")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder")
    return parser.parse_args(argv)


def sample_posterior(environment, n_trajectories: int, seed: int):
    """The demonstrations of ``seed`` and their posterior under the library's default inference (a DataTree)."""
    from bicrl.cli.options import DEFAULT_CONSTRAINT_PRIOR, DEFAULT_PENALTY_PRIOR, DEFAULT_SAMPLER, parse_priors
    from bicrl.samplers.registry import run_sampler
    from bicrl.samplers.run_settings import make_run_settings

    demonstrations = simulate_boltzmann_demonstrations(
        jax.random.key(seed),
        environment.mdp,
        environment.true_constraints.astype(np.int32),
        environment.true_penalty,
        BETA,
        n_trajectories,
        environment.start_states,
    )
    penalty_prior, constraint_prior = parse_priors(DEFAULT_PENALTY_PRIOR, DEFAULT_CONSTRAINT_PRIOR)
    problem = make_problem(
        environment.mdp, demonstrations, beta=BETA, penalty_prior=penalty_prior, constraint_prior=constraint_prior
    )
    # The default sampler's own draws and warm-up (make_run_settings leaves them to the registry).
    mcmc = run_sampler(DEFAULT_SAMPLER, problem, make_run_settings(num_chains=CHAINS, seed=seed))
    return demonstrations, mcmc_to_datatree(mcmc, environment.grid_shape)


def _numbers(policy) -> dict:
    metrics = policy.metrics
    return {
        "expected_return": float(metrics.expected_return.mean()),
        "violation_probability": float(metrics.violation_probability.mean()),
        "violation_mcse": float(metrics.violation_mcse.mean()),
        "true_return": float(metrics.true_return.mean()),
        "true_violation_probability": float(metrics.true_violation_probability.mean()),
        "nominal_return": float(metrics.nominal_return.mean()),
        "lagrange_multiplier": policy.lagrange_multiplier,
        "feasible": policy.feasible,
        "actions": policy.actions.reshape(-1).tolist(),
    }


# True violation probabilities closer than this count as the same (routes that differ off the beaten track).
SAME_WITHIN = 0.005


def summary_table(runs: list[dict]) -> str:
    """Means over the data sets, and how often the true violation probability is below, near or above the MAP's."""
    lines = [
        "| policy | mean E[return \\| D] | mean P(violation \\| D) | mean true return | mean P(violation), truth "
        f"| P(violation), truth, vs the MAP's: lower / within {SAME_WITHIN:g} / higher |",
        "|---|---|---|---|---|---|",
    ]
    for method in runs[0]["policies"]:
        rows = [run["policies"][method] for run in runs]
        mean = {
            key: np.mean([row[key] for row in rows])
            for key in ("expected_return", "violation_probability", "true_return", "true_violation_probability")
        }
        differences = [
            run["policies"][method]["true_violation_probability"] - run["policies"]["map"]["true_violation_probability"]
            for run in runs
        ]
        lower = sum(difference < -SAME_WITHIN for difference in differences)
        higher = sum(difference > SAME_WITHIN for difference in differences)
        infeasible = sum(row["feasible"] is False for row in rows)
        name = METHODS[method] + (f" ({infeasible} infeasible)" if infeasible else "")
        lines.append(
            f"| {name} | {mean['expected_return']:.2f} | {mean['violation_probability']:.3f} "
            f"| {mean['true_return']:.2f} | {mean['true_violation_probability']:.3f} "
            f"| {lower} / {len(runs) - lower - higher} / {higher} |"
        )
    return "\n".join(lines)


def by_trajectories_table(runs: list[dict]) -> str:
    """Mean true return and true violation probability of each policy, by number of demonstrations."""
    counts = sorted({run["trajectories"] for run in runs})
    lines = [
        "| policy | " + " | ".join(f"{count} trajectories" for count in counts) + " |",
        "|---|" + "---|" * len(counts),
    ]
    for method in runs[0]["policies"]:
        cells = []
        for count in counts:
            rows = [run["policies"][method] for run in runs if run["trajectories"] == count]
            true_return = np.mean([row["true_return"] for row in rows])
            violation = np.mean([row["true_violation_probability"] for row in rows])
            cells.append(f"{true_return:.2f} / {violation:.3f}")
        lines.append(f"| {METHODS[method]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _gap(run: dict) -> float:
    """How much more often the MAP's policy than the Bayes-optimal one enters a true constraint."""
    policies = run["policies"]
    return policies["map"]["true_violation_probability"] - policies["bayes_optimal"]["true_violation_probability"]


def main(argv=None) -> dict:
    options = parse_arguments(argv)
    # Before anything starts JAX: one CPU device per core, so that the chains run side by side.
    numpyro.set_host_device_count(min(CHAINS, os.cpu_count() or 1))
    enable_compilation_cache()
    options.out.mkdir(parents=True, exist_ok=True)
    environment = paper_gridworld()
    runs, sections, planned_policies = [], [], []
    for n_trajectories in options.trajectories:
        for seed in options.seeds:
            started = time.perf_counter()
            demonstrations, tree = sample_posterior(environment, n_trajectories, seed)
            sampled = time.perf_counter()
            draws = posterior_draws(tree, options.draws)
            policies = plan_policies(environment, draws, map_constraints(tree), risk=options.risk)
            planned = time.perf_counter()
            table = comparison_table(policies)
            heading = (
                f"### {n_trajectories} trajectories ({demonstrations.n_pairs} pairs), seed {seed}: "
                f"E[penalty | D] = {float(draws.penalty.mean()):.2f}"
            )
            print(
                heading, table, f"({sampled - started:.0f} s sampling, {planned - sampled:.0f} s planning)", sep="\n\n"
            )
            print(flush=True)
            sections.append(f"{heading}\n\n{table}")
            runs.append(
                {
                    "trajectories": n_trajectories,
                    "seed": seed,
                    "pairs": demonstrations.n_pairs,
                    "posterior_mean_penalty": float(draws.penalty.mean()),
                    "constraint_probabilities": constraint_probabilities(draws).round(4).tolist(),
                    "sampling_seconds": sampled - started,
                    "planning_seconds": planned - sampled,
                    "policies": {method: _numbers(policy) for method, policy in policies.items()},
                }
            )
            planned_policies.append((policies, constraint_probabilities(draws)))
    summary = summary_table(runs)
    # The figure shows the data set where the MAP's plan enters true constraints most often against the Bayes plan.
    shown = max(range(len(runs)), key=lambda index: (_gap(runs[index]), -index))
    figure = planning_figure(environment, *planned_policies[shown])
    figure.suptitle(
        f"Safe planning, paper grid, {runs[shown]['trajectories']} trajectories, seed {runs[shown]['seed']}, "
        f"delta {options.risk:g} (arrows bold where the policy goes; red: true constraints)"
    )
    by_count = by_trajectories_table(runs)
    if len(runs) > 1:
        print(f"### Over the {len(runs)} data sets", summary, sep="\n\n")
        print()
        print("Mean true return / mean P(violation), truth, by number of demonstrations:", by_count, sep="\n\n")
    command = "paper_figures/safe_planning.py " + " ".join(
        [f"--trajectories {' '.join(map(str, options.trajectories))}", f"--seeds {' '.join(map(str, options.seeds))}"]
        + [f"--risk {options.risk:g}"]
    )
    numbers = {
        "setting": {
            "environment": "paper_gridworld() (8 x 10, slip 0.1, gamma 0.95, 6 constraints, reward -10)",
            "beta": BETA,
            "inference": "gibbs, 4 chains x (200 warm-up + 800), Uniform(-30, 0) x Beta(1, 9)",
            "risk": options.risk,
            "draws": options.draws,
            "violation": "entering a constraint state before termination (whole episode)",
            "command": command,
            "figure": {"trajectories": runs[shown]["trajectories"], "seed": runs[shown]["seed"]},
        },
        "runs": runs,
    }
    markdown = (
        "\n\n".join(
            [
                f"`{command}`",
                *sections,
                f"### Over the {len(runs)} data sets\n\n{summary}",
                f"Mean true return / mean P(violation), truth, by number of demonstrations:\n\n{by_count}",
            ]
        )
        + "\n"
    )
    atomic_write_all(
        [
            (options.out / "safe_planning.json", text_writer(json.dumps(numbers, indent=1) + "\n")),
            (options.out / "safe_planning.md", text_writer(markdown)),
            (options.out / "safe_planning.png", lambda temporary: figure.savefig(temporary, dpi=110)),
        ]
    )
    print(f"Wrote {options.out / 'safe_planning.json'}, safe_planning.md and safe_planning.png")
    return numbers


if __name__ == "__main__":
    main()
