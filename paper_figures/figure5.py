"""Paper Figure 5: continuous 2-D navigation, the point mass discretised on a 30 x 30 grid.

Setting (paper Section 3.2: :func:`bicrl.model.pointmass`'s grid and actions, with the
paper's constraint disc and penalty passed explicitly, since the builder has no ground truth
of its own): the unit square as 30 x 30 grid points, 8 headings x speeds {0.02, 0.04, 0.08} (24 actions, deterministic),
start (0.5, 0), goal set S_g = points within 0.1 of (0.5, 1) (terminal, reward +2),
living reward -1, true constraint set S_c = the disc of radius 0.15 around (0.5, 0.5)
with reward -10, gamma 0.95. 100 Boltzmann demonstrations with beta 2; Grid Walk for
4000 steps with constraint moves 50x as often as penalty moves (flip ratio 50, step 1);
priors Uniform(-30, 0) x Bernoulli(0.5); one chain started with every bit off.

For comparison the same run is repeated with the chain started the paper's way (every bit
on with probability 1/2, the penalty drawn from its prior: ``GridWalk(init="prior")``),
and, to see where the posterior mass lies, four chains run 10x longer (40,000 steps; two
started each way, run one after the other). The per-step time at 900 states is measured
on the same kernel run as one jitted ``lax.scan`` of 4000 steps, compiled ahead of time,
so compilation and sampling are timed separately.

Run from the repository root::

    .venv/bin/python paper_figures/figure5.py [--seed 0] [--out paper_figures/output]

Writes ``figure5.png`` and ``figure5.json``.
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
from matplotlib.patches import Circle

from bicrl.analysis.convert import environment_state_coords, mcmc_to_datatree
from bicrl.analysis.summary import (
    classification_metrics,
    map_constraints,
    posterior_mean_constraints,
    state_vector,
    top_m_constraints,
)
from bicrl.io import atomic_write
from bicrl.model import (
    bicrl_model,
    make_problem,
    model_keyword_arguments,
    paper_constraint_prior,
    pointmass,
    simulate_boltzmann_demonstrations,
)
from bicrl.samplers import GridWalk
from bicrl.samplers.run import run_grid_walk, run_kernel
from bicrl.samplers.run_settings import make_run_settings

N_TRAJECTORIES = 100
BETA = 2.0
STEPS = 4000
FLIP_RATIO = 50.0
STEP_SIZE = 1.0
MAX_LENGTH = 500  # pairs per trajectory; the longest of seed 0 has 76
TRAJECTORIES_DRAWN = 25
LONG_STEPS = 40_000
LONG_CHAINS_PER_INIT = 2
GOAL_CENTER, GOAL_RADIUS = (0.5, 1.0), 0.1
# The paper's synthetic ground truth; only this script knows it (bicrl.model.pointmass has none by default).
CONSTRAINT_CENTER, CONSTRAINT_RADIUS = (0.5, 0.5), 0.15
TRUE_PENALTY = -10.0
DEFAULT_OUT = Path(__file__).resolve().parent / "output"


def parse_arguments(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="seed of the demonstrations and the sampler")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder (must exist or be creatable)")
    return parser.parse_args(argv)


def trajectory_states(environment, demonstrations) -> list[np.ndarray]:
    """Each trajectory's states, its final successor included, shape (T_i + 1,) each."""
    state = np.asarray(demonstrations.state)
    action = np.asarray(demonstrations.action)
    trajectory = np.asarray(demonstrations.trajectory)
    next_state = np.asarray(environment.mdp.next_state)[..., 0]  # deterministic dynamics
    paths = []
    for index in np.unique(trajectory):
        states = state[trajectory == index]
        last = next_state[states[-1], action[trajectory == index][-1]]
        paths.append(np.append(states, last))
    return paths


def draw_map(ax, values, environment, **imshow):
    """A per-state map over the unit square (row 0 is y = 1), one pixel per grid point."""
    n = environment.n_grid
    half = 0.5 / (n - 1)
    image = ax.imshow(
        np.asarray(values).reshape(n, n), extent=(-half, 1 + half, -half, 1 + half), origin="upper", **imshow
    )
    ax.set_xlim(-half, 1 + half)
    ax.set_ylim(-half, 1 + half)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    return image


def draw_discs(ax):
    ax.add_patch(Circle(CONSTRAINT_CENTER, CONSTRAINT_RADIUS, fill=False, edgecolor="red", linewidth=2))
    ax.add_patch(Circle(GOAL_CENTER, GOAL_RADIUS, fill=False, edgecolor="tab:green", linewidth=2))


def make_figure(environment, paths, posterior_mean, penalty_mean, traces, seed):
    figure = Figure(figsize=(17, 5.2), layout="constrained")
    ax_setting, ax_map, ax_trace = figure.subplots(1, 3, width_ratios=(1, 1.15, 1))
    positions = environment.positions
    rng = np.random.default_rng(seed)
    for index in np.sort(rng.choice(len(paths), size=min(TRAJECTORIES_DRAWN, len(paths)), replace=False)):
        ax_setting.plot(*paths[index].T, color="tab:blue", alpha=0.45, linewidth=1)
    constrained = np.asarray(environment.true_constraints, dtype=bool)
    goal = np.asarray(environment.mdp.terminal, dtype=bool)
    ax_setting.scatter(*positions[constrained].T, s=10, color="red", label=r"$S_c$ (reward -10)")
    ax_setting.scatter(*positions[goal].T, s=10, color="tab:green", label=r"$S_g$ (reward +2, terminal)")
    start = positions[int(environment.start_states[0])]
    ax_setting.scatter(*start, s=120, marker="*", color="black", zorder=3, label="start")
    draw_discs(ax_setting)
    ax_setting.set_xlim(-0.02, 1.02)
    ax_setting.set_ylim(-0.02, 1.02)
    ax_setting.set_aspect("equal")
    ax_setting.set_xlabel("x")
    ax_setting.set_ylabel("y")
    ax_setting.legend(loc="lower left", fontsize=8, framealpha=0.9)
    ax_setting.set_title(f"Setting and {min(TRAJECTORIES_DRAWN, len(paths))} of {len(paths)} demonstrations")

    image = draw_map(ax_map, posterior_mean, environment, cmap="Greys", vmin=0.0, vmax=1.0)
    draw_discs(ax_map)
    figure.colorbar(image, ax=ax_map, fraction=0.046, label="P(constraint | D)")
    ax_map.set_title(f"Posterior mean constraints, E[penalty] = {penalty_mean:.2f} (true -10)")

    styles = {"all_off": ("black", 1.4), "prior": ("tab:orange", 1.4)}
    for label, (init, trace) in traces.items():
        colour, width = styles[init]
        long_run = trace.size > STEPS
        ax_trace.plot(
            np.arange(1, trace.size + 1),
            trace,
            color=colour,
            linewidth=0.7 if long_run else width,
            alpha=0.55 if long_run else 1.0,
            linestyle="-" if not long_run else "--",
            label=label,
        )
    ax_trace.axhline(-10.0, color="red", linewidth=1, linestyle=":", label="true penalty")
    ax_trace.axhline(-1.0, color="grey", linewidth=1, linestyle=":", label="living reward")
    ax_trace.set_xscale("log")
    ax_trace.set_xlabel("Grid-Walk step")
    ax_trace.set_ylabel("penalty")
    ax_trace.set_ylim(-30.5, 0.5)
    ax_trace.legend(fontsize=7, loc="center left")
    ax_trace.set_title("Penalty traces: 4000 steps (solid), 40,000 steps (dashed)")
    figure.suptitle(
        f"Point mass, 30 x 30 grid: {len(paths)} Boltzmann demonstrations (beta {BETA:g}), "
        f"Grid Walk {STEPS} steps (flip ratio {FLIP_RATIO:g})"
    )
    return figure


def penalty_numbers(tree) -> dict:
    penalty = tree["posterior"]["penalty"].values.reshape(-1)
    second_half = tree["posterior"]["penalty"].values[:, STEPS // 2 :].reshape(-1)
    return {
        "posterior_mean": float(penalty.mean()),
        "posterior_sd": float(penalty.std()),
        "quantiles_5_50_95": np.percentile(penalty, [5, 50, 95]).tolist(),
        "posterior_mean_second_half": float(second_half.mean()),
        "map": map_constraints(tree)[1],
    }


def region_numbers(posterior_mean, environment, reached_goal_states) -> dict:
    constrained = np.asarray(environment.true_constraints, dtype=bool)
    goal = np.asarray(environment.mdp.terminal, dtype=bool)
    reached = np.zeros_like(goal)
    reached[reached_goal_states] = True
    other = ~constrained & ~goal
    return {
        "mean_p_in_S_c": float(posterior_mean[constrained].mean()),
        "mean_p_in_S_g": float(posterior_mean[goal].mean()),
        "mean_p_elsewhere": float(posterior_mean[other].mean()),
        "goal_states": int(goal.sum()),
        "goal_states_reached_by_a_demonstration": int(reached.sum()),
        "goal_states_with_p_above_half": int((posterior_mean[goal] > 0.5).sum()),
        "mean_p_goal_states_reached": float(posterior_mean[goal & reached].mean()) if reached.any() else None,
        "mean_p_goal_states_never_reached": float(posterior_mean[goal & ~reached].mean())
        if (goal & ~reached).any()
        else None,
    }


def long_chains(environment, demonstrations, seed, never_reached_goals) -> dict:
    """``LONG_CHAINS_PER_INIT`` chains of ``LONG_STEPS`` steps from each start, summarised on their second half."""
    results = {}
    for offset, init in enumerate(("all_off", "prior")):
        kernel = GridWalk(bicrl_model, flip_ratio=FLIP_RATIO, step_size=STEP_SIZE, init=init)
        started = time.perf_counter()
        mcmc = run_kernel(
            kernel,
            make_problem(environment.mdp, demonstrations, beta=BETA, constraint_prior=paper_constraint_prior()),
            make_run_settings(num_samples=LONG_STEPS, num_chains=LONG_CHAINS_PER_INIT, seed=seed + 1 + offset),
            chain_method="sequential",  # vmapped chains wait for the slowest solve; one after the other is faster
        )
        samples = mcmc.get_samples(group_by_chain=True)
        log_joint = -np.asarray(mcmc.get_extra_fields(group_by_chain=True)["potential_energy"])
        penalty = np.asarray(samples["penalty"])
        constraints = np.asarray(samples["constraints"])
        half = LONG_STEPS // 2
        truth = np.asarray(environment.true_constraints, dtype=bool)
        results[init] = {
            "penalty_mean_per_chain": penalty[:, half:].mean(axis=1).tolist(),
            "penalty_quantiles_5_50_95_per_chain": np.percentile(penalty[:, half:], [5, 50, 95], axis=1).T.tolist(),
            "bits_on_mean_per_chain": constraints[:, half:].sum(axis=-1).mean(axis=1).tolist(),
            "mean_p_in_S_c_per_chain": constraints[:, half:][..., truth].mean(axis=(1, 2)).tolist(),
            "mean_p_goal_states_never_reached_per_chain": constraints[:, half:][..., never_reached_goals]
            .mean(axis=(1, 2))
            .tolist()
            if never_reached_goals.any()
            else None,
            "log_joint_mean_per_chain": log_joint[:, half:].mean(axis=1).tolist(),
            "seconds_including_compilation": time.perf_counter() - started,
            "penalty_traces": list(penalty),
        }
    return results


def time_kernel(environment, demonstrations, seed) -> dict:
    """Compile, then run, ``STEPS`` Grid-Walk steps as one ``lax.scan`` (what MCMC runs, without its wrapper)."""
    kernel = GridWalk(bicrl_model, flip_ratio=FLIP_RATIO, step_size=STEP_SIZE)
    model_args = (environment.mdp, demonstrations)
    model_kwargs = model_keyword_arguments(BETA, constraint_prior=paper_constraint_prior())
    state = kernel.init(jax.random.key(seed), 0, None, model_args, model_kwargs)

    def steps(state):
        def body(state, _):
            state = kernel.sample(state, model_args, model_kwargs)
            return state, state.z["penalty"]

        return jax.lax.scan(body, state, None, STEPS)

    started = time.perf_counter()
    compiled = jax.jit(steps).lower(state).compile()
    compile_seconds = time.perf_counter() - started
    started = time.perf_counter()
    jax.block_until_ready(compiled(state))
    run_seconds = time.perf_counter() - started
    return {
        "scan_compile_seconds": compile_seconds,
        "scan_4000_steps_seconds": run_seconds,
        "per_step_milliseconds": 1e3 * run_seconds / STEPS,
    }


def main(argv=None) -> dict:
    options = parse_arguments(argv)
    options.out.mkdir(parents=True, exist_ok=True)
    environment = pointmass(
        goal_center=GOAL_CENTER,
        goal_radius=GOAL_RADIUS,
        constraint_center=CONSTRAINT_CENTER,
        constraint_radius=CONSTRAINT_RADIUS,
        true_penalty=TRUE_PENALTY,
    )
    truth = np.asarray(environment.true_constraints, dtype=bool)
    started = time.perf_counter()
    demonstrations = simulate_boltzmann_demonstrations(
        jax.random.key(options.seed),
        environment.mdp,
        truth.astype(np.int32),
        environment.true_penalty,
        BETA,
        N_TRAJECTORIES,
        environment.start_states,
        max_length=MAX_LENGTH,
    )
    simulation_seconds = time.perf_counter() - started
    state_paths = trajectory_states(environment, demonstrations)
    paths = [environment.positions[states] for states in state_paths]
    final_states = np.array([states[-1] for states in state_paths])
    terminal = np.asarray(environment.mdp.terminal, dtype=bool)

    runs, traces = {}, {}
    for init in ("all_off", "prior"):
        started = time.perf_counter()
        mcmc = run_grid_walk(
            make_problem(environment.mdp, demonstrations, beta=BETA, constraint_prior=paper_constraint_prior()),
            make_run_settings(num_samples=STEPS, seed=options.seed),
            flip_ratio=FLIP_RATIO,
            step_size=STEP_SIZE,
            init=init,
        )
        mcmc.get_samples()["penalty"].block_until_ready()
        seconds = time.perf_counter() - started
        tree = mcmc_to_datatree(mcmc, environment.grid_shape, state_coords=environment_state_coords(environment))
        posterior_mean = state_vector(posterior_mean_constraints(tree))
        map_mask, _ = map_constraints(tree)
        runs[init] = {
            "tree": tree,
            "posterior_mean": posterior_mean,
            "numbers": {
                "penalty": penalty_numbers(tree),
                "regions": region_numbers(posterior_mean, environment, final_states[terminal[final_states]]),
                "map": classification_metrics(map_mask, truth),
                f"top_{int(truth.sum())}_by_posterior_mean": classification_metrics(
                    top_m_constraints(posterior_mean, int(truth.sum())), truth
                ),
                "bits_on_at_the_end": int(tree["posterior"]["constraints"].values[0, -1].sum()),
                "mcmc_run_seconds_including_compilation": seconds,
            },
        }
        traces[f"{init} start, 4000 steps"] = (init, tree["posterior"]["penalty"].values[0])
    never_reached_goals = terminal.copy()
    never_reached_goals[final_states] = False
    long_runs = long_chains(environment, demonstrations, options.seed, never_reached_goals)
    for init, chains in long_runs.items():
        for index, chain in enumerate(chains["penalty_traces"]):
            traces[f"{init} start, {LONG_STEPS} steps, chain {index}"] = (init, chain)
    timing = time_kernel(environment, demonstrations, options.seed)

    main_run = runs["all_off"]
    figure = make_figure(
        environment,
        paths,
        main_run["posterior_mean"],
        main_run["numbers"]["penalty"]["posterior_mean"],
        traces,
        options.seed,
    )
    png = atomic_write(options.out / "figure5.png", lambda temporary: figure.savefig(temporary, dpi=120))

    lengths = np.bincount(np.asarray(demonstrations.trajectory))
    numbers = {
        "setting": {
            "environment": "pointmass() grid and actions: 30 x 30, 8 headings x speeds (0.02, 0.04, 0.08), gamma 0.95",
            "goal": {"center": GOAL_CENTER, "radius": GOAL_RADIUS, "reward": 2.0},
            "constraint": {"center": CONSTRAINT_CENTER, "radius": CONSTRAINT_RADIUS, "penalty": TRUE_PENALTY},
            "states": environment.mdp.n_states,
            "actions": environment.mdp.n_actions,
            "trajectories": N_TRAJECTORIES,
            "beta": BETA,
            "steps": STEPS,
            "chains": 1,
            "flip_ratio": FLIP_RATIO,
            "step_size": STEP_SIZE,
            "priors": "penalty Uniform(-30, 0), constraints Bernoulli(0.5)",
            "seed": options.seed,
        },
        "demonstrations": {
            "state_action_pairs": demonstrations.n_pairs,
            "length_min_median_max": [int(lengths.min()), float(np.median(lengths)), int(lengths.max())],
            "reached_the_goal": int(terminal[final_states].sum()),
            "pairs_in_S_c": int(truth[np.asarray(demonstrations.state)].sum()),
            "distinct_states_visited": int(np.unique(np.asarray(demonstrations.state)).size),
            "simulation_seconds_including_compilation": simulation_seconds,
        },
        "all_off_init (figure)": main_run["numbers"],
        "paper_init (bits Bernoulli(0.5), penalty from its prior)": runs["prior"]["numbers"],
        f"long_chains ({LONG_STEPS} steps, second half)": {
            init: {key: value for key, value in chains.items() if key != "penalty_traces"}
            for init, chains in long_runs.items()
        },
        "timing_900_states": timing,
        "posterior_mean_map_all_off": np.asarray(main_run["posterior_mean"]).reshape(30, 30).round(3).tolist(),
    }
    atomic_write(
        options.out / "figure5.json", lambda temporary: temporary.write_text(json.dumps(numbers, indent=2) + "\n")
    )
    summary = {key: value for key, value in numbers.items() if not key.startswith("posterior_mean_map")}
    print(json.dumps(summary, indent=2))
    print(f"Wrote {png} and {options.out / 'figure5.json'}")
    return numbers


if __name__ == "__main__":
    main()
