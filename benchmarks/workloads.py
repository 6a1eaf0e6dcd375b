"""Shared pieces of the benchmarks: workloads, timing, CSV and Markdown output.

Every figure a benchmark prints is a median over repeats, and every comparison is a
ratio of two quantities measured in the same process.
"""

from __future__ import annotations

import csv
import statistics
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from bicrl.model import gridworld, paper_gridworld, simulate_boltzmann_demonstrations

RESULTS = Path(__file__).resolve().parent / "results"
REFERENCE_SECONDS_PER_STEP = (0.039, 0.062)
"""The authors' public code on a machine of this kind (../shared/notes/reference-implementation.md)."""

PAPER_DEMONSTRATIONS = 40
PAPER_BETA = 1.0
PAPER_STEPS = 4000


def paper_workload(seed: int = 0):
    """The paper's Figure 1 setting: 8 x 10 grid, 40 Boltzmann trajectories, beta 1."""
    environment = paper_gridworld()
    truth = jnp.asarray(environment.true_constraints, jnp.int32)
    demonstrations = simulate_boltzmann_demonstrations(
        jax.random.key(seed),
        environment.mdp,
        truth,
        environment.true_penalty,
        PAPER_BETA,
        PAPER_DEMONSTRATIONS,
        environment.start_states,
    )
    return environment, demonstrations


def scaled_workload(rows: int, cols: int, seed: int = 0):
    """A rows x cols grid with the paper grid's constraint density and pairs per state.

    Goal in the top-left corner, start in the bottom-right one (as in the paper's grid);
    constraints drawn uniformly among the other cells at the density 6 / 80; trajectories
    cut at ``4 (rows + cols)`` pairs and simulated until there are as many pairs per state
    as in the paper workload (about 17).
    """
    paper_environment, paper_demonstrations = paper_workload(seed)
    density = float(np.mean(paper_environment.true_constraints))
    pairs_per_state = paper_demonstrations.n_pairs / paper_environment.mdp.n_states
    rng = np.random.default_rng(seed)
    cells = [(r, c) for r in range(rows) for c in range(cols) if (r, c) not in {(0, 0), (rows - 1, cols - 1)}]
    n_constraints = max(1, round(density * rows * cols))
    chosen = rng.choice(len(cells), size=n_constraints, replace=False)
    environment = gridworld(
        rows,
        cols,
        goal=[(0, 0)],
        start=[(rows - 1, cols - 1)],
        slip=0.1,
        gamma=0.95,
        true_constraints=[cells[index] for index in chosen],
        true_penalty=-10.0,
    )
    max_length = 4 * (rows + cols)
    wanted_pairs = int(pairs_per_state * rows * cols)
    n_trajectories = max(PAPER_DEMONSTRATIONS, int(np.ceil(wanted_pairs / max_length)))
    demonstrations = simulate_boltzmann_demonstrations(
        jax.random.key(seed),
        environment.mdp,
        jnp.asarray(environment.true_constraints, jnp.int32),
        environment.true_penalty,
        PAPER_BETA,
        n_trajectories,
        environment.start_states,
        max_length=max_length,
    )
    return environment, demonstrations


def median_seconds(function, repeats: int) -> float:
    """Median wall time of ``function()`` (its result blocked on) over ``repeats`` calls."""
    return interleaved_median_seconds({"function": function}, repeats)["function"]


def interleaved_median_seconds(functions: dict, repeats: int) -> dict:
    """Median wall time of each ``functions[name]()`` (blocked on) over ``repeats`` rounds, one call each a round.

    Interleaving puts every function under the same host load (on a shared machine the
    load drifts by tens of percent over minutes), so that ratios of the medians compare
    like with like.
    """
    times = {name: [] for name in functions}
    for _ in range(repeats):
        for name, function in functions.items():
            start = time.perf_counter()
            jax.block_until_ready(function())
            times[name].append(time.perf_counter() - start)
    return {name: statistics.median(values) for name, values in times.items()}


def numpy_value_iteration(dense, rewards, terminal, gamma, tolerance=1e-6):
    """Value iteration in plain numpy on dense (S*A, S) transitions, vectorised (the reference's kind)."""
    values = rewards.copy()
    n_states = rewards.shape[0]
    while True:
        future = (dense @ values).reshape(n_states, -1)
        q_values = rewards[:, None] + np.where(terminal[:, None], 0.0, gamma * future)
        new_values = q_values.max(axis=1)
        if np.max(np.abs(new_values - values)) <= tolerance * (1 + np.max(np.abs(values))):
            return new_values
        values = new_values


def write_table(name: str, rows: list[dict], title: str) -> str:
    """Write ``results/<name>.csv`` and ``results/<name>.md``; return the Markdown table."""
    RESULTS.mkdir(exist_ok=True)
    columns = list(rows[0])
    with open(RESULTS / f"{name}.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)

    def cell(value):
        if isinstance(value, float):
            return f"{value:.4g}"
        return str(value)

    lines = [f"### {title}", "", "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(row[column]) for column in columns) + " |" for row in rows]
    table = "\n".join(lines) + "\n"
    (RESULTS / f"{name}.md").write_text(table)
    return table
