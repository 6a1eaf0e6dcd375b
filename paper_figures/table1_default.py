"""Table 1 with the library's default inference: 4 chains of ``gibbs``, constraint prior Beta(1, 9).

The same 60 layouts and demonstrations as ``table1.py`` (8 x 10 MDP of ``paper_gridworld()``,
m = 6, 8, 10 random constraints with reward -10, 20 layouts each, 40 Boltzmann
demonstrations with beta 1, seed 0). Each layout is inferred as ``bicrl infer`` does with no
options: :func:`bicrl.samplers.registry.run_sampler` with the ``gibbs`` kernel's defaults
(its warm-up and kept sweeps, chains started from prior draws), 4 chains, priors
Uniform(-30, 0) x Beta(1, 9). The estimate is the m states of largest posterior mean; each
layout's convergence verdict (:func:`bicrl.analysis.convergence.convergence`) is recorded.

Writes ``table1_default.csv`` (TPR / FPR / FNR mean and sd per m, converged layouts) and
``table1_default.json`` (every layout) into ``--out``.

    .venv/bin/python paper_figures/table1_default.py [--seed 0] [--layouts 20]
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
import time
from pathlib import Path

import numpyro

numpyro.set_host_device_count(2)  # before JAX starts: the chains run side by side on 2 cores

import jax  # noqa: E402
import numpy as np  # noqa: E402
import numpyro.distributions as dist  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

from table1 import CONSTRAINT_COUNTS, PAPER, RATES, layout_problems  # noqa: E402

from bicrl.analysis.convergence import convergence  # noqa: E402
from bicrl.analysis.convert import mcmc_to_datatree  # noqa: E402
from bicrl.analysis.summary import (  # noqa: E402
    classification_metrics,
    posterior_mean_constraints,
    state_vector,
    top_m_constraints,
)
from bicrl.compilation_cache import enable_compilation_cache  # noqa: E402
from bicrl.io.atomic_writes import atomic_write_all  # noqa: E402
from bicrl.model import make_problem  # noqa: E402
from bicrl.samplers.registry import KERNELS, run_sampler  # noqa: E402
from bicrl.samplers.run_settings import make_run_settings  # noqa: E402

DEFAULT_OUT = Path(__file__).resolve().parent / "output"
CHAINS = 4


def parse_arguments(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="seed of the layouts, demonstrations and samplers")
    parser.add_argument("--layouts", type=int, default=20, help="layouts per m (at most 20, the table's)")
    parser.add_argument("--warmup", type=int, default=None, help="warm-up sweeps (default: the kernel's)")
    parser.add_argument("--m", type=int, default=None, help="only the layouts with this many constraints")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder")
    return parser.parse_args(argv)


def main(argv=None) -> dict:
    options = parse_arguments(argv)
    enable_compilation_cache()
    environment, problems, keys = layout_problems(options.seed)
    spec = KERNELS["gibbs"]
    per_m = len(problems) // len(CONSTRAINT_COUNTS)
    chosen = [i for i in range(len(problems)) if i % per_m < options.layouts]
    chosen = [i for i in chosen if options.m is None or problems[i][0] == options.m]
    warmup = spec.default_warmup if options.warmup is None else options.warmup
    layouts = []
    started_all = time.perf_counter()
    for count, index in enumerate(chosen):
        m, truth, demonstrations = problems[index]
        seed = int(jax.random.randint(keys.reshape(-1, 3)[index, 2], (), 0, 2**31 - 1))
        started = time.perf_counter()
        mcmc = run_sampler(
            "gibbs",
            make_problem(environment.mdp, demonstrations, constraint_prior=dist.Beta(1.0, 9.0)),
            make_run_settings(num_warmup=warmup, num_chains=CHAINS, seed=seed),
        )
        tree = mcmc_to_datatree(mcmc, grid_shape=(8, 10))
        seconds = time.perf_counter() - started
        verdict = convergence(tree)
        mean = state_vector(posterior_mean_constraints(tree))
        layouts.append(
            {
                "m": m,
                "true_constraints": np.flatnonzero(truth).tolist(),
                "BICRL_default": classification_metrics(top_m_constraints(mean, m), truth),
                "converged": verdict.converged,
                "max_rhat": verdict.max_rhat,
                "min_ess_bulk": verdict.min_ess_bulk,
                "penalty_mean": float(tree["posterior"]["penalty"].mean()),
                "penalty_per_chain": np.asarray(tree["posterior"]["penalty"].mean("draw")).round(2).tolist(),
                "cause": verdict.cause,
                "seconds": seconds,
            }
        )
        print(
            f"layout {count + 1}/{len(chosen)} (m={m}): TPR {layouts[-1]['BICRL_default']['tpr']:.2f}, "
            f"R-hat {verdict.max_rhat:.3f}, ESS {verdict.min_ess_bulk:.0f}, {seconds:.1f} s {verdict.cause}",
            file=sys.stderr,
            flush=True,
        )
    total = time.perf_counter() - started_all

    table = []
    for position, m in enumerate(CONSTRAINT_COUNTS):
        of_m = [layout for layout in layouts if layout["m"] == m]
        if not of_m:
            continue
        row = {"method": "BICRL default", "m": m, "layouts": len(of_m)}
        row["converged"] = sum(layout["converged"] for layout in of_m)
        for rate in RATES:
            values = np.array([layout["BICRL_default"][rate] for layout in of_m])
            row[f"{rate}_mean"], row[f"{rate}_sd"] = float(values.mean()), float(values.std(ddof=1))
            row[f"paper_{rate}"] = PAPER["BICRL"][rate][position]
        table.append(row)

    buffer = io.StringIO(newline="")
    columns = ["method", "m", "layouts", "converged", *(f"{r}_{s}" for r in RATES for s in ("mean", "sd"))]
    columns += ["paper_tpr", "paper_fpr", "paper_fnr"]
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for row in table:
        writer.writerow({key: (f"{value:.4f}" if isinstance(value, float) else value) for key, value in row.items()})
    numbers = {
        "setting": {
            "layouts": "table1.py's (seed below), the first --layouts of each m",
            "sampler": f"gibbs, {CHAINS} chains, {warmup} warm-up + {spec.default_samples} sweeps",
            "priors": "penalty Uniform(-30, 0), constraints Beta(1, 9)",
            "estimate": "top-m states by posterior mean",
            "seed": options.seed,
            "total_seconds": total,
        },
        "table": table,
        "layouts": layouts,
    }
    options.out.mkdir(parents=True, exist_ok=True)
    atomic_write_all(
        [
            (options.out / "table1_default.csv", lambda temporary: temporary.write_text(buffer.getvalue())),
            (
                options.out / "table1_default.json",
                lambda temporary: temporary.write_text(json.dumps(numbers, indent=1)),
            ),
        ]
    )
    print(buffer.getvalue())
    return numbers


if __name__ == "__main__":
    main()
