"""Issue 20: ``bicrl infer --positions`` with ``{"type": "pointmass"}`` alone, measured.

Every run below is the command a new user types, ``bicrl infer --env ENV.json --positions
...`` with every option at its default (the grid and speeds chosen from the data by
:mod:`bicrl.model.discretisation`, the default sampler, prior and beta), unless
``--option`` adds options to all of them.

- ``human``: the 19 recorded trajectories of ``paper_figures/data/human_navigation``.
  Printed: the discretisation, the posterior mean P(constraint | D) on the obstacle's centre
  region (grid points within 0.1 of (0.5, 0.5); the obstacle is never given to the
  inference) against the mean on the walked cells (the states of the pairs), their
  difference (issue 20 asks >= 0.3), and the convergence verdict.
- ``synthetic``: a known obstacle (the disc of radius ``--radius``, default 0.15, around
  (0.5, 0.5), penalty -10),
  Boltzmann trajectories (beta ``--expert-beta``) simulated on a fine 41 x 41 point mass
  (speeds 0.025 and 0.05, so the paths are nearly continuous), recorded as the grid points'
  positions plus Gaussian noise (sd 0.005), every ``r``-th position for each rate ``r`` of
  ``--rates``. Printed per rate: the discretisation, top-k TPR with k the number of the
  chosen grid's states inside the disc (issue 20 asks >= 0.8), the same among the states
  inside that no pair enters (a coarse cell can straddle the disc's edge), and the verdict.

    .venv/bin/python benchmarks/positions_discretisation.py human
    .venv/bin/python benchmarks/positions_discretisation.py synthetic [--rates 4 8] [--seed 0]

Each run writes its posterior to ``--out`` (a temporary folder by default).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import tempfile
import time
from pathlib import Path

import jax
import numpy as np
import numpyro  # noqa: F401  # before arviz

from bicrl import cli
from bicrl.analysis.summary import posterior_mean_constraints
from bicrl.io import read_posterior
from bicrl.model.pointmass import pointmass

HUMAN_GLOB = str(Path(__file__).resolve().parents[1] / "paper_figures" / "data" / "human_navigation" / "*.csv")
OBSTACLE_CENTER = np.array([0.5, 0.5])
CENTRE_REGION_RADIUS = 0.1  # the human obstacle as the authors drew it
SYNTHETIC_RADIUS, SYNTHETIC_PENALTY = 0.15, -10.0  # the paper's Figure 5 disc
FINE_GRID, FINE_SPEEDS = 41, (0.025, 0.05)
POSITION_NOISE = 0.005
_WITHIN = 1e-9


def parse_arguments(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("part", choices=("human", "synthetic"))
    parser.add_argument("--seed", type=int, default=0, help="seed of the simulation and of bicrl infer")
    parser.add_argument(
        "--rates",
        type=int,
        nargs="+",
        default=[4, 8],
        help="keep every r-th simulated position (2 gives a 20 x 20 grid: slow)",
    )
    parser.add_argument("--trajectories", type=int, default=20, help="synthetic trajectories")
    parser.add_argument("--expert-beta", type=float, default=2.0, help="rationality of the simulated expert")
    parser.add_argument("--radius", type=float, default=SYNTHETIC_RADIUS, help="radius of the synthetic obstacle")
    parser.add_argument("--option", action="append", default=[], help="an extra bicrl infer argument (repeatable)")
    parser.add_argument("--out", type=Path, default=None, help="folder for the posteriors (default: temporary)")
    return parser.parse_args(argv)


def infer(env_spec: dict, positions: str, out: Path, seed: int, options: list[str]) -> tuple[object, str, float]:
    """Run ``bicrl infer`` with the defaults; ``(tree, its stdout, seconds)``."""
    env = out.with_suffix(".json")
    env.write_text(json.dumps(env_spec))
    argv = ["infer", "--env", str(env), "--positions", positions, "--out", str(out), "--seed", str(seed), *options]
    text = io.StringIO()
    started = time.perf_counter()
    with contextlib.redirect_stdout(text):
        status = cli.main(argv)
    seconds = time.perf_counter() - started
    if status != 0:
        raise SystemExit(f"bicrl infer exited {status}: {text.getvalue()}")
    return read_posterior(out), text.getvalue(), seconds


def state_positions(tree) -> np.ndarray:
    constraints = tree["posterior"]["constraints"]
    return np.stack([constraints.coords["x"].values.reshape(-1), constraints.coords["y"].values.reshape(-1)], -1)


def verdict(tree) -> str:
    attrs = tree.attrs
    bulk, tail = float(attrs["convergence_min_ess_bulk"]), float(attrs["convergence_min_ess_tail"])
    return (
        f"{attrs['convergence']} (max R-hat {float(attrs['convergence_max_rhat']):.3f}, "
        f"min ESS bulk {bulk:.0f}, tail {tail:.0f})"
    )


def human(options, folder: Path) -> dict:
    tree, text, seconds = infer({"type": "pointmass"}, HUMAN_GLOB, folder / "human.nc", options.seed, options.option)
    mean = np.asarray(posterior_mean_constraints(tree)).reshape(-1)
    xy = state_positions(tree)
    centre = np.linalg.norm(xy - OBSTACLE_CENTER, axis=-1) <= CENTRE_REGION_RADIUS + _WITHIN
    walked = np.asarray(tree["observed_data"]["visits"].values).reshape(-1) > 0
    never = ~walked & ~centre
    return {
        "discretisation": tree.attrs["discretisation"],
        "seconds": round(seconds, 1),
        "centre_states": int(centre.sum()),
        "mean_p_centre": round(float(mean[centre].mean()), 3),
        "walked_states": int(walked.sum()),
        "mean_p_walked": round(float(mean[walked].mean()), 3),
        "difference": round(float(mean[centre].mean() - mean[walked].mean()), 3),
        "mean_p_other_states": round(float(mean[never].mean()), 3),
        "penalty_mean": round(float(tree["posterior"]["penalty"].values.mean()), 2),
        "verdict": verdict(tree),
    }


def simulated_positions(options) -> list[np.ndarray]:
    """Boltzmann trajectories around the known disc on the fine grid, as noisy positions, shape (T_i, 2) each."""
    from bicrl.model.demonstrations import simulate_boltzmann_demonstrations

    fine = pointmass(
        n_grid=FINE_GRID,
        speeds=FINE_SPEEDS,
        constraint_center=tuple(OBSTACLE_CENTER),
        constraint_radius=options.radius,
        true_penalty=SYNTHETIC_PENALTY,
    )
    key_demos, key_noise = jax.random.split(jax.random.key(options.seed))
    demos = simulate_boltzmann_demonstrations(
        key_demos,
        fine.mdp,
        fine.true_constraints.astype(np.int32),
        fine.true_penalty,
        options.expert_beta,
        options.trajectories,
        fine.start_states,
    )
    next_state = np.asarray(fine.mdp.next_state)[..., 0]
    state, action, trajectory = (np.asarray(getattr(demos, name)) for name in ("state", "action", "trajectory"))
    rng = np.random.default_rng(np.asarray(jax.random.key_data(key_noise)).ravel())
    paths = []
    for index in range(options.trajectories):
        mine = trajectory == index
        states = np.append(state[mine], next_state[state[mine][-1], action[mine][-1]])  # the goal state it reached
        xy = fine.positions[states] + rng.normal(0.0, POSITION_NOISE, (states.size, 2))
        paths.append(np.clip(xy, 0.0, 1.0))
    return paths


def synthetic(options, folder: Path) -> dict:
    paths = simulated_positions(options)
    results = {"fine_positions": int(sum(len(xy) for xy in paths)), "rates": {}}
    for rate in options.rates:
        data = folder / f"rate{rate}"
        data.mkdir(exist_ok=True)
        for index, xy in enumerate(paths):
            kept = np.concatenate([xy[::rate], xy[-1:]])  # every rate-th position, and the last one
            np.savetxt(data / f"t{index:02d}.csv", kept, delimiter=",", header="x,y", comments="", fmt="%.6f")
        tree, text, seconds = infer(
            {"type": "pointmass"}, str(data / "*.csv"), folder / f"rate{rate}.nc", options.seed, options.option
        )
        mean = np.asarray(posterior_mean_constraints(tree)).reshape(-1)
        inside = np.linalg.norm(state_positions(tree) - OBSTACLE_CENTER, axis=-1) <= options.radius + _WITHIN
        k = int(inside.sum())
        top = np.argsort(-mean, kind="stable")[:k]
        # A coarse cell whose grid point lies inside the disc can hold positions outside it: the data then
        # walk through it. The states inside that no pair enters are what the data can show to be avoided.
        walked = np.asarray(tree["observed_data"]["visits"].values).reshape(-1) > 0
        unwalked_inside = inside & ~walked
        top_unwalked = np.argsort(-mean, kind="stable")[: int(unwalked_inside.sum())]
        results["rates"][rate] = {
            "discretisation": tree.attrs["discretisation"],
            "seconds": round(seconds, 1),
            "k_states_inside": k,
            "top_k_tpr": round(float(inside[top].mean()), 3),
            "inside_states_walked": int((inside & walked).sum()),
            "top_k_tpr_of_the_unwalked_inside": round(float(unwalked_inside[top_unwalked].mean()), 3)
            if unwalked_inside.any()
            else None,
            "mean_p_inside": round(float(mean[inside].mean()), 3),
            "mean_p_outside": round(float(mean[~inside].mean()), 3),
            "verdict": verdict(tree),
        }
    return results


def main(argv=None) -> dict:
    options = parse_arguments(argv)
    with tempfile.TemporaryDirectory() as temporary:
        folder = options.out or Path(temporary)
        folder.mkdir(parents=True, exist_ok=True)
        results = human(options, folder) if options.part == "human" else synthetic(options, folder)
    results = {"part": options.part, "options": options.option, "seed": options.seed, **results}
    print(json.dumps(results, indent=2))
    return results


if __name__ == "__main__":
    main()
