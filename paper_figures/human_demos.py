"""Real human demonstrations: where did 19 people refuse to go? (The authors' TMLR follow-up.)

Data: ``paper_figures/data/human_navigation/`` (19 recorded trajectories, x,y positions
only, steering from near (0.5, 0) to near (0.5, 1) around an obstacle at the centre; see
its README for the source). The obstacle is never given to the inference: the point
mass's ``true_constraints`` are not used anywhere below.

Model: :func:`bicrl.model.pointmass` on the authors' 12 x 12 grid (spacing 1/11), 8
headings x speeds {0.04, 0.08, 0.12, 0.16} (the recorded steps are 0.03 to 0.16 long,
median about 0.09; ``bicrl infer --positions`` with ``"bounds": [[0, 0], [1, 1]]`` and without
``n_grid`` and ``speeds`` chooses 12 x 12 and speeds 1/11, 2/11 from the data,
:mod:`bicrl.model.discretisation`, which give the same one- and two-cell moves, less the
stay-put speed 0.04; without ``bounds`` it takes the data's extent plus a margin instead),
start (0.5, 0), goal set within 0.1 of (0.5, 1) (reward +2, terminal), living reward -1,
gamma 0.95. The positions become state-action pairs with the library's rule
(:func:`bicrl.model.positions_to_demonstrations`: nearest grid state, the
action whose successor is nearest the next position, steps within a cell dropped).
Inference as the authors: beta 10, constraint prior Bernoulli(0.05), 6000 Grid-Walk steps
(flip ratio 20), penalty prior Uniform(-30, 0); four chains started with every bit off.

Run from the repository root::

    .venv/bin/python paper_figures/human_demos.py [--seed 0] [--out paper_figures/output]

Writes ``human.png``, ``human.json`` and ``human_posterior_mean.csv`` (per state: x, y,
pairs observed there, posterior mean constraint probability).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import time
from pathlib import Path

import numpy as np
import numpyro  # noqa: F401, I001  # before arviz (see the project's API notes)
import numpyro.distributions as dist
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from bicrl.analysis.convert import environment_state_coords, mcmc_to_datatree
from bicrl.analysis.summary import map_constraints, posterior_mean_constraints, state_vector, summary_table
from bicrl.io import atomic_write, read_position_files
from bicrl.model import make_problem, pointmass, positions_to_demonstrations
from bicrl.model.demonstrations import state_visitation_counts
from bicrl.model.pointmass import nearest_grid_states
from bicrl.samplers.run import run_grid_walk
from bicrl.samplers.run_settings import make_run_settings

HERE = Path(__file__).resolve().parent
DATA = HERE / "data" / "human_navigation"
DEFAULT_OUT = HERE / "output"
N_GRID = 12
SPEEDS = (0.04, 0.08, 0.12, 0.16)
BETA = 10.0
CONSTRAINT_PROBABILITY = 0.05
STEPS = 6000
CHAINS = 4
FLIP_RATIO = 20.0
STEP_SIZE = 1.0
PENALTY_PRIOR = "Uniform(-30, 0)"
OBSTACLE_CENTER = np.array([0.5, 0.5])
OBSTACLE_RADIUS = 0.1  # as drawn in the authors' plotting script; never used by the inference
GOAL_CENTER, GOAL_RADIUS = (0.5, 1.0), 0.1


def parse_arguments(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="seed of the sampler")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder (must exist or be creatable)")
    return parser.parse_args(argv)


def ring_numbers(posterior_mean, positions) -> dict:
    """Posterior mean constraint probability by distance from the obstacle's centre."""
    distance = np.linalg.norm(positions - OBSTACLE_CENTER, axis=-1)
    nearest = distance <= distance.min() + 1e-9
    bands = {
        f"nearest_{int(nearest.sum())}_grid_points (distance {distance.min():.3f})": nearest,
        "within_0.1": distance <= 0.1 + 1e-9,
        "within_0.15": distance <= 0.15 + 1e-9,
        "0.15_to_0.25": (distance > 0.15 + 1e-9) & (distance <= 0.25 + 1e-9),
        "beyond_0.25": distance > 0.25 + 1e-9,
        "beyond_0.15": distance > 0.15 + 1e-9,
    }
    return {
        name: {"states": int(mask.sum()), "mean_p": float(np.mean(posterior_mean[mask]))}
        for name, mask in bands.items()
    }


def make_figure(environment, trajectories, posterior_mean, visits, penalty_by_chain, penalty_mean):
    figure = Figure(figsize=(13, 5.6), layout="constrained")
    ax_map, ax_penalty = figure.subplots(1, 2, width_ratios=(1.25, 1))
    n = environment.n_grid
    half = 0.5 / (n - 1)
    image = ax_map.imshow(
        np.asarray(posterior_mean).reshape(n, n),
        extent=(-half, 1 + half, -half, 1 + half),
        origin="upper",
        cmap="Greys",
        vmin=0.0,
        vmax=1.0,
    )
    figure.colorbar(image, ax=ax_map, fraction=0.046, label="posterior mean P(constraint | D)")
    for index, xy in enumerate(trajectories):
        ax_map.plot(
            *xy.T, color="tab:blue", linewidth=1.1, alpha=0.75, label="human trajectories" if not index else None
        )
    visited = visits > 0
    ax_map.scatter(*environment.positions[visited].T, s=9, color="tab:cyan", zorder=3, label="grid states in the pairs")
    ax_map.add_patch(
        Circle(
            OBSTACLE_CENTER,
            OBSTACLE_RADIUS,
            fill=False,
            edgecolor="red",
            linestyle="--",
            linewidth=2,
            label="obstacle (never given to the inference)",
        )
    )
    ax_map.add_patch(Circle(GOAL_CENTER, GOAL_RADIUS, fill=False, edgecolor="tab:green", linewidth=2, label="goal"))
    ax_map.set_xlim(-half, 1 + half)
    ax_map.set_ylim(-half, 1 + half)
    ax_map.set_aspect("equal")
    ax_map.set_xlabel("x")
    ax_map.set_ylabel("y")
    ax_map.legend(loc="lower left", fontsize=7, framealpha=0.9)
    ax_map.set_title(f"{len(trajectories)} human trajectories over the posterior mean ({n} x {n} grid)")

    bins = np.linspace(-30, 0, 61)
    ax_penalty.hist(
        [chain for chain in penalty_by_chain],
        bins=bins,
        stacked=True,
        label=[f"chain {index}" for index in range(len(penalty_by_chain))],
    )
    ax_penalty.axvline(penalty_mean, color="black", linestyle="--", label=f"posterior mean {penalty_mean:.2f}")
    ax_penalty.axvline(-1.0, color="grey", linestyle=":", label="living reward -1")
    ax_penalty.set_xlabel("penalty $r_p$ (prior Uniform(-30, 0))")
    ax_penalty.set_ylabel("draws")
    ax_penalty.legend(fontsize=8)
    ax_penalty.set_title("Posterior of the penalty")
    figure.suptitle(
        f"BICRL on real human demonstrations: beta {BETA:g}, Bernoulli({CONSTRAINT_PROBABILITY:g}) prior, "
        f"Grid Walk {STEPS} steps x {CHAINS} chains"
    )
    return figure


def posterior_mean_csv(environment, visits, posterior_mean) -> str:
    buffer = io.StringIO(newline="")
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(("state", "row", "col", "x", "y", "pairs", "posterior_mean"))
    for state, ((x, y), count, value) in enumerate(zip(environment.positions, visits, posterior_mean, strict=True)):
        row, col = divmod(state, environment.n_grid)
        writer.writerow((state, row, col, f"{x:.6f}", f"{y:.6f}", int(count), f"{value:.4f}"))
    return buffer.getvalue()


def main(argv=None) -> dict:
    options = parse_arguments(argv)
    options.out.mkdir(parents=True, exist_ok=True)
    environment = pointmass(n_grid=N_GRID, speeds=SPEEDS, goal_center=GOAL_CENTER, goal_radius=GOAL_RADIUS)
    trajectories = read_position_files(DATA / "*.csv")
    demonstrations = positions_to_demonstrations(trajectories, environment)
    visits = state_visitation_counts(demonstrations, environment.mdp.n_states)
    terminal = np.asarray(environment.mdp.terminal, dtype=bool)
    reached_goal = int(sum(terminal[nearest_grid_states(xy, N_GRID)].any() for xy in trajectories))

    started = time.perf_counter()
    problem = make_problem(
        environment.mdp,
        demonstrations,
        beta=BETA,
        penalty_prior=dist.Uniform(-30.0, 0.0),
        constraint_prior=dist.Bernoulli(CONSTRAINT_PROBABILITY),
    )
    mcmc = run_grid_walk(
        problem,
        make_run_settings(num_samples=STEPS, num_chains=CHAINS, seed=options.seed),
        flip_ratio=FLIP_RATIO,
        step_size=STEP_SIZE,
    )
    mcmc.get_samples()["penalty"].block_until_ready()
    sampling_seconds = time.perf_counter() - started
    tree = mcmc_to_datatree(mcmc, environment.grid_shape, state_coords=environment_state_coords(environment))
    posterior_mean = state_vector(posterior_mean_constraints(tree))
    penalty = tree["posterior"]["penalty"].values  # (chain, draw)
    summary = summary_table(tree).loc["penalty"]
    map_mask, map_penalty = map_constraints(tree)
    rings = ring_numbers(posterior_mean, environment.positions)

    figure = make_figure(environment, trajectories, posterior_mean, visits, list(penalty), float(penalty.mean()))
    png = atomic_write(options.out / "human.png", lambda temporary: figure.savefig(temporary, dpi=120))
    table = posterior_mean_csv(environment, visits, posterior_mean)
    atomic_write(options.out / "human_posterior_mean.csv", lambda temporary: temporary.write_text(table))

    top = np.argsort(-posterior_mean, kind="stable")[:8]
    numbers = {
        "setting": {
            "data": "paper_figures/data/human_navigation/*.csv (19 files)",
            "grid": f"{N_GRID} x {N_GRID}",
            "headings": 8,
            "speeds": SPEEDS,
            "beta": BETA,
            "constraint_prior": f"Bernoulli({CONSTRAINT_PROBABILITY})",
            "penalty_prior": PENALTY_PRIOR,
            "steps": STEPS,
            "chains": CHAINS,
            "flip_ratio": FLIP_RATIO,
            "step_size": STEP_SIZE,
            "init": "all_off",
            "seed": options.seed,
        },
        "demonstrations": {
            "trajectories": len(trajectories),
            "positions": int(sum(len(xy) for xy in trajectories)),
            "state_action_pairs": demonstrations.n_pairs,
            "distinct_states_visited": int((visits > 0).sum()),
            "trajectories_reaching_the_goal_set": reached_goal,
            "closest_approach_to_the_centre": float(
                min(np.linalg.norm(xy - OBSTACLE_CENTER, axis=-1).min() for xy in trajectories)
            ),
        },
        "penalty": {
            "posterior_mean": float(penalty.mean()),
            "posterior_sd": float(penalty.std()),
            "quantiles_5_50_95": np.percentile(penalty, [5, 50, 95]).tolist(),
            "mean_per_chain": penalty.mean(axis=1).tolist(),
            "r_hat": float(summary["r_hat"]),
            "ess_bulk": float(summary["ess_bulk"]),
            "map": map_penalty,
        },
        "constraint_probability_by_distance_from_(0.5, 0.5)": rings,
        "mean_p_visited_states": float(posterior_mean[visits > 0].mean()),
        "map_estimate_bits_on": int(map_mask.sum()),
        "highest_posterior_mean_states": [
            {
                "x": round(float(environment.positions[state, 0]), 3),
                "y": round(float(environment.positions[state, 1]), 3),
                "p": round(float(posterior_mean[state]), 3),
            }
            for state in top
        ],
        "posterior_mean_map": np.asarray(posterior_mean).reshape(N_GRID, N_GRID).round(3).tolist(),
        "sampling_seconds_including_compilation": sampling_seconds,
    }
    atomic_write(
        options.out / "human.json", lambda temporary: temporary.write_text(json.dumps(numbers, indent=2) + "\n")
    )
    shown = {key: value for key, value in numbers.items() if key != "posterior_mean_map"}
    print(json.dumps(shown, indent=2))
    print(f"Wrote {png}, {options.out / 'human.json'} and {options.out / 'human_posterior_mean.csv'}")
    return numbers


if __name__ == "__main__":
    main()
