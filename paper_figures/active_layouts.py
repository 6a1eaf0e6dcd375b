"""Active (information, random) queries on random 9 x 11 layouts with the library's default inference.

Issue 15, item 5: the experiment of Figures 3 and 4 on random layouts instead of the
paper's grid. Experiment ``e`` draws its own 9 x 11 gridworld (goal (0, 0), start (8, 10),
slip 0.1, gamma 0.95, eight constraint cells drawn uniformly from the other 97 cells,
true penalty -10: the rule of ``benchmarks/convergence.py``'s ``random_layout_spec``,
written again here because figure scripts do not import benchmarks), its own 10 Boltzmann
demonstrations (beta 1) and its own seed. Each experiment runs active learning (paper
Algorithm 2, :func:`bicrl.active.active_learning_batch`) with M_Q = 10 queries of M_D = 10
state-action pairs from a simulated Boltzmann expert (beta 1), once with each strategy,
from the same initial data and seed (a paired comparison), with the library's defaults:
the ``gibbs`` kernel, 4 chains, 200 warm-up and 800 kept sweeps in round 0, later rounds
started from the previous round's draws with no warm-up, constraint prior Beta(1, 9),
the default penalty prior. Each experiment has its own MDP, so each is its own call
(the batch shares one MDP).

Run from the repository root::

    .venv/bin/python paper_figures/active_layouts.py [--seed 0] [--experiments 10]
        [--strategies information random] [--num-samples N] [--out paper_figures/output]

``--num-samples`` sets the kept sweeps of every round (default: the kernel's, 800);
``--queries`` the number of queries (default 10, fewer only for a quick pilot).

Writes, after every finished experiment (so that an interrupted run keeps what it has),
atomically and all three together: ``active_layouts.png`` (top-8 TPR, top-8 FPR and MAP
FPR after each query, mean over the experiments with standard-error bands),
``active_layouts.csv`` (strategy, query, mean, sd and standard error of each rate, rounds
converged) and ``active_layouts.json`` (settings, layouts, per-experiment rates and
verdicts, queries to reach top-8 TPR >= 0.95 with FPR <= 0.01, the issue's check, timings).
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
from matplotlib.ticker import MaxNLocator

from bicrl.active import active_learning_batch, boltzmann_expert
from bicrl.io import atomic_write_all
from bicrl.model import gridworld, make_problem, simulate_boltzmann_demonstrations
from bicrl.samplers.run_settings import make_run_settings

ROWS, COLS = 9, 11
GOAL = (0, 0)
START = (ROWS - 1, COLS - 1)
N_CONSTRAINTS = 8
SLIP = 0.1
GAMMA = 0.95
TRUE_PENALTY = -10.0
N_TRAJECTORIES = 10
N_QUERIES = 10
PAIRS_PER_QUERY = 10
BETA = 1.0
NUM_CHAINS = 4
STRATEGIES = ("information", "random")
RATES = ("top_m_tpr", "top_m_fpr", "map_fpr")
# The issue's target: top-m TPR >= 0.95 with FPR <= 0.01. With m = 8 of 99 states one
# false positive is FPR 1/91 > 0.01, so the target is the exact set of 8 constraints.
TARGET_TPR = 0.95
TARGET_FPR = 0.01
# "Layouts whose passive top-m TPR is below 0.9": those where round 0 (no query) misses.
HARD_PASSIVE_TPR = 0.9
FIRST_COMPARED_QUERY = 3
DEFAULT_OUT = Path(__file__).resolve().parent / "output"


def parse_arguments(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="seed of the layouts, demonstrations, samplers and experts")
    parser.add_argument("--experiments", type=int, default=10, help="number of layouts (one experiment each)")
    parser.add_argument("--queries", type=int, default=N_QUERIES, help="queries per experiment (M_Q)")
    parser.add_argument(
        "--strategies", nargs="+", default=list(STRATEGIES), choices=("information", "variance", "random")
    )
    parser.add_argument("--num-samples", type=int, default=None, help="kept sweeps per round and chain (default 800)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder (must exist or be creatable)")
    return parser.parse_args(argv)


def random_layout_cells(rng: np.random.Generator) -> list[tuple[int, int]]:
    """Eight constraint cells drawn uniformly without replacement, never the goal or the start.

    The rule of ``benchmarks/convergence.py``'s ``random_layout_spec`` (same draws for the
    same generator state), sorted in row-major order.

    Parameters
    ----------
    rng : numpy.random.Generator

    Returns
    -------
    list of (row, col)
    """
    cells = [(row, col) for row in range(ROWS) for col in range(COLS) if (row, col) not in (GOAL, START)]
    chosen = rng.choice(len(cells), size=N_CONSTRAINTS, replace=False)
    return [cells[index] for index in sorted(chosen)]


def queries_to_target(tpr: np.ndarray, fpr: np.ndarray) -> int | None:
    """The first query count whose top-m rates meet the target, or None if no round does.

    Parameters
    ----------
    tpr, fpr : ndarray, shape (R + 1,)
        Top-m rates after 0, 1, ..., R queries.
    """
    reached = np.flatnonzero((tpr >= TARGET_TPR) & (fpr <= TARGET_FPR))
    return int(reached[0]) if reached.size else None


def summarise(records: list[dict], strategies, n_queries: int) -> dict:
    """Means, sds and standard errors over the experiments, queries to target, verdicts, the issue's check."""
    summary = {}
    for strategy in strategies:
        rates = {name: np.array([record[strategy][name] for record in records]) for name in RATES}
        converged = np.array([record[strategy]["converged"] for record in records])
        reached = [
            queries_to_target(np.array(record[strategy]["top_m_tpr"]), np.array(record[strategy]["top_m_fpr"]))
            for record in records
        ]
        n = len(records)
        summary[strategy] = {
            **{
                name: {
                    "mean": values.mean(axis=0).round(4).tolist(),
                    "sd": (values.std(axis=0, ddof=1) if n > 1 else np.zeros(values.shape[1])).round(4).tolist(),
                    "standard_error": (values.std(axis=0, ddof=1) / np.sqrt(n) if n > 1 else np.zeros(values.shape[1]))
                    .round(4)
                    .tolist(),
                }
                for name, values in rates.items()
            },
            "rounds_converged_per_query": converged.sum(axis=0).astype(int).tolist(),
            "rounds_converged": int(converged.sum()),
            "rounds": int(converged.size),
            "queries_to_target_per_experiment": reached,
            "experiments_reaching_target": sum(value is not None for value in reached),
            "mean_queries_to_target_of_those_reaching": (
                float(np.mean([value for value in reached if value is not None]))
                if any(value is not None for value in reached)
                else "not reached"
            ),
        }
    return summary


def issue_check(records: list[dict], strategies) -> dict:
    """The issue's "done means", measured on the layouts whose passive top-m TPR is below 0.9."""
    if "information" not in strategies or "random" not in strategies:
        return {"checked": False, "why": "needs both information and random"}
    hard = [record for record in records if record["information"]["top_m_tpr"][0] < HARD_PASSIVE_TPR]
    if not hard:
        return {"checked": False, "hard_experiments": 0, "why": "no layout has passive top-m TPR below 0.9"}
    information = {name: np.array([record["information"][name] for record in hard]) for name in RATES}
    random = {name: np.array([record["random"][name] for record in hard]) for name in RATES}
    mean_tpr, mean_fpr = information["top_m_tpr"].mean(axis=0), information["top_m_fpr"].mean(axis=0)
    random_tpr, random_fpr = random["top_m_tpr"].mean(axis=0), random["top_m_fpr"].mean(axis=0)
    compared = slice(FIRST_COMPARED_QUERY, None)
    mean_reaches = queries_to_target(mean_tpr, mean_fpr)
    # An empty comparison (fewer than 3 queries, a pilot) is not a success.
    enough = mean_tpr.size > FIRST_COMPARED_QUERY
    better_tpr = enough and bool(np.all(mean_tpr[compared] > random_tpr[compared]))
    lower_fpr = enough and bool(np.all(mean_fpr[compared] < random_fpr[compared]))
    return {
        "checked": True,
        "hard_experiments": len(hard),
        "hard_experiment_indices": [record["experiment"] for record in hard],
        "information_mean_top_m_tpr": mean_tpr.round(4).tolist(),
        "information_mean_top_m_fpr": mean_fpr.round(4).tolist(),
        "random_mean_top_m_tpr": random_tpr.round(4).tolist(),
        "random_mean_top_m_fpr": random_fpr.round(4).tolist(),
        "information_mean_reaches_target_at_query": mean_reaches,
        "information_top_m_tpr_strictly_above_random_from_query_3": better_tpr,
        "information_top_m_fpr_strictly_below_random_from_query_3": lower_fpr,
        "at_least_10_experiments": len(hard) >= 10,
        "holds": bool(mean_reaches is not None and better_tpr and len(hard) >= 10),
    }


def write_outputs(out: Path, records: list[dict], strategies, n_queries: int, setting: dict) -> list[Path]:
    """The figure, the CSV and the JSON of the experiments finished so far, all-or-nothing."""
    summary = summarise(records, strategies, n_queries)
    queries = np.arange(n_queries + 1)
    n = len(records)

    figure = Figure(figsize=(14, 4.5), layout="constrained")
    axes = figure.subplots(1, 3, sharex=True)
    colors = {"information": "tab:green", "variance": "tab:purple", "random": "tab:gray"}
    titles = {
        "top_m_tpr": f"TPR of the top {N_CONSTRAINTS} by posterior mean",
        "top_m_fpr": f"FPR of the top {N_CONSTRAINTS} by posterior mean",
        "map_fpr": "FPR of the MAP",
    }
    for ax, name in zip(axes, RATES, strict=True):
        for strategy in strategies:
            mean = np.array(summary[strategy][name]["mean"])
            error = np.array(summary[strategy][name]["standard_error"])
            ax.plot(queries, mean, marker="o", color=colors[strategy], label=strategy)
            ax.fill_between(queries, mean - error, mean + error, color=colors[strategy], alpha=0.2)
        if name == "top_m_tpr":
            ax.axhline(TARGET_TPR, color="black", linestyle=":", linewidth=1, label=f"target {TARGET_TPR}")
            ax.set_ylim(-0.02, 1.02)
        elif name == "top_m_fpr":
            ax.axhline(TARGET_FPR, color="black", linestyle=":", linewidth=1, label=f"target {TARGET_FPR}")
            ax.set_ylim(bottom=-0.002)
        else:  # the target is the top-m estimate's; the MAP's FPR is shown for comparison only
            ax.set_ylim(bottom=-0.002)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_title(titles[name])
        ax.set_xlabel(f"query (x {PAIRS_PER_QUERY} state-action pairs)")
        ax.set_ylabel(name.replace("top_m_", "top-8 ").replace("map_", "MAP ").upper().replace("TOP-8", "top-8"))
        ax.legend()
    figure.suptitle(
        f"Random 9 x 11 layouts, 8 constraints: mean (band: standard error) of {n} experiments, "
        f"{N_TRAJECTORIES} initial demonstrations each; gibbs, {NUM_CHAINS} chains"
    )

    buffer = io.StringIO(newline="")
    writer = csv.writer(buffer, lineterminator="\n")
    stats = ("mean", "sd", "standard_error")
    writer.writerow(
        [
            "strategy",
            "query",
            *(f"{name}_{stat}" for name in RATES for stat in stats),
            "rounds_converged",
            "experiments",
        ]
    )
    for strategy in strategies:
        for query in queries:
            cells = [f"{summary[strategy][name][stat][query]:.4f}" for name in RATES for stat in stats]
            writer.writerow([strategy, int(query), *cells, summary[strategy]["rounds_converged_per_query"][query], n])

    numbers = {
        "setting": setting,
        "experiments_finished": n,
        "summary": summary,
        "issue_check": issue_check(records, strategies),
        "per_experiment": records,
    }
    return atomic_write_all(
        [
            (out / "active_layouts.png", lambda temporary: figure.savefig(temporary, dpi=110)),
            (out / "active_layouts.csv", lambda temporary: temporary.write_text(buffer.getvalue())),
            (out / "active_layouts.json", lambda temporary: temporary.write_text(json.dumps(numbers, indent=2) + "\n")),
        ]
    )


def main(argv=None) -> dict:
    options = parse_arguments(argv)
    options.out.mkdir(parents=True, exist_ok=True)
    strategies = tuple(options.strategies)
    # One generator for the layouts and fold_in for the keys: experiment e's layout, data
    # and seed do not depend on --experiments, so a short run is a prefix of a long one.
    layout_rng = np.random.default_rng(options.seed)
    key_demos, key_seeds = jax.random.split(jax.random.key(options.seed))
    setting = {
        "environment": (
            f"random {ROWS} x {COLS} gridworld per experiment, goal {GOAL}, start {START}, slip {SLIP}, "
            f"gamma {GAMMA}, {N_CONSTRAINTS} constraint cells uniform over the other cells, penalty {TRUE_PENALTY}"
        ),
        "experiments": options.experiments,
        "initial_trajectories": N_TRAJECTORIES,
        "queries": options.queries,
        "pairs_per_query": PAIRS_PER_QUERY,
        "beta": BETA,
        "expert": "simulated Boltzmann on the true constraints, beta 1 (boltzmann_expert)",
        "strategies": list(strategies),
        "sampler": (
            f"gibbs (library default), {NUM_CHAINS} chains, round 0: the kernel's warm-up and draws; later "
            "rounds: warm-started from the previous round's draws, no warm-up"
        ),
        "num_samples": options.num_samples if options.num_samples is not None else "kernel default (800)",
        "priors": "library defaults: constraints Beta(1, 9), default penalty prior",
        "target": f"top-{N_CONSTRAINTS} TPR >= {TARGET_TPR} and FPR <= {TARGET_FPR}",
        "seed": options.seed,
    }

    records, paths = [], []
    for experiment in range(options.experiments):
        cells = random_layout_cells(layout_rng)
        environment = gridworld(
            ROWS,
            COLS,
            goal=[GOAL],
            start=[START],
            slip=SLIP,
            gamma=GAMMA,
            true_constraints=cells,
            true_penalty=TRUE_PENALTY,
        )
        truth = np.asarray(environment.true_constraints, dtype=bool)
        demonstrations = simulate_boltzmann_demonstrations(
            jax.random.fold_in(key_demos, experiment),
            environment.mdp,
            truth.astype(np.int32),
            environment.true_penalty,
            BETA,
            N_TRAJECTORIES,
            environment.start_states,
        )
        seed = int(jax.random.randint(jax.random.fold_in(key_seeds, experiment), (), 0, 2**31 - 1))
        problem = make_problem(environment.mdp, demonstrations, beta=BETA)  # default priors
        expert = boltzmann_expert(environment.mdp, truth, environment.true_penalty, BETA)
        settings = make_run_settings(num_samples=options.num_samples, num_chains=NUM_CHAINS, seed=seed)
        record = {"experiment": experiment, "constraint_cells": [list(cell) for cell in cells], "seed": seed}
        for strategy in strategies:
            started = time.perf_counter()
            (result,) = active_learning_batch(
                [problem],
                [expert],
                [settings],
                n_queries=options.queries,
                pairs_per_query=PAIRS_PER_QUERY,
                strategy=strategy,
                true_constraints=[truth],
            )
            metrics = result.metrics
            record[strategy] = {
                **{name: np.asarray(getattr(metrics, name)).round(4).tolist() for name in RATES},
                "queried_state": np.asarray(metrics.queried_state).tolist(),
                "converged": np.asarray(metrics.converged).astype(bool).tolist(),
                "max_rhat": np.asarray(metrics.max_rhat).round(4).tolist(),
                "min_ess_bulk": np.asarray(metrics.min_ess_bulk).round(1).tolist(),
                "penalty_mean": np.asarray(metrics.penalty_mean).round(3).tolist(),
                "seconds": round(time.perf_counter() - started, 1),
            }
            print(
                f"experiment {experiment} {strategy:>11}: top-8 TPR {record[strategy]['top_m_tpr'][0]:.2f} -> "
                f"{record[strategy]['top_m_tpr'][-1]:.2f}, FPR {record[strategy]['top_m_fpr'][-1]:.3f}, "
                f"converged {sum(record[strategy]['converged'])}/{len(record[strategy]['converged'])} "
                f"({record[strategy]['seconds']:.0f} s)",
                flush=True,
            )
        records.append(record)
        paths = write_outputs(options.out, records, strategies, options.queries, setting)
    print(f"Wrote {', '.join(str(path) for path in paths)}")
    return {"summary": summarise(records, strategies, options.queries), "check": issue_check(records, strategies)}


if __name__ == "__main__":
    main()
