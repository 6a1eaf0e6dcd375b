"""Paper Figure 2: TPR, FPR and FNR of the MAP estimate at every Grid-Walk iteration.

The paper's Section 4.1 setting (``paper_gridworld()``: 8 x 10, goal (0, 0), start (7, 9),
slip 0.1, gamma 0.95, six constraints with reward -10), 40 Boltzmann demonstrations with
beta 1 per run, Grid Walk for 4000 steps with the library defaults (flip ratio 20, step
size 1, every bit off at the start, priors Uniform(-30, 0) x Bernoulli(0.5)). The MAP
estimate (the highest log-joint state visited so far) is scored after every step and the
rates are averaged over 10 independent runs (own demonstrations, own sampler key), run
as one batch (:func:`bicrl.samplers.batch.grid_walk_batch_sampler`, one compilation).

Run from the repository root::

    .venv/bin/python paper_figures/figure2.py [--seed 0] [--out paper_figures/output]

Writes ``figure2.png``, ``figure2.csv`` (per iteration: mean and sd over the runs of each
rate) and ``figure2.json`` (settings, the rates of each run at the end, timings).

With ``--default`` the same demonstrations (same keys) are inferred as ``bicrl infer`` does
with no options instead: :func:`bicrl.samplers.registry.run_sampler` with the ``gibbs``
kernel's defaults (its warm-up and kept sweeps, chains started from prior draws), 4
chains, priors Uniform(-30, 0) x Beta(1, 9), one run after the other. The warm-up draws are
recorded too: the warm-up is run again from the same key with NumPyro's
``MCMC.warmup(..., collect_warmup=True)`` on the returned MCMC (the same steps; checked
against the run's own state at the end of its warm-up where a chunk of the run ends there,
as with the defaults: ``warmup_matches_run`` in the JSON), which costs a fifth more time.
Scored after every sweep, chains pooled: (a) the running MAP (the highest log-joint draw so
far, warm-up included) and (b) the 6 states of largest running posterior mean of the kept
draws (the estimate ``bicrl infer`` reports). A sweep costs
``log_likelihood_evaluations("gibbs", 80, {}, beta_prior=True)`` value-iteration solves per
chain, a Grid-Walk step 1 (2 with a Beta prior). Writes ``figure2_default.png``,
``figure2_default.csv`` (per sweep: mean and sd over the runs of each rate of both
estimates) and ``figure2_default.json`` (settings, each run's rates at the end, its
convergence verdict and timings)::

    .venv/bin/python paper_figures/figure2.py --default [--seed 0] [--out paper_figures/output]

``--runs N`` does the first N runs only (the same data as those of the full 10, for N <= 10).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import sys
import time
from pathlib import Path

import jax
import numpy as np
import numpyro  # before arviz (see the project's API notes)
import numpyro.distributions as dist
from matplotlib.figure import Figure

from bicrl.analysis.convergence import convergence
from bicrl.analysis.convert import mcmc_to_datatree
from bicrl.analysis.summary import classification_metrics, posterior_mean_constraints, state_vector, top_m_constraints
from bicrl.compilation_cache import enable_compilation_cache
from bicrl.io import atomic_write
from bicrl.model import make_problem, paper_gridworld, simulate_boltzmann_demonstrations
from bicrl.samplers.batch import grid_walk_batch_sampler
from bicrl.samplers.chunked import DEFAULT_PROGRESS_UPDATES
from bicrl.samplers.hooks import RunHooks
from bicrl.samplers.registry import KERNELS, extra_fields, log_likelihood_evaluations, run_sampler
from bicrl.samplers.run_settings import make_run_settings

N_RUNS = 10
N_TRAJECTORIES = 40
BETA = 1.0
STEPS = 4000
DEFAULT_OUT = Path(__file__).resolve().parent / "output"
CHECKPOINTS = (1, 10, 100, 500, 1000, 2000, 3000, 4000)
RATES = ("tpr", "fpr", "fnr")


def parse_arguments(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="seed of the demonstrations and the samplers")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder (must exist or be creatable)")
    parser.add_argument("--default", action="store_true", help="the library's default inference instead")
    parser.add_argument("--runs", type=_positive, default=N_RUNS, help=f"runs (default {N_RUNS}: the figure's)")
    return parser.parse_args(argv)


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def rates_over_iterations(map_trace, truth):
    """TPR, FPR, FNR of each run's running MAP at each iteration: three arrays (runs, iterations)."""
    predicted = np.asarray(map_trace, dtype=bool)
    true_positive = np.sum(predicted & truth, axis=-1)
    false_positive = np.sum(predicted & ~truth, axis=-1)
    tpr = true_positive / truth.sum()
    return tpr, false_positive / np.sum(~truth), 1.0 - tpr


def run_data(options):
    """The environment, the true constraints, each run's keys (demonstrations, sampler) and demonstrations.

    With ``--runs`` at most ``N_RUNS`` they are those of the figure's first runs.
    """
    environment = paper_gridworld()
    truth = np.asarray(environment.true_constraints, dtype=bool)
    keys = jax.random.split(jax.random.key(options.seed), (max(options.runs, N_RUNS), 2))[: options.runs]
    demonstrations = [
        simulate_boltzmann_demonstrations(
            keys[run, 0],
            environment.mdp,
            truth.astype(np.int32),
            environment.true_penalty,
            BETA,
            N_TRAJECTORIES,
            environment.start_states,
        )
        for run in range(options.runs)
    ]
    return environment, truth, keys, demonstrations


def main(argv=None) -> dict:
    options = parse_arguments(argv)
    if options.default:
        return main_default(options)
    options.out.mkdir(parents=True, exist_ok=True)
    environment, truth, keys, demonstrations = run_data(options)
    sample = grid_walk_batch_sampler(environment.mdp, num_samples=STEPS, beta=BETA, track_map=True)
    started = time.perf_counter()
    batch = sample(keys[:, 1], demonstrations)
    batch.samples["penalty"].block_until_ready()
    sampling_seconds = time.perf_counter() - started

    tpr, fpr, fnr = rates_over_iterations(batch.map_trace["constraints"], truth)
    curves = {"tpr": tpr, "fpr": fpr, "fnr": fnr}
    iterations = np.arange(1, STEPS + 1)

    figure = Figure(figsize=(7.5, 4.2), layout="constrained")
    ax = figure.subplots()
    for (name, values), color in zip(curves.items(), ("tab:green", "tab:red", "tab:blue"), strict=True):
        mean, sd = values.mean(axis=0), values.std(axis=0)
        ax.plot(iterations, mean, color=color, label=name.upper())
        ax.fill_between(iterations, np.clip(mean - sd, 0, 1), np.clip(mean + sd, 0, 1), color=color, alpha=0.15)
    ax.set_xlabel("Grid-Walk iteration")
    ax.set_ylabel("rate of the MAP estimate")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlim(1, STEPS)
    ax.set_title(
        f"MAP classification over iterations: mean (band: sd) of {options.runs} runs, {N_TRAJECTORIES} demos each"
    )
    ax.legend(loc="center right")
    png = atomic_write(options.out / "figure2.png", lambda temporary: figure.savefig(temporary, dpi=120))

    buffer = io.StringIO(newline="")
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["iteration", *(f"{name}_{stat}" for name in curves for stat in ("mean", "sd"))])
    for index, iteration in enumerate(iterations):
        cells = []
        for values in curves.values():
            cells += [f"{values[:, index].mean():.4f}", f"{values[:, index].std():.4f}"]
        writer.writerow([int(iteration), *cells])
    csv_path = atomic_write(options.out / "figure2.csv", lambda temporary: temporary.write_text(buffer.getvalue()))

    posterior_mean = np.asarray(batch.samples["constraints"]).mean(axis=1)
    top = [classification_metrics(top_m_constraints(mean, int(truth.sum())), truth) for mean in posterior_mean]
    numbers = {
        "setting": {
            "environment": "paper_gridworld() (8 x 10, slip 0.1, gamma 0.95, 6 constraints, reward -10)",
            "runs": options.runs,
            "trajectories_per_run": N_TRAJECTORIES,
            "beta": BETA,
            "steps": STEPS,
            "sampler": "GridWalk, flip ratio 20, step size 1, init all_off, one chain per run",
            "priors": "penalty Uniform(-30, 0), constraints Bernoulli(0.5)",
            "seed": options.seed,
        },
        "state_action_pairs_per_run": [problem.n_pairs for problem in demonstrations],
        "map_rates_mean_at_iteration": {
            str(iteration): {name: round(float(values[:, iteration - 1].mean()), 4) for name, values in curves.items()}
            for iteration in CHECKPOINTS
        },
        "map_rates_per_run_at_end": {name: values[:, -1].round(4).tolist() for name, values in curves.items()},
        "map_penalty_per_run": np.asarray(batch.map_estimate["penalty"]).round(3).tolist(),
        "posterior_mean_penalty_per_run": np.asarray(batch.samples["penalty"]).mean(axis=1).round(3).tolist(),
        "top_6_by_posterior_mean_mean": {
            name: round(float(np.mean([row[name] for row in top])), 4) for name in ("tpr", "fpr", "fnr")
        },
        "sampling_seconds_including_compilation": round(sampling_seconds, 2),
    }
    json_path = atomic_write(
        options.out / "figure2.json", lambda temporary: temporary.write_text(json.dumps(numbers, indent=2) + "\n")
    )
    print(json.dumps(numbers["map_rates_mean_at_iteration"], indent=1))
    print(f"Wrote {png}, {csv_path}, {json_path} ({sampling_seconds:.1f} s sampling, {options.runs} runs in one batch)")
    return numbers


# ---------------------------------------------------------------------------- --default

DEFAULT_CHAINS = 4


def default_checkpoints(warmup: int, n_sweeps: int) -> tuple[int, ...]:
    """The sweeps reported in figure2_default.json: early ones, the warm-up's end and the first kept sweep."""
    marks = {1, 10, 50, 100, warmup // 2, warmup, warmup + 1, (warmup + n_sweeps) // 2, n_sweeps}
    return tuple(sorted(sweep for sweep in marks if 1 <= sweep <= n_sweeps))


ESTIMATES = {
    "map": "running MAP (best log joint so far, 4 chains pooled, warm-up included)",
    "top6": "top 6 by running posterior mean (kept draws, 4 chains pooled)",
}


def running_map(constraints, potential_energy):
    """The highest log-joint draw so far at every sweep, chains pooled: shape (sweeps, states).

    ``constraints`` (chains, sweeps, states), ``potential_energy`` (chains, sweeps), minus
    the log joint. Ties: the earlier sweep, then the lower chain.
    """
    energy = np.asarray(potential_energy)
    sweeps = np.arange(energy.shape[1])
    best_chain = np.argmin(energy, axis=0)
    best = energy[best_chain, sweeps]
    so_far = np.minimum.accumulate(best)
    improved = best < np.concatenate([[np.inf], so_far[:-1]])
    which = np.maximum.accumulate(np.where(improved, sweeps, 0))
    return np.asarray(constraints)[best_chain[which], which]


def running_top(constraints, m: int):
    """The ``m`` states of largest posterior mean of the draws so far at every sweep, chains pooled.

    ``constraints`` (chains, sweeps, states) -> (sweeps, states) bool. Counts of the 0/1
    draws rank exactly as their means, ties as :func:`top_m_constraints` breaks them.
    """
    counts = np.cumsum(np.asarray(constraints, dtype=np.int64).sum(axis=0), axis=0)
    return np.stack([top_m_constraints(row, m) for row in counts])


def default_inference(environment, demonstrations, seed: int) -> dict:
    """One run of the library's default inference, its warm-up draws recorded too."""
    spec = KERNELS["gibbs"]
    prior = dist.Beta(1.0, 9.0)
    end_of_warmup = {}

    def at_end_of_warmup(progress):
        if progress.steps_done == progress.first_kept_step:
            end_of_warmup["state"] = progress.state

    started = time.perf_counter()
    problem = make_problem(environment.mdp, demonstrations, beta=BETA, constraint_prior=prior)
    mcmc = run_sampler(
        "gibbs",
        problem,
        make_run_settings(num_chains=DEFAULT_CHAINS, seed=seed),
        hooks=RunHooks(chunk_callback=at_end_of_warmup),
    )
    tree = mcmc_to_datatree(mcmc, grid_shape=environment.grid_shape)
    kept = np.asarray(mcmc.get_samples(group_by_chain=True)["constraints"])
    kept_energy = np.asarray(mcmc.get_extra_fields(group_by_chain=True)["potential_energy"])
    seconds = time.perf_counter() - started
    verdict = convergence(tree)
    library_top = top_m_constraints(
        state_vector(posterior_mean_constraints(tree)), int(np.sum(environment.true_constraints))
    )

    # The warm-up again, from the same key and starting point: the same steps as the run's own.
    started = time.perf_counter()
    # The run's chunk length (the draws do not depend on it), so that its compiled chunk is reused.
    total = spec.default_warmup + spec.default_samples
    mcmc.chunk_size = mcmc.chunk_size or math.ceil(total / DEFAULT_PROGRESS_UPDATES)
    mcmc.warmup(
        jax.random.key(seed),
        *problem.model_args(),
        extra_fields=extra_fields("gibbs"),
        collect_warmup=True,
        **problem.model_kwargs(),
    )
    warmup = np.asarray(mcmc.get_samples(group_by_chain=True)["constraints"])
    warmup_energy = np.asarray(mcmc.get_extra_fields(group_by_chain=True)["potential_energy"])
    reference = end_of_warmup.get("state")
    same = None
    if reference is not None:
        same = bool(
            np.array_equal(np.asarray(reference.z["constraints"]), warmup[:, -1])
            and np.array_equal(np.asarray(reference.potential_energy), warmup_energy[:, -1])
        )
    return {
        "constraints": np.concatenate([warmup, kept], axis=1),
        "potential_energy": np.concatenate([warmup_energy, kept_energy], axis=1),
        "warmup": warmup.shape[1],
        "verdict": verdict,
        "library_top": library_top,
        "penalty_mean": float(tree["posterior"]["penalty"].mean()),
        "seconds": seconds,
        "warmup_rerun_seconds": time.perf_counter() - started,
        "warmup_matches_run": same,
    }


def _finite_or_text(value):
    value = float(value)
    return value if np.isfinite(value) else str(value)


def main_default(options) -> dict:
    """``--default``: Figure 2 with the library's default inference (see the module docstring)."""
    # Before anything starts JAX: the 4 chains run side by side on 2 CPU devices.
    numpyro.set_host_device_count(2)
    enable_compilation_cache()
    options.out.mkdir(parents=True, exist_ok=True)
    environment, truth, keys, demonstrations = run_data(options)
    spec = KERNELS["gibbs"]
    solves = log_likelihood_evaluations("gibbs", environment.mdp.n_states, {}, beta_prior=True)
    m = int(truth.sum())
    n_sweeps = spec.default_warmup + spec.default_samples

    curves = {estimate: {rate: np.full((options.runs, n_sweeps), np.nan) for rate in RATES} for estimate in ESTIMATES}
    runs = []
    started_all = time.perf_counter()
    for run, problem in enumerate(demonstrations):
        seed = int(jax.random.randint(keys[run, 1], (), 0, 2**31 - 1))
        result = default_inference(environment, problem, seed)
        warmup = result["warmup"]
        traces = {
            "map": running_map(result["constraints"], result["potential_energy"]),
            "top6": running_top(result["constraints"][:, warmup:], m),
        }
        for estimate, trace in traces.items():
            for rate, values in zip(RATES, rates_over_iterations(trace, truth), strict=True):
                curves[estimate][rate][run, n_sweeps - len(values) :] = values
        verdict = result["verdict"]
        end = {
            estimate: {rate: round(float(curves[estimate][rate][run, -1]), 4) for rate in RATES} for estimate in curves
        }
        runs.append(
            {
                "run": run,
                "sampler_seed": seed,
                "state_action_pairs": problem.n_pairs,
                "map_at_end": end["map"],
                "top6_at_end": end["top6"],
                "top6_at_end_is_library_estimate": bool(np.array_equal(traces["top6"][-1], result["library_top"])),
                "converged": bool(verdict.converged),
                "max_rhat": _finite_or_text(verdict.max_rhat),
                "min_ess_bulk": _finite_or_text(verdict.min_ess_bulk),
                "cause": verdict.cause,
                "posterior_mean_penalty": round(result["penalty_mean"], 3),
                "warmup_draws": warmup,
                "warmup_matches_run": result["warmup_matches_run"],
                "seconds": round(result["seconds"], 2),
                "warmup_rerun_seconds": round(result["warmup_rerun_seconds"], 2),
            }
        )
        rates = lambda row: "/".join(f"{row[rate]:.2f}" for rate in RATES)  # noqa: E731
        check = "" if result["warmup_matches_run"] is not False else ", WARNING: warm-up re-run differs from the run"
        print(
            f"run {run + 1}/{options.runs}: MAP TPR/FPR/FNR {rates(end['map'])}, top-6 {rates(end['top6'])}, "
            f"{'converged' if verdict.converged else 'not converged'} (R-hat {verdict.max_rhat:.3f}, "
            f"ESS {verdict.min_ess_bulk:.0f}{': ' + verdict.cause if verdict.cause else ''}), "
            f"{result['seconds']:.1f} s + "
            f"{result['warmup_rerun_seconds']:.1f} s warm-up re-run{check}",
            file=sys.stderr,
            flush=True,
        )
    total_seconds = time.perf_counter() - started_all

    sweeps = np.arange(1, n_sweeps + 1)
    warmup = spec.default_warmup
    figure = Figure(figsize=(11, 4.6), layout="constrained")
    axes = figure.subplots(1, 2, sharey=True)
    for ax, (estimate, label) in zip(axes, ESTIMATES.items(), strict=True):
        for (rate, values), color in zip(curves[estimate].items(), ("tab:green", "tab:red", "tab:blue"), strict=True):
            mean, sd = values.mean(axis=0), values.std(axis=0)
            ax.plot(sweeps, mean, color=color, label=rate.upper())
            ax.fill_between(sweeps, np.clip(mean - sd, 0, 1), np.clip(mean + sd, 0, 1), color=color, alpha=0.15)
        ax.axvline(warmup + 0.5, color="0.5", linestyle="--", linewidth=1, label=f"end of warm-up ({warmup})")
        ax.set_xlabel("gibbs sweep (warm-up included)")
        ax.set_xlim(1, n_sweeps)
        ax.set_title(label, fontsize=10)
        top = ax.secondary_xaxis("top", functions=(lambda x: x * solves / 1000, lambda y: y * 1000 / solves))
        top.set_xlabel("value-iteration solves per chain (thousands)", fontsize=9)
        ax.legend(
            loc="center right",
            title=f"1 sweep = {solves:g} solves per chain\nGrid Walk: 1-2 per step\n(Figure 2: {STEPS} steps, 1 chain)",
        )
    axes[0].set_ylabel("rate")
    axes[0].set_ylim(-0.02, 1.02)
    figure.suptitle(
        f"Default inference (gibbs, {DEFAULT_CHAINS} chains, {warmup} warm-up + {spec.default_samples} sweeps, "
        f"Beta(1, 9)): mean (band: sd) of {options.runs} runs, {N_TRAJECTORIES} demos each",
        fontsize=11,
    )
    png = atomic_write(options.out / "figure2_default.png", lambda temporary: figure.savefig(temporary, dpi=120))

    buffer = io.StringIO(newline="")
    writer = csv.writer(buffer, lineterminator="\n")
    columns = [f"{estimate}_{rate}_{stat}" for estimate in curves for rate in RATES for stat in ("mean", "sd")]
    writer.writerow(["sweep", "phase", *columns])
    for index, sweep in enumerate(sweeps):
        cells = []
        for estimate in curves:
            for rate in RATES:
                values = curves[estimate][rate][:, index]
                defined = not np.isnan(values).any()
                cells += [f"{values.mean():.4f}", f"{values.std():.4f}"] if defined else ["", ""]
        writer.writerow([int(sweep), "warmup" if sweep <= warmup else "kept", *cells])
    csv_path = atomic_write(
        options.out / "figure2_default.csv", lambda temporary: temporary.write_text(buffer.getvalue())
    )

    numbers = {
        "setting": {
            "environment": "paper_gridworld() (8 x 10, slip 0.1, gamma 0.95, 6 constraints, reward -10)",
            "runs": options.runs,
            "trajectories_per_run": N_TRAJECTORIES,
            "beta": BETA,
            "demonstrations": "those of figure2.py without --default (same seed and keys)",
            "sampler": (
                f"gibbs (library defaults), {DEFAULT_CHAINS} chains, {warmup} warm-up + "
                f"{spec.default_samples} kept sweeps, init prior, one run after the other"
            ),
            "priors": "penalty Uniform(-30, 0), constraints Beta(1, 9)",
            "warmup_draws": "MCMC.warmup(collect_warmup=True) on the returned MCMC, same key (the run's own steps)",
            "estimates": ESTIMATES,
            "solves_per_sweep_per_chain": solves,
            "grid_walk_solves_per_step": "1 (Bernoulli(0.5) prior), 2 (Beta prior)",
            "host_devices": 2,
            "cpu_count": os.cpu_count(),
            "seed": options.seed,
        },
        "rates_mean_at_sweep": {
            str(sweep): {
                estimate: {rate: round(float(curves[estimate][rate][:, sweep - 1].mean()), 4) for rate in RATES}
                for estimate in curves
                if not np.isnan(curves[estimate]["tpr"][:, sweep - 1]).any()
            }
            for sweep in default_checkpoints(spec.default_warmup, n_sweeps)
        },
        "rates_per_run_at_end": {
            estimate: {rate: curves[estimate][rate][:, -1].round(4).tolist() for rate in RATES} for estimate in curves
        },
        "converged_runs": sum(run["converged"] for run in runs),
        "runs": runs,
        "total_seconds": round(total_seconds, 2),
    }
    json_path = atomic_write(
        options.out / "figure2_default.json",
        lambda temporary: temporary.write_text(json.dumps(numbers, indent=2) + "\n"),
    )
    at_end = {
        estimate: {rate: round(float(curves[estimate][rate][:, -1].mean()), 4) for rate in RATES} for estimate in curves
    }
    print(json.dumps({f"mean at sweep {n_sweeps}": at_end}, indent=1))
    print(f"Wrote {png}, {csv_path}, {json_path} ({total_seconds:.1f} s, {options.runs} runs one after the other)")
    return numbers


if __name__ == "__main__":
    main()
