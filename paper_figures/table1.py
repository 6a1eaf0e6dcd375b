"""Paper Table 1: BICRL vs GICI on random constraint layouts (m = 6, 8, 10 constraints).

The MDP of the paper's Section 4.1 (``paper_gridworld()``'s 8 x 10 grid: goal (0, 0),
start (7, 9), slip 0.1, gamma 0.95, living reward -1, goal reward 2) with m constraint
states drawn uniformly at random among the states other than the start and the goal
(penalty -10), 20 layouts for each m. Each layout gets 40 Boltzmann demonstrations (beta
1). BICRL: Grid Walk for 4000 steps with the library defaults (flip ratio 20, step size 1,
every bit off at the start, priors Uniform(-30, 0) x Bernoulli(0.5)), the m states of
largest posterior mean; all 60 layouts run as one batch
(:func:`bicrl.samplers.batch.grid_walk_batch_sampler`, one compilation). GICI
(:func:`bicrl.baselines.gici.gici`): its m most likely constraints (fewer when fewer
states can be forbidden: GICI never forbids a demonstrated state). TPR, FPR and FNR are
averaged over the layouts and set beside the paper's numbers.

Run from the repository root::

    .venv/bin/python paper_figures/table1.py [--seed 0] [--out paper_figures/output]

Writes ``table1.png`` (bars: ours; markers: the paper's), ``table1.csv`` (method, m, mean
and sd of each rate, the paper's rates) and ``table1.json`` (settings, every layout's
constraints and rates, timings).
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

from bicrl.analysis.summary import classification_metrics, top_m_constraints
from bicrl.baselines.gici import gici
from bicrl.io import atomic_write
from bicrl.model import paper_gridworld, simulate_boltzmann_demonstrations
from bicrl.samplers.batch import grid_walk_batch_sampler

CONSTRAINT_COUNTS = (6, 8, 10)
N_LAYOUTS = 20
N_TRAJECTORIES = 40
BETA = 1.0
STEPS = 4000
PENALTY = -10.0
RATES = ("tpr", "fpr", "fnr")
# The paper's Table 1, by m = 6, 8, 10.
PAPER = {
    "BICRL": {"tpr": (0.96, 0.96, 0.92), "fpr": (0.01, 0.01, 0.02), "fnr": (0.03, 0.04, 0.08)},
    "GICI": {"tpr": (0.24, 0.24, 0.26), "fpr": (0.04, 0.07, 0.06), "fnr": (0.75, 0.75, 0.74)},
}
# Our rows: top-m of the library-default run, GICI, the default run's MAP, and top-m of the same
# chains started from a penalty in [-20, -5); the last is set beside the paper's BICRL row.
METHODS = ("BICRL", "GICI", "BICRL_MAP", "BICRL_penalty_start")
PAPER_ROW = {"BICRL_MAP": None, "BICRL_penalty_start": "BICRL"}
DEFAULT_OUT = Path(__file__).resolve().parent / "output"


def parse_arguments(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="seed of the layouts, demonstrations and samplers")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder (must exist or be creatable)")
    return parser.parse_args(argv)


def random_layout(rng_key, n_states: int, excluded, m: int) -> np.ndarray:
    """A boolean mask of ``m`` states drawn uniformly without replacement, never in ``excluded``."""
    allowed = np.setdiff1d(np.arange(n_states), np.asarray(excluded))
    chosen = np.asarray(jax.random.choice(rng_key, allowed, (m,), replace=False))
    mask = np.zeros(n_states, dtype=bool)
    mask[chosen] = True
    return mask


def gici_constraints(environment, demonstrations, m: int):
    """GICI's ``m`` most likely constraints, or as many as it can forbid (then fewer than ``m``)."""
    for n in range(m, 0, -1):
        try:
            return gici(environment, demonstrations, n_constraints=n).constraints, n
        except ValueError:
            continue
    return np.zeros(environment.mdp.n_states, dtype=bool), 0


def layout_problems(seed: int):
    """The 60 problems of the table: ``(environment, [(m, truth, demonstrations)], keys)``.

    ``keys[i, layout, 2]`` is the sampler key of problem ``i * N_LAYOUTS + layout``.
    """
    environment = paper_gridworld()
    mdp = environment.mdp
    goal = np.flatnonzero(np.asarray(mdp.terminal))
    excluded = np.concatenate([goal, environment.start_states])
    problems = []  # (m, truth, demonstrations)
    keys = jax.random.split(jax.random.key(seed), (len(CONSTRAINT_COUNTS), N_LAYOUTS, 3))
    for index, m in enumerate(CONSTRAINT_COUNTS):
        for layout in range(N_LAYOUTS):
            truth = random_layout(keys[index, layout, 0], mdp.n_states, excluded, m)
            demonstrations = simulate_boltzmann_demonstrations(
                keys[index, layout, 1],
                mdp,
                truth.astype(np.int32),
                PENALTY,
                BETA,
                N_TRAJECTORIES,
                environment.start_states,
            )
            problems.append((m, truth, demonstrations))
    return environment, problems, keys


def main(argv=None) -> dict:
    options = parse_arguments(argv)
    options.out.mkdir(parents=True, exist_ok=True)
    environment, problems, keys = layout_problems(options.seed)
    mdp = environment.mdp
    sample = grid_walk_batch_sampler(mdp, num_samples=STEPS, beta=BETA)
    sampler_keys = keys[:, :, 2].reshape(-1)
    data = [demonstrations for _, _, demonstrations in problems]
    started = time.perf_counter()
    batch = sample(sampler_keys, data)
    posterior_mean = np.asarray(batch.samples["constraints"]).mean(axis=1)
    bicrl_seconds = time.perf_counter() - started
    map_masks = np.asarray(batch.map_estimate["constraints"]).astype(bool)
    # The same chains started (bits off) from a penalty in [-20, -5), the range the authors' code
    # starts from: a prior draw above the living reward (-1) can trap a chain (see the README).
    key_start = jax.random.fold_in(jax.random.key(options.seed), 1)
    start = {
        "constraints": np.zeros((len(problems), mdp.n_states), np.int32),
        "penalty": np.asarray(jax.random.uniform(key_start, (len(problems),), minval=-20.0, maxval=-5.0)),
    }
    started = time.perf_counter()
    restarted = sample(sampler_keys, data, init_params=start)
    restarted_mean = np.asarray(restarted.samples["constraints"]).mean(axis=1)
    restarted_seconds = time.perf_counter() - started

    started = time.perf_counter()
    layouts = []
    for index, (m, truth, demonstrations) in enumerate(problems):
        gici_mask, gici_count = gici_constraints(environment, demonstrations, m)
        layouts.append(
            {
                "m": m,
                "true_constraints": np.flatnonzero(truth).tolist(),
                "state_action_pairs": demonstrations.n_pairs,
                "BICRL": classification_metrics(top_m_constraints(posterior_mean[index], m), truth),
                "BICRL_MAP": classification_metrics(map_masks[index], truth),
                "BICRL_penalty_start": classification_metrics(top_m_constraints(restarted_mean[index], m), truth),
                "GICI": classification_metrics(gici_mask, truth),
                "gici_constraints_found": gici_count,
                "posterior_mean_penalty": float(np.asarray(batch.samples["penalty"][index]).mean()),
                "map_penalty": float(batch.map_estimate["penalty"][index]),
                "penalty_start_posterior_mean_penalty": float(np.asarray(restarted.samples["penalty"][index]).mean()),
            }
        )
    gici_seconds = time.perf_counter() - started

    table = []
    for position, m in enumerate(CONSTRAINT_COUNTS):
        of_m = [layout for layout in layouts if layout["m"] == m]
        for method in METHODS:
            row = {"method": method, "m": m, "layouts": len(of_m)}
            for rate in RATES:
                values = np.array([layout[method][rate] for layout in of_m])
                row[f"{rate}_mean"], row[f"{rate}_sd"] = float(values.mean()), float(values.std(ddof=1))
                paper = PAPER.get(PAPER_ROW.get(method, method))
                row[f"paper_{rate}"] = None if paper is None else paper[rate][position]
            table.append(row)

    figure = Figure(figsize=(12, 4), layout="constrained")
    axes = figure.subplots(1, 3)
    width = 0.38
    positions = np.arange(len(CONSTRAINT_COUNTS))
    for ax, rate in zip(axes, RATES, strict=True):
        for offset, method, color in ((-width / 2, "BICRL", "tab:blue"), (width / 2, "GICI", "tab:orange")):
            rows = [row for row in table if row["method"] == method]
            means = [row[f"{rate}_mean"] for row in rows]
            sds = [row[f"{rate}_sd"] for row in rows]
            ax.bar(
                positions + offset,
                means,
                width,
                yerr=sds,
                color=color,
                alpha=0.8,
                ecolor="dimgray",
                capsize=3,
                label=f"{method} (ours)",
            )
            ax.plot(positions + offset, PAPER[method][rate], "_", color="crimson", markersize=22, markeredgewidth=3)
        restarted_rows = [row for row in table if row["method"] == "BICRL_penalty_start"]
        ax.plot(
            positions - width / 2,
            [row[f"{rate}_mean"] for row in restarted_rows],
            "o",
            color="navy",
            markersize=5,
            label="BICRL, penalty start U(-20, -5)",
        )
        ax.plot([], [], "_", color="crimson", markersize=12, markeredgewidth=3, label="paper")
        ax.set_xticks(positions, [f"m = {m}" for m in CONSTRAINT_COUNTS])
        ax.set_ylim(0, 1.05)
        ax.set_title(rate.upper())
    axes[1].legend(loc="upper center", fontsize=9)
    figure.suptitle(
        f"Table 1: BICRL (top-m by posterior mean) vs GICI (m most likely), {N_LAYOUTS} random layouts per m, "
        f"{N_TRAJECTORIES} demonstrations; bars: mean (sd), red: paper"
    )
    png = atomic_write(options.out / "table1.png", lambda temporary: figure.savefig(temporary, dpi=110))

    buffer = io.StringIO(newline="")
    columns = ["method", "m", "layouts", *(f"{r}_{s}" for r in RATES for s in ("mean", "sd")), "paper_tpr"]
    columns += ["paper_fpr", "paper_fnr"]
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for row in table:
        writer.writerow({key: (f"{value:.4f}" if isinstance(value, float) else value) for key, value in row.items()})
    csv_path = atomic_write(options.out / "table1.csv", lambda temporary: temporary.write_text(buffer.getvalue()))

    numbers = {
        "setting": {
            "environment": "paper_gridworld()'s 8 x 10 MDP (slip 0.1, gamma 0.95), m random constraints, reward -10",
            "constraint_counts": list(CONSTRAINT_COUNTS),
            "layouts_per_m": N_LAYOUTS,
            "trajectories": N_TRAJECTORIES,
            "beta": BETA,
            "steps": STEPS,
            "sampler": "GridWalk, flip ratio 20, step size 1, init all_off, one chain per layout",
            "priors": "penalty Uniform(-30, 0), constraints Bernoulli(0.5)",
            "bicrl_estimate": (
                "top-m states by posterior mean (BICRL_MAP: the MAP estimate, for reference; BICRL_penalty_start: "
                "top-m of the same chains started with every bit off and the penalty drawn from U(-20, -5), "
                "instead of from the prior)"
            ),
            "gici": "bicrl.baselines.gici.gici, n_constraints = m, horizon = longest demonstration",
            "seed": options.seed,
        },
        "table": table,
        "layouts_where_gici_found_fewer_than_m": sum(
            layout["gici_constraints_found"] < layout["m"] for layout in layouts
        ),
        "layouts_with_map_penalty_above_living_reward": [
            index for index, layout in enumerate(layouts) if layout["map_penalty"] > -1.0
        ],
        "layouts": layouts,
        "seconds": {
            "bicrl_batch_including_compilation": round(bicrl_seconds, 2),
            "bicrl_penalty_start_batch": round(restarted_seconds, 2),
            "gici": round(gici_seconds, 2),
        },
    }
    json_path = atomic_write(
        options.out / "table1.json", lambda temporary: temporary.write_text(json.dumps(numbers, indent=2) + "\n")
    )
    print(f"{'method':>19} {'m':>3}   TPR (paper)    FPR (paper)    FNR (paper)")
    for row in table:
        cells = []
        for rate in RATES:
            paper = row[f"paper_{rate}"]
            cells.append(f"{row[f'{rate}_mean']:.2f} ({'  - ' if paper is None else f'{paper:.2f}'})")
        print(f"{row['method']:>19} {row['m']:>3}   " + "    ".join(cells))
    print(
        f"BICRL {bicrl_seconds:.1f} s for {len(problems)} layouts in one batch (again from a penalty in "
        f"[-20, -5): {restarted_seconds:.1f} s), GICI {gici_seconds:.1f} s"
    )
    print(f"Wrote {png}, {csv_path}, {json_path}")
    return numbers


if __name__ == "__main__":
    main()
