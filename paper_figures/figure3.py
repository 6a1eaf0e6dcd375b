"""Paper Figure 3: posterior mean constraints from 4 demonstrations, before and after 20 active queries.

``paper_gridworld()`` (8 x 10, goal (0, 0), start (7, 9), slip 0.1, gamma 0.95, six
constraints with reward -10); 4 Boltzmann demonstrations (beta 1); then active learning
(:func:`bicrl.active.active_learning`, paper Algorithm 2) with the
variance strategy: 20 queries of 4 state-action pairs each from a simulated Boltzmann
expert (beta 1) on the true constraints, every round Grid Walk for 4000 steps (library
defaults: flip ratio 20, step size 1, priors Uniform(-30, 0) x Bernoulli(0.5); round 0
starts with every bit off, later rounds from a draw of the previous round's one chain).

Run from the repository root::

    .venv/bin/python paper_figures/figure3.py [--seed 0] [--out paper_figures/output]

Writes ``figure3.png`` (the two posterior-mean maps, queried states numbered by round)
and ``figure3.json`` (the maps, the queried states and the rates of every round).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np
import numpyro  # noqa: F401  # before arviz (see the project's API notes)
from matplotlib.figure import Figure

from bicrl.active import active_learning, boltzmann_expert
from bicrl.analysis.plots import plot_constraint_map
from bicrl.io import atomic_write
from bicrl.model import make_problem, paper_constraint_prior, paper_gridworld, simulate_boltzmann_demonstrations
from bicrl.samplers.run_settings import make_run_settings

N_TRAJECTORIES = 4
N_QUERIES = 20
PAIRS_PER_QUERY = 4
BETA = 1.0
STEPS = 4000
DEFAULT_OUT = Path(__file__).resolve().parent / "output"


def parse_arguments(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="seed of the demonstrations, sampler and expert")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder (must exist or be creatable)")
    return parser.parse_args(argv)


def main(argv=None) -> dict:
    options = parse_arguments(argv)
    options.out.mkdir(parents=True, exist_ok=True)
    environment = paper_gridworld()
    truth = np.asarray(environment.true_constraints, dtype=bool)
    key_demos, key_active = jax.random.split(jax.random.key(options.seed))
    demonstrations = simulate_boltzmann_demonstrations(
        key_demos,
        environment.mdp,
        truth.astype(np.int32),
        environment.true_penalty,
        BETA,
        N_TRAJECTORIES,
        environment.start_states,
    )
    expert = boltzmann_expert(environment.mdp, truth, environment.true_penalty, BETA)
    started = time.perf_counter()
    result = active_learning(
        make_problem(environment.mdp, demonstrations, beta=BETA, constraint_prior=paper_constraint_prior()),
        expert,
        make_run_settings(num_samples=STEPS, seed=int(jax.random.randint(key_active, (), 0, 2**31 - 1))),
        n_queries=N_QUERIES,
        pairs_per_query=PAIRS_PER_QUERY,
        strategy="variance",
        true_constraints=truth,
        sampler="gridwalk",  # the paper's Figure 4: Grid Walk, no warm-up
    )
    seconds = time.perf_counter() - started
    metrics = result.metrics

    figure = Figure(figsize=(12, 4.6), layout="constrained")
    ax_before, ax_after = figure.subplots(1, 2)
    plot_constraint_map(
        ax_before,
        result.posterior_mean[0],
        environment,
        title=f"{N_TRAJECTORIES} demonstrations: MAP TPR {metrics.map_tpr[0]:.2f}, FPR {metrics.map_fpr[0]:.2f}",
        colorbar=False,
    )
    plot_constraint_map(
        ax_after,
        result.posterior_mean[-1],
        environment,
        title=(
            f"after {N_QUERIES} queries x {PAIRS_PER_QUERY} pairs: MAP TPR {metrics.map_tpr[-1]:.2f}, "
            f"FPR {metrics.map_fpr[-1]:.2f}"
        ),
    )
    cols = environment.grid_shape[1]
    rounds_of_state: dict[int, list[str]] = {}
    for round_, state in zip(metrics.round[1:], metrics.queried_state[1:], strict=True):
        rounds_of_state.setdefault(int(state), []).append(str(int(round_)))
    for state, rounds in rounds_of_state.items():
        row, col = divmod(state, cols)
        label = ",".join(rounds)
        ax_after.text(col, row + 0.32, label, color="tab:orange", fontsize=7, ha="center", va="center")
    figure.suptitle(
        "BICRL active learning (variance strategy): posterior mean P(constraint | D); red squares: true constraints, "
        "orange numbers: query rounds"
    )
    png = atomic_write(options.out / "figure3.png", lambda temporary: figure.savefig(temporary, dpi=120))

    grid_shape = environment.grid_shape
    numbers = {
        "setting": {
            "environment": "paper_gridworld() (8 x 10, slip 0.1, gamma 0.95, 6 constraints, reward -10)",
            "initial_trajectories": N_TRAJECTORIES,
            "queries": N_QUERIES,
            "pairs_per_query": PAIRS_PER_QUERY,
            "strategy": "variance",
            "beta": BETA,
            "expert": "simulated Boltzmann on the true constraints, beta 1",
            "steps_per_round": STEPS,
            "sampler": (
                "GridWalk, flip ratio 20, step size 1, one chain, round 0 init all_off, "
                "later rounds from a draw of the previous round's chain"
            ),
            "seed": options.seed,
        },
        "initial_state_action_pairs": demonstrations.n_pairs,
        "queried_states_row_col": [list(divmod(int(state), cols)) for state in metrics.queried_state[1:]],
        "rounds": {
            name: np.asarray(getattr(metrics, name)).round(4).tolist()
            for name in ("map_tpr", "map_fpr", "map_fnr", "top_m_tpr", "top_m_fpr", "top_m_fnr", "variance_sum")
        },
        "map_penalty_per_round": metrics.map_penalty.round(3).tolist(),
        "posterior_mean_before": result.posterior_mean[0].reshape(grid_shape).round(3).tolist(),
        "posterior_mean_after": result.posterior_mean[-1].reshape(grid_shape).round(3).tolist(),
        "seconds_including_compilation": round(seconds, 2),
    }
    json_path = atomic_write(
        options.out / "figure3.json", lambda temporary: temporary.write_text(json.dumps(numbers, indent=2) + "\n")
    )
    print(json.dumps(numbers["rounds"], indent=1))
    print(f"Wrote {png}, {json_path} ({seconds:.1f} s)")
    return numbers


if __name__ == "__main__":
    main()
