"""CliffWalking: bicrl finds Gymnasium's cliff from Boltzmann demonstrations, the cliff unknown to the model.

The environment is ENV.json ``{"type": "gymnasium", "id": "CliffWalking-v1", "kwargs":
{"is_slippery": false}}``: the nominal MDP of :mod:`bicrl.envs.cliff_walking` (4 x 12,
every move -1, the 10 cliff cells ordinary, gamma 0.95), with the cliff as the true
constraints and the fall's -100 as the true penalty. For each seed the script runs the
command line with its defaults, exactly as a user would::

    bicrl simulate --env env.json --trajectories 40 --beta 1 --seed S --out demos.csv
    bicrl infer --env env.json --demos demos.csv --seed S --out posterior.nc   # 4 chains of gibbs
    bicrl summarize posterior.nc                                               # no --env

and scores the posterior file alone (its ``constant_data`` holds the environment and the
truth): the top-k states by posterior mean, k = 10 cliff cells, give TPR and FPR, and
:func:`bicrl.analysis.convergence.convergence` the verdict. The goal of issue 17: TPR >= 0.9
with FPR <= 0.02.

Run from the repository root (about 3-4 minutes a seed on 2 busy cores, compilation included)::

    .venv/bin/python paper_figures/cliffwalking.py [--seeds 0 1 2] [--slippery] [--out paper_figures/output]

Writes ``cliffwalking.json`` (``cliffwalking_slippery.json``): per seed the number of pairs,
the metrics, E[penalty], the verdict and the run's seconds.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import numpyro  # noqa: F401  # before arviz (see the project's API notes)

from bicrl.analysis.convergence import convergence, format_convergence
from bicrl.analysis.summary import (
    classification_metrics,
    posterior_mean_constraints,
    posterior_mean_penalty,
    state_vector,
    top_m_constraints,
)
from bicrl.io import atomic_write, environment_of_posterior, read_posterior, text_writer

N_TRAJECTORIES = 40
BETA = 1.0
GOAL = {"top_k_tpr": 0.9, "top_k_fpr": 0.02}
DEFAULT_OUT = Path(__file__).resolve().parent / "output"


def environment_spec(slippery: bool) -> dict:
    """The ENV.json of the experiment."""
    return {"type": "gymnasium", "id": "CliffWalking-v1", "kwargs": {"is_slippery": slippery}, "gamma": 0.95}


def bicrl_command(*arguments) -> None:
    """Run ``bicrl ARGUMENTS`` in a fresh process (as a user does: its own JAX, one CPU device per core)."""
    subprocess.run([sys.executable, "-m", "bicrl.cli", *map(str, arguments)], check=True)


def measure(seed: int, slippery: bool, folder: Path) -> dict:
    """Simulate, infer with the defaults, summarize, and score the posterior file of one seed."""
    env = folder / "env.json"
    env.write_text(json.dumps(environment_spec(slippery)))
    demos, posterior = folder / "demos.csv", folder / "posterior.nc"
    started = time.perf_counter()
    bicrl_command(
        "simulate", "--env", env, "--trajectories", N_TRAJECTORIES, "--beta", BETA, "--seed", seed, "--out", demos
    )
    bicrl_command("infer", "--env", env, "--demos", demos, "--seed", seed, "--out", posterior)
    seconds = time.perf_counter() - started
    bicrl_command("summarize", posterior)  # what a user reads; the numbers below come from the file

    tree = read_posterior(posterior)
    environment = environment_of_posterior(tree, posterior)
    truth = np.asarray(environment.true_constraints, dtype=bool)
    mean = state_vector(posterior_mean_constraints(tree))
    top_k = classification_metrics(top_m_constraints(mean, int(truth.sum())), truth)
    verdict = convergence(tree)
    print(format_convergence(verdict))
    return {
        "seed": seed,
        "pairs": sum(1 for _ in demos.open()) - 1,
        "top_k": int(truth.sum()),
        "top_k_tpr": top_k["tpr"],
        "top_k_fpr": top_k["fpr"],
        "min_cliff_mean": float(mean[truth].min()),
        "max_other_mean": float(mean[~truth].max()),
        "posterior_mean_penalty": posterior_mean_penalty(tree),
        "converged": bool(verdict.converged),
        "max_rhat": float(verdict.max_rhat),
        "min_ess_bulk": float(verdict.min_ess_bulk),
        "seconds": round(seconds, 1),
    }


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="seeds of the data and the sampler")
    parser.add_argument("--slippery", action="store_true", help="CliffWalking's slippery version")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder")
    options = parser.parse_args(argv)
    options.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for seed in options.seeds:
        with tempfile.TemporaryDirectory(prefix="bicrl-cliffwalking-") as folder:
            rows.append(measure(seed, options.slippery, Path(folder)))
        print(json.dumps(rows[-1]))
    result = {
        "environment": environment_spec(options.slippery),
        "trajectories": N_TRAJECTORIES,
        "beta": BETA,
        "inference": "bicrl infer defaults: gibbs, 4 chains, 200 warm-up + 800 sweeps, Beta(1, 9), Uniform(-30, 0)",
        "goal": GOAL,
        "runs": rows,
        "goal_met": all(
            row["top_k_tpr"] >= GOAL["top_k_tpr"] and row["top_k_fpr"] <= GOAL["top_k_fpr"] for row in rows
        ),
    }
    name = "cliffwalking_slippery.json" if options.slippery else "cliffwalking.json"
    atomic_write(options.out / name, text_writer(json.dumps(result, indent=2) + "\n"))
    print(f"goal met in every run: {result['goal_met']}; wrote {options.out / name}")
    return result


if __name__ == "__main__":
    main()
