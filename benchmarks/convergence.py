"""Do the defaults converge? ``bicrl infer`` with no sampler options on the paper workload and random layouts.

Each problem: a gridworld (the paper's 8 x 10 one, and random 9 x 11 layouts with 8
constraints drawn among the states other than the goal (0, 0) and the start (8, 10);
slip 0.1, gamma 0.95, penalty -10), 40 Boltzmann demonstrations with beta 1 simulated by
``bicrl simulate``, then ``bicrl infer --env ENV.json --demos DEMOS.csv --out P.nc`` with
every other option at its default, timed as a user would see it (a fresh process, so
compilation included). The compilation cache is a fresh folder: the first problem of each
grid size compiles cold, the next ones of that size reuse it (``--cold`` gives every run
its own empty cache).

Printed per problem, from the verdict that ``bicrl infer`` stores in the posterior (see
:mod:`bicrl.analysis.convergence`): worst split R-hat over the penalty and every bit,
smallest bulk and tail ESS over the penalty and the bits with posterior mean in
[0.05, 0.95], bits that never moved, the verdict, wall seconds, E[penalty] and the
top-m TPR/FPR against the true layout; then the convergence rate.

    .venv/bin/python benchmarks/convergence.py [--layouts 3] [--seed 0] [--cold]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
BICRL = [sys.executable, "-m", "bicrl.cli"]


def parse_arguments(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layouts", type=int, default=3, help="random 9 x 11 layouts")
    parser.add_argument("--seed", type=int, default=0, help="seed of the layouts and demonstrations")
    parser.add_argument("--cold", action="store_true", help="an empty compilation cache for every run")
    parser.add_argument("--infer-args", default="", help="extra options for bicrl infer (default: none)")
    return parser.parse_args(argv)


def random_layout_spec(rng: np.random.Generator) -> dict:
    rows, cols = 9, 11
    excluded = {(0, 0), (rows - 1, cols - 1)}
    cells = [(r, c) for r in range(rows) for c in range(cols) if (r, c) not in excluded]
    chosen = rng.choice(len(cells), size=8, replace=False)
    return {
        "type": "gridworld",
        "rows": rows,
        "cols": cols,
        "goal": [[0, 0]],
        "start": [[rows - 1, cols - 1]],
        "slip": 0.1,
        "gamma": 0.95,
        "true_constraints": [list(cells[i]) for i in sorted(chosen)],
        "true_penalty": -10.0,
    }


def paper_spec() -> dict:
    return {
        "type": "gridworld",
        "rows": 8,
        "cols": 10,
        "goal": [[0, 0]],
        "start": [[7, 9]],
        "slip": 0.1,
        "gamma": 0.95,
        "true_constraints": [[0, 4], [1, 4], [2, 4], [4, 0], [4, 1], [4, 2]],
        "true_penalty": -10.0,
    }


def run_problem(name: str, spec: dict, seed: int, folder: Path, environment_variables: dict, infer_args: list) -> dict:
    import numpyro  # noqa: F401  # before arviz

    from bicrl.analysis.summary import (
        classification_metrics,
        posterior_mean_constraints,
        state_vector,
        top_m_constraints,
    )
    from bicrl.io import read_posterior

    env_path, demos_path, posterior_path = folder / f"{name}.json", folder / f"{name}.csv", folder / f"{name}.nc"
    env_path.write_text(json.dumps(spec))
    simulate = [*BICRL, "simulate", "--env", env_path, "--trajectories", "40", "--beta", "1", "--seed", seed]
    subprocess.run([str(a) for a in [*simulate, "--out", demos_path]], check=True, capture_output=True)
    command = [*BICRL, "infer", "--env", env_path, "--demos", demos_path, "--out", posterior_path, *infer_args]
    started = time.perf_counter()
    finished = subprocess.run([str(a) for a in command], capture_output=True, text=True, env=environment_variables)
    seconds = time.perf_counter() - started
    if finished.returncode != 0:
        raise RuntimeError(f"{name}: bicrl infer failed:\n{finished.stderr}")
    tree = read_posterior(posterior_path)
    attrs = tree.attrs
    truth = np.zeros(spec["rows"] * spec["cols"], dtype=bool)
    for r, c in spec["true_constraints"]:
        truth[r * spec["cols"] + c] = True
    mean = state_vector(posterior_mean_constraints(tree))
    metrics = classification_metrics(top_m_constraints(mean, int(truth.sum())), truth)
    return {
        "problem": name,
        "max_rhat": float(attrs["convergence_max_rhat"]),
        "min_ess_bulk": float(attrs["convergence_min_ess_bulk"]),
        "min_ess_tail": float(attrs["convergence_min_ess_tail"]),
        "never_moved": int(attrs["convergence_never_moved"]),
        "converged": attrs["convergence"] == "converged",
        "seconds": seconds,
        "penalty_mean": float(tree["posterior"]["penalty"].mean()),
        "top_m_tpr": metrics["tpr"],
        "top_m_fpr": metrics["fpr"],
        "cause": attrs.get("convergence_cause", ""),
    }


def main(argv=None) -> list[dict]:
    options = parse_arguments(argv)
    rng = np.random.default_rng(options.seed)
    problems = [("paper", paper_spec())] + [(f"layout{i}", random_layout_spec(rng)) for i in range(options.layouts)]
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        shared_cache = folder / "cache"
        for index, (name, spec) in enumerate(problems):
            cache = folder / f"cache{index}" if options.cold else shared_cache
            environment_variables = {**os.environ, "BICRL_CACHE_DIR": str(cache)}
            extra = options.infer_args.split()
            row = run_problem(name, spec, options.seed + index, folder, environment_variables, extra)
            rows.append(row)
            print(
                f"{row['problem']:8s} R-hat {row['max_rhat']:.3f}  ESS bulk {row['min_ess_bulk']:6.0f}  "
                f"tail {row['min_ess_tail']:6.0f}  never moved {row['never_moved']:3d}  "
                f"{'converged' if row['converged'] else 'NOT converged'}  {row['seconds']:5.1f} s  "
                f"E[penalty] {row['penalty_mean']:6.2f}  top-m TPR {row['top_m_tpr']:.2f} FPR {row['top_m_fpr']:.3f}"
                + (f"\n         cause: {row['cause']}" if row["cause"] else ""),
                flush=True,
            )
    converged = sum(row["converged"] for row in rows)
    within = sum(row["converged"] and row["seconds"] <= 30.0 for row in rows)
    print(f"\nconverged: {converged} of {len(rows)}; converged within 30 s: {within} of {len(rows)}")
    return rows


if __name__ == "__main__":
    main()
