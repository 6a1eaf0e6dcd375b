"""Several tasks on one grid: shared constraint bits against separate inference (issue 16, item 5).

In the spirit of the authors' hierarchical experiment (``Hierarchical/main_hier.py`` of
their repository: a 24 x 24 grid whose four quadrants are four tasks, 20 / 50 / 100 / 200
demonstrations each). Here the four tasks are one ``--size`` x ``--size`` grid with the
same true constraints and four goals, one in a corner of each quadrant, each task's start in
the opposite corner: the tasks' paths cross different parts of the grid, and a cell that
several tasks walk near is seen by all of them. The true constraints are ``--constraints``
random cells (seed ``--seed``, never a goal or a start), penalty -10, living reward -1,
goal reward 2, slip 0.1, gamma 0.95, Boltzmann demonstrations with beta 1.

For each demonstration count n (trajectories per task):

- **joint**: one problem of the four tasks (:func:`bicrl.model.make_multitask_problem`),
  the bits shared by state, one penalty;
- **separate**: each task alone (:func:`bicrl.model.make_problem`), its own bits and penalty.

Both with ``gibbs`` (``--chains`` chains, ``--warmup`` + ``--steps`` sweeps), priors
Uniform(-30, ``--penalty-upper``) x Beta(1, 9) (by default 0: the command line's defaults).
The estimate is the posterior mean > 0.5; TPR and FPR over the grid's states (for separate inference, the mean over the
four tasks' estimates, each of the whole grid). Writes ``several_tasks_<size>.json`` (every
run) and ``several_tasks_<size>.csv`` (the table) into ``--out``.

    .venv/bin/python paper_figures/several_tasks.py [--size 24] [--counts 20 50 100 200] [--seed 0]
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import time
from pathlib import Path

import numpyro

numpyro.set_host_device_count(2)  # before JAX starts: the chains run side by side on 2 cores

import jax  # noqa: E402
import numpy as np  # noqa: E402
import numpyro.distributions as dist  # noqa: E402

from bicrl.analysis.convergence import convergence  # noqa: E402
from bicrl.analysis.convert import mcmc_to_datatree  # noqa: E402
from bicrl.analysis.summary import classification_metrics, posterior_mean_constraints, state_vector  # noqa: E402
from bicrl.compilation_cache import enable_compilation_cache  # noqa: E402
from bicrl.io.atomic_writes import atomic_write_all  # noqa: E402
from bicrl.model import (  # noqa: E402
    gridworld,
    make_multitask_problem,
    make_problem,
    simulate_boltzmann_demonstrations,
)
from bicrl.samplers.registry import run_sampler  # noqa: E402
from bicrl.samplers.run_settings import make_run_settings  # noqa: E402

DEFAULT_OUT = Path(__file__).resolve().parent / "output"
TRUE_PENALTY = -10.0
THRESHOLD = 0.5


def parse_arguments(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=24, help="rows and columns of the grid")
    parser.add_argument("--constraints", type=int, default=None, help="true constraint cells (default size^2 / 12)")
    parser.add_argument("--counts", type=int, nargs="+", default=[20, 50, 100, 200], help="trajectories per task")
    parser.add_argument("--seed", type=int, default=0, help="seed of the layout, demonstrations and samplers")
    parser.add_argument("--chains", type=int, default=2)
    parser.add_argument("--warmup", type=int, default=None, help="gibbs's warm-up sweeps (default: its own)")
    parser.add_argument("--steps", type=int, default=None, help="gibbs's kept sweeps (default: its own)")
    parser.add_argument(
        "--penalty-upper",
        type=float,
        default=0.0,
        help="the penalty prior is Uniform(-30, this); -1, the living reward, keeps a constraint from being a bonus",
    )
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    return parser.parse_args(argv)


def task_cells(size: int) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """(goal, start) of the four tasks: a goal in a corner of each quadrant, the start opposite."""
    last = size - 1
    corners = [(0, 0), (0, last), (last, 0), (last, last)]
    return [(corner, (last - corner[0], last - corner[1])) for corner in corners]


def true_cells(size: int, count: int, seed: int) -> list[tuple[int, int]]:
    """``count`` random cells, none a goal or a start."""
    reserved = {cell for pair in task_cells(size) for cell in pair}
    free = [(row, col) for row in range(size) for col in range(size) if (row, col) not in reserved]
    chosen = np.random.default_rng(seed).choice(len(free), size=count, replace=False)
    return [free[index] for index in sorted(chosen)]


def make_tasks(size: int, cells, n_trajectories: int, seed: int):
    """The four tasks' environments and their Boltzmann demonstrations (seeded per task)."""
    tasks = []
    for task, (goal, start) in enumerate(task_cells(size)):
        environment = gridworld(
            size, size, goal=[goal], start=[start], slip=0.1, gamma=0.95, true_constraints=cells, true_penalty=-10.0
        )
        demonstrations = simulate_boltzmann_demonstrations(
            jax.random.key(1000 * seed + task),
            environment.mdp,
            environment.true_constraints.astype(np.int32),
            TRUE_PENALTY,
            1.0,
            n_trajectories,
            environment.start_states,
        )
        tasks.append((environment, demonstrations))
    return tasks


def infer(problem, grid_shape, settings, seed: int):
    """gibbs on ``problem``: posterior mean (S,), penalty mean, the verdict's fields, seconds."""
    started = time.perf_counter()
    mcmc = run_sampler("gibbs", problem, make_run_settings(**settings, seed=seed))
    seconds = time.perf_counter() - started
    tree = mcmc_to_datatree(mcmc, grid_shape)
    mean = state_vector(posterior_mean_constraints(tree))
    verdict = convergence(tree)
    judged = {"converged": bool(verdict.converged), "max_rhat": float(verdict.max_rhat)}
    return mean, float(tree["posterior"]["penalty"].mean()), judged, seconds


def metrics(mean, truth) -> dict:
    found = classification_metrics(mean > THRESHOLD, truth)
    return {"tpr": found["tpr"], "fpr": found["fpr"]}


def run_count(size: int, cells, n_trajectories: int, settings: dict, seed: int, priors: dict) -> dict:
    tasks = make_tasks(size, cells, n_trajectories, seed)
    truth = tasks[0][0].true_constraints
    grid_shape = (size, size)
    problem, _ = make_multitask_problem(
        [environment.mdp for environment, _ in tasks], [demonstrations for _, demonstrations in tasks], **priors
    )
    mean, penalty, judged, seconds = infer(problem, grid_shape, settings, seed)
    joint = {**metrics(mean, truth), "penalty": penalty, **judged, "seconds": seconds}
    separate = []
    for environment, demonstrations in tasks:
        mean, penalty, judged, seconds = infer(
            make_problem(environment.mdp, demonstrations, **priors), grid_shape, settings, seed
        )
        separate.append({**metrics(mean, truth), "penalty": penalty, **judged, "seconds": seconds})
    row = {
        "n_trajectories": n_trajectories,
        "pairs_per_task": [int(demonstrations.n_pairs) for _, demonstrations in tasks],
        "joint": joint,
        "separate": separate,
    }
    print(json.dumps(row), flush=True)
    return row


COLUMNS = (
    "n_per_task",
    "joint_tpr",
    "joint_fpr",
    "separate_tpr",
    "separate_fpr",
    "joint_penalty",
    "separate_penalty",
    "joint_max_rhat",
    "separate_max_rhat",
    "joint_seconds",
    "separate_seconds",
)


def table(rows) -> str:
    """One line per count: the joint run's rates, the separate runs' means (R-hat: the worst task's)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(COLUMNS)
    for row in rows:
        joint, separate = row["joint"], row["separate"]
        writer.writerow(
            [
                row["n_trajectories"],
                f"{joint['tpr']:.3f}",
                f"{joint['fpr']:.4f}",
                f"{np.mean([each['tpr'] for each in separate]):.3f}",
                f"{np.mean([each['fpr'] for each in separate]):.4f}",
                f"{joint['penalty']:.2f}",
                f"{np.mean([each['penalty'] for each in separate]):.2f}",
                f"{joint['max_rhat']:.3f}",
                f"{max(each['max_rhat'] for each in separate):.3f}",
                f"{joint['seconds']:.0f}",
                f"{sum(each['seconds'] for each in separate):.0f}",
            ]
        )
    return buffer.getvalue()


def write_outputs(args, cells, rows) -> str:
    """Write the record and the table of the counts done so far (atomically, both or neither); the table."""
    record = {"arguments": {**vars(args), "out": str(args.out)}, "true_cells": cells, "rows": rows}
    args.out.mkdir(parents=True, exist_ok=True)
    record_text, table_text = json.dumps(record, indent=1), table(rows)
    atomic_write_all(
        [
            (args.out / f"several_tasks_{args.size}.json", lambda temporary: temporary.write_text(record_text)),
            (args.out / f"several_tasks_{args.size}.csv", lambda temporary: temporary.write_text(table_text)),
        ]
    )
    return table_text


def main(argv=None) -> None:
    args = parse_arguments(argv)
    enable_compilation_cache()
    count = args.constraints if args.constraints is not None else args.size**2 // 12
    cells = true_cells(args.size, count, args.seed)
    settings = {"num_chains": args.chains, "num_samples": args.steps, "num_warmup": args.warmup}
    priors = {"penalty_prior": dist.Uniform(-30.0, args.penalty_upper)}
    rows = []
    for n in args.counts:
        rows.append(run_count(args.size, cells, n, settings, args.seed, priors))
        # After every count, so that a long run stopped early keeps the counts it finished.
        table_text = write_outputs(args, cells, rows)
    print(table_text)


if __name__ == "__main__":
    main()
