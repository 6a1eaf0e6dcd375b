"""Every sampler kernel on the same model, data and starting points: speed, ESS, accuracy, ridge escape.

Run (the README's table): ``.venv/bin/python benchmarks/compare_kernels.py``
Quick check (about a tenth of the work): ``.venv/bin/python benchmarks/compare_kernels.py --quick``

Writes ``benchmarks/results/compare_kernels.md`` and ``.csv`` (``compare_kernels_quick.*``
with ``--quick``; ``--out PREFIX`` for elsewhere). All kernels start from the same prior
draws of one seed (the paper's random initialisation) and run 4 chains. Three problems:

``paper``
    The paper's 8 x 10 grid (:func:`~bicrl.model.paper_gridworld`), 40 Boltzmann
    trajectories (beta 1): wall time after compilation, bulk and tail ESS of the penalty,
    minimum ESS over the constraint marginals, ESS per second and per 1000 log-likelihood
    evaluations, R-hat, TPR and FPR of the top-6 states by posterior mean
    (:mod:`bicrl.compare` measures each kernel).
``small``
    A 3 x 3 grid (centre constrained, 8 trajectories, penalty prior Uniform(-20, 0)) whose
    posterior is enumerated exactly: the largest error of a constraint marginal.
``ridge``
    A few random 8 x 10 layouts of 8 constraints (not the goal or the start), 40
    trajectories (beta 1), penalty -10, the default priors. Each kernel gets the same
    budget of log-likelihood evaluations per chain (iterations = budget / evaluations per
    iteration); a chain *escapes* when its final state's log-likelihood is within
    ``--ridge-margin`` nats (default 10) of the true configuration's. The ridge (a penalty
    near the nominal reward, many bits on) sits about 40 nats below it.

Timings come from one process on a shared machine: compare ratios, not absolute values.
"""

from __future__ import annotations

import argparse
import csv
import io
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import numpyro  # noqa: F401  # before arviz
import numpyro.distributions as dist

from bicrl.compare import KernelComparison, markdown_table, measure_kernel
from bicrl.io import atomic_write
from bicrl.model import (
    gridworld,
    make_problem,
    paper_constraint_prior,
    paper_gridworld,
    simulate_boltzmann_demonstrations,
)
from bicrl.model.bicrl_model import constraint_log_likelihood
from bicrl.samplers.registry import KERNEL_NAMES, KERNELS, run_sampler
from bicrl.samplers.run_settings import make_run_settings

RESULTS = Path(__file__).parent / "results"

# Kept draws per chain on the paper's grid (and the HMC kernels' warm-up), full / quick.
PAPER_DRAWS = {
    "gridwalk": (4000, 1000),
    "dhmcgibbs": (300, 60),
    "mixedhmc": (60, 60),
    "informed": (400, 80),
    "tempered": (4000, 1000),
    "multiflip": (400, 80),
}
SMALL_DRAWS = {
    "gridwalk": (8000, 2000),
    "dhmcgibbs": (1500, 300),
    "mixedhmc": (1500, 300),
    "informed": (3000, 600),
    "tempered": (5000, 1200),
    "multiflip": (3000, 600),
}
# Warm-up of the HMC kernels (step-size adaptation), full / quick. MixedHMC takes n or more
# leapfrog steps per iteration (one sub-trajectory per bit update; from prior draws on the
# 8 x 10 grid its step size adapts to 0.01 in some chains: ~500 steps), so it gets fewer.
HMC_WARMUP = {"dhmcgibbs": (100, 30), "mixedhmc": (30, 30)}
# The rows: every kernel at its defaults, then tuned variants (same draws as their kernel).
# The penalty is the random-walk kernels' slow direction; the variants show what moving it
# more often (flip ratio 1), farther (step 3) or by prior draws (penalty_jump) buys.
RUNS = (
    *((name, {}) for name in KERNEL_NAMES),
    ("gridwalk", {"flip_ratio": 1.0, "step_size": 3.0}),
    ("informed", {"flip_ratio": 1.0, "penalty_jump": 0.5}),
)


def run_label(name, settings):
    """A row's name: the kernel, and its settings where they differ from the defaults."""
    if not settings:
        return name
    return f"{name} ({' '.join(f'{key}={value:g}' for key, value in settings.items())})"


def _simulate(environment, constraints, penalty, n_trajectories, seed):
    return simulate_boltzmann_demonstrations(
        jax.random.key(seed),
        environment.mdp,
        jnp.asarray(constraints, jnp.int32),
        penalty,
        1.0,
        n_trajectories,
        environment.start_states,
    )


def _measure_all(problem, environment, draws, quick, seed, log, **options):
    rows = []
    for name, settings in RUNS:
        warmup = HMC_WARMUP[name][quick] if KERNELS[name].hmc else 0
        started = time.perf_counter()
        row = measure_kernel(
            name,
            problem,
            make_run_settings(num_samples=draws[name][quick], num_warmup=warmup, num_chains=4, seed=seed),
            init="prior",
            grid_shape=environment.grid_shape,
            settings=settings,
            **options,
        )
        log(
            f"  {run_label(name, settings)}: wall {row.wall_s:.1f} s, min ESS {row.min_ess_constraints:.0f}, "
            f"ESS r_p {row.ess_bulk_penalty:.0f}, R-hat {row.max_rhat:.2f} ({time.perf_counter() - started:.0f} s)"
        )
        rows.append(row)
    return rows


def ridge_layouts(n_layouts: int, seed: int):
    """Random 8 x 10 layouts (goal (0, 0), start (7, 9)) with 8 constraints off the goal and start."""
    rng = np.random.default_rng(seed)
    layouts = []
    for _ in range(n_layouts):
        free = [(row, col) for row in range(8) for col in range(10) if (row, col) not in ((0, 0), (7, 9))]
        cells = [free[i] for i in rng.choice(len(free), 8, replace=False)]
        layouts.append(
            gridworld(
                8, 10, goal=[(0, 0)], start=[(7, 9)], slip=0.1, gamma=0.95, true_constraints=cells, true_penalty=-10.0
            )
        )
    return layouts


def ridge_escape(environment, demonstrations, name, budget, margin, seed, per_iteration, settings=None):
    """Fraction of 4 chains from prior draws whose final log-likelihood is within ``margin`` of the truth's.

    ``per_iteration``: the kernel's log-likelihood evaluations per iteration (for the HMC
    kernels, as measured on the paper's grid of the same size).
    """
    spec = KERNELS[name]
    iterations = max(4, int(budget // per_iteration))
    warmup = iterations // 4 if spec.hmc else 0
    mcmc = run_sampler(
        name,
        make_problem(environment.mdp, demonstrations, constraint_prior=paper_constraint_prior()),
        make_run_settings(num_samples=iterations - warmup, num_warmup=warmup, num_chains=4, seed=seed),
        init="prior",
        **(settings or {}),
    )
    samples = mcmc.get_samples(group_by_chain=True)
    final_constraints = jnp.asarray(samples["constraints"][:, -1])
    final_penalty = jnp.asarray(samples["penalty"][:, -1])

    def log_likelihood(constraints, penalty):
        return constraint_log_likelihood(environment.mdp, demonstrations, constraints, penalty, 1.0)[0]

    final = np.asarray(jax.vmap(log_likelihood)(final_constraints, final_penalty))
    truth = float(
        log_likelihood(jnp.asarray(environment.true_constraints, jnp.int32), jnp.asarray(environment.true_penalty))
    )
    return float(np.mean(final >= truth - margin)), final - truth


def _combined_rows(paper, small, escape):
    combined = []
    for (name, settings), row, small_row in zip(RUNS, paper, small, strict=True):
        label = run_label(name, settings)
        combined.append(
            {
                **row._asdict(),
                "sampler": label,
                "small_max_marginal_error": small_row.max_marginal_error,
                **escape[label],
            }
        )
    return combined


COMBINED = (
    ("sampler", "sampler", "{}"),
    ("wall_s", "wall s (8x10)", "{:.1f}"),
    ("ess_bulk_penalty", "ESS bulk r_p", "{:.0f}"),
    ("ess_tail_penalty", "ESS tail r_p", "{:.0f}"),
    ("min_ess_constraints", "min ESS C", "{:.0f}"),
    ("min_ess_per_s", "min ESS/s", "{:.3g}"),
    ("evaluations_per_draw", "evals/draw", "{:.0f}"),
    ("min_ess_per_1k_evaluations", "min ESS/1k evals", "{:.3g}"),
    ("max_rhat", "max R-hat", "{:.3g}"),
    ("top_m_tpr", "top-6 TPR", "{:.2f}"),
    ("top_m_fpr", "top-6 FPR", "{:.2f}"),
    ("small_max_marginal_error", "max marg. err (3x3)", "{:.3f}"),
    ("ridge_escape", "ridge escape", "{:.2f}"),
)


def _format(value, fmt):
    if isinstance(value, float) and np.isinf(value):
        return "inf"
    if isinstance(value, float) and not np.isfinite(value):
        return "-"
    return fmt.format(value)


def combined_table(rows) -> str:
    lines = ["| " + " | ".join(h for _, h, _ in COMBINED) + " |", "|" + "|".join("---" for _ in COMBINED) + "|"]
    for row in rows:
        lines.append("| " + " | ".join(_format(row[key], fmt) for key, _, fmt in COMBINED) + " |")
    return "\n".join(lines) + "\n"


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="about a tenth of the draws, one ridge layout")
    parser.add_argument("--out", default=None, help="output prefix (default benchmarks/results/compare_kernels)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--ridge-layouts", type=int, default=None, help="default 3 (1 with --quick)")
    parser.add_argument("--ridge-budget", type=float, default=None, help="evaluations per chain (default 20000)")
    parser.add_argument("--ridge-margin", type=float, default=10.0, help="nats below the truth's log-likelihood")
    options = parser.parse_args()
    quick = int(options.quick)
    out = Path(options.out) if options.out else RESULTS / ("compare_kernels_quick" if quick else "compare_kernels")
    out.parent.mkdir(parents=True, exist_ok=True)
    n_layouts = options.ridge_layouts or (1 if quick else 3)
    budget = options.ridge_budget or (4000.0 if quick else 20000.0)
    started = time.perf_counter()

    def log(text):
        print(f"[{time.perf_counter() - started:7.0f} s] {text}", flush=True)

    log("paper: 8 x 10 grid, 40 trajectories")
    paper = paper_gridworld()
    paper_demos = _simulate(paper, paper.true_constraints, paper.true_penalty, 40, options.seed)
    paper_rows = _measure_all(
        make_problem(paper.mdp, paper_demos, constraint_prior=paper_constraint_prior()),
        paper,
        PAPER_DRAWS,
        quick,
        options.seed + 1,
        log,
        truth=paper.true_constraints,
    )

    log("small: 3 x 3 grid, exact posterior")
    from bicrl.analysis.exact import exact_posterior

    small = gridworld(
        3, 3, goal=[(0, 0)], start=[(2, 2)], slip=0.1, gamma=0.9, true_constraints=[(1, 1)], true_penalty=-8.0
    )
    small_demos = _simulate(small, small.true_constraints, small.true_penalty, 8, options.seed)
    penalty_prior = dist.Uniform(-20.0, 0.0)
    exact = exact_posterior(
        small.mdp, small_demos, penalty_prior=penalty_prior, constraint_prior=paper_constraint_prior()
    )
    small_problem = make_problem(
        small.mdp, small_demos, penalty_prior=penalty_prior, constraint_prior=paper_constraint_prior()
    )
    small_rows = _measure_all(small_problem, small, SMALL_DRAWS, quick, options.seed + 1, log, exact=exact)

    log(f"ridge: {n_layouts} random layouts, budget {budget:.0f} evaluations per chain")
    escape = {}
    gaps = {}
    layouts = ridge_layouts(n_layouts, options.seed)
    layout_demos = [
        _simulate(env, env.true_constraints, -10.0, 40, options.seed + 10 + i) for i, env in enumerate(layouts)
    ]
    for (name, settings), paper_row in zip(RUNS, paper_rows, strict=True):
        label = run_label(name, settings)
        fractions = []
        for index, (environment, demonstrations) in enumerate(zip(layouts, layout_demos, strict=True)):
            fraction, gap = ridge_escape(
                environment,
                demonstrations,
                name,
                budget,
                options.ridge_margin,
                options.seed + 100 + index,
                paper_row.evaluations_per_draw,
                settings,
            )
            fractions.append(fraction)
            gaps.setdefault(label, []).append(np.round(gap, 1).tolist())
        escape[label] = {"ridge_escape": float(np.mean(fractions))}
        log(f"  {label}: escape {np.mean(fractions):.2f} (final log-lik minus truth's: {gaps[label]})")

    rows = _combined_rows(paper_rows, small_rows, escape)
    text = [
        f"# Sampler kernels compared ({'quick' if quick else 'full'} run, seed {options.seed})",
        "",
        "4 chains per kernel from the same prior draws; command: "
        f"`.venv/bin/python benchmarks/compare_kernels.py{' --quick' if quick else ''}`.",
        f"Ridge escape: {n_layouts} layout(s), {budget:.0f} log-likelihood evaluations per chain, "
        f"margin {options.ridge_margin:g} nats.",
        "",
        combined_table(rows),
        "## Paper grid (8 x 10, 40 trajectories)",
        "",
        markdown_table(paper_rows),
        "## Small grid (3 x 3, exact posterior)",
        "",
        markdown_table(small_rows),
        "## Ridge: final log-likelihood minus the truth's, per layout and chain",
        "",
        *[f"- {label}: {gap}" for label, gap in gaps.items()],
        "",
        f"Total benchmark time {time.perf_counter() - started:.0f} s.",
        "",
    ]
    markdown = "\n".join(text)
    columns = ["problem", *KernelComparison._fields, "ridge_escape"]
    buffer = io.StringIO(newline="")
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for problem, problem_rows in (("paper", paper_rows), ("small", small_rows)):
        for (name, settings), row in zip(RUNS, problem_rows, strict=True):
            values = [f"{v:.6g}" if isinstance(v, float) else v for v in row]
            writer.writerow([problem, *values, f"{escape[run_label(name, settings)]['ridge_escape']:.3g}"])
    atomic_write(out.with_suffix(".md"), lambda temporary: temporary.write_text(markdown, encoding="utf-8"))
    atomic_write(out.with_suffix(".csv"), lambda temporary: temporary.write_text(buffer.getvalue(), encoding="utf-8"))
    print()
    print(combined_table(rows))
    log(f"wrote {out.with_suffix('.md')} and {out.with_suffix('.csv')}")


if __name__ == "__main__":
    main()
