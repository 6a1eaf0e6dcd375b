"""``bicrl demo``: the paper's Figure 1 run, end to end, beside the paper's own Grid Walk."""

from __future__ import annotations

import os
import time
from pathlib import Path

from bicrl.cli.options import (
    DEFAULT_CHAINS,
    DEFAULT_CONSTRAINT_PRIOR,
    DEFAULT_PENALTY_PRIOR,
    DEFAULT_SAMPLER,
    PAPER_CONSTRAINT_PRIOR,
    PAPER_FLIP_RATIO,
    PAPER_STEP_SIZE,
    HelpFormatter,
    UsageError,
    parse_priors,
    seed,
)
from bicrl.cli.report import judge_convergence, posterior_tree, report, run_record

__all__ = ["OUTPUT_FILES", "add_parser", "files", "run"]

# The paper's Figure 1 run (Section 4.1).
DEMO_TRAJECTORIES = 40
DEMO_BETA = 1.0
# The paper's Grid Walk beside the default gets as many likelihood evaluations per chain, at most this many steps.
DEMO_PAPER_MAX_STEPS = 40_000

OUTPUT_FILES = ("posterior.nc", "summary.csv", "figure1.png")
"""What ``bicrl demo`` writes into ``--out DIR``, all-or-nothing."""


def add_parser(commands) -> None:
    """Add ``demo`` to the sub-parsers ``commands``."""
    demo = commands.add_parser("demo", help="the paper's Figure 1 run, end to end", formatter_class=HelpFormatter)
    demo.add_argument("--out", default="bicrl-demo", metavar="DIR", help="output folder")
    demo.add_argument("--seed", type=seed, default=0, help="seed of the demonstrations and the sampler")


def files(args):
    """``(outputs, inputs)`` of the command (see :mod:`bicrl.cli.files`)."""
    from bicrl.io import NamedPath

    return [NamedPath("--out", Path(args.out) / name) for name in OUTPUT_FILES], []


def run(args) -> int:
    """Run ``bicrl demo``; return the exit status."""
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out: {out} exists and is not a directory")
    started = time.perf_counter()

    import jax
    import numpyro  # noqa: F401  # before arviz (see the project's API notes)

    from bicrl.analysis.convergence import convergence, format_convergence
    from bicrl.analysis.plots import figure1
    from bicrl.analysis.summary import posterior_mean_constraints, state_vector, summary_table
    from bicrl.io import atomic_write_all, posterior_writer
    from bicrl.model.demonstrations import simulate_boltzmann_demonstrations
    from bicrl.model.gridworld import paper_gridworld
    from bicrl.model.problem import make_problem
    from bicrl.samplers.registry import kernel_run_settings, log_likelihood_evaluations, recorded_settings, run_sampler
    from bicrl.samplers.run_settings import make_run_settings

    out.mkdir(parents=True, exist_ok=True)
    if not os.access(out, os.W_OK | os.X_OK):
        raise UsageError(f"--out: folder {out} is not writable")
    environment = paper_gridworld()
    demonstrations = simulate_boltzmann_demonstrations(
        jax.random.key(args.seed),
        environment.mdp,
        environment.true_constraints.astype(int),
        environment.true_penalty,
        DEMO_BETA,
        DEMO_TRAJECTORIES,
        environment.start_states,
    )
    penalty_prior, constraint_prior = parse_priors(DEFAULT_PENALTY_PRIOR, DEFAULT_CONSTRAINT_PRIOR)
    print(
        f"BICRL demo (paper Figure 1): 8 x 10 gridworld, {DEMO_TRAJECTORIES} trajectories "
        f"({demonstrations.n_pairs} pairs), seed {args.seed}"
    )
    problem = make_problem(
        environment.mdp, demonstrations, beta=DEMO_BETA, penalty_prior=penalty_prior, constraint_prior=constraint_prior
    )
    # The default sampler's own draws and warm-up (the registry's).
    run_settings = kernel_run_settings(DEFAULT_SAMPLER, make_run_settings(num_chains=DEFAULT_CHAINS, seed=args.seed))
    print(
        f"Sampling: {DEFAULT_SAMPLER}, {DEFAULT_CHAINS} chains x ({run_settings.num_warmup} warm-up + "
        f"{run_settings.num_samples}) sweeps, constraint prior {DEFAULT_CONSTRAINT_PRIOR} (compiling first)...",
        flush=True,
    )
    sampling_started = time.perf_counter()
    mcmc = run_sampler(DEFAULT_SAMPLER, problem, run_settings)
    mcmc.get_samples()["penalty"].block_until_ready()
    sampling_time = time.perf_counter() - sampling_started

    settings = {
        **recorded_settings(DEFAULT_SAMPLER, {}),
        **run_record(run_settings, DEMO_BETA, DEFAULT_PENALTY_PRIOR, DEFAULT_CONSTRAINT_PRIOR),
    }
    extra = {
        "command": "bicrl demo",
        "environment": "paper_gridworld()",
        "demonstrations": f"{DEMO_TRAJECTORIES} simulated Boltzmann trajectories, beta {DEMO_BETA}",
    }
    tree = posterior_tree(mcmc, environment, DEFAULT_SAMPLER, settings, args.seed, extra, demonstrations)
    verdict_text = judge_convergence(tree, str(out / "posterior.nc"))
    print()
    print(report(tree, environment.grid_shape, environment.true_constraints))
    print()
    print(verdict_text)
    print(f"({sampling_time:.2f} s sampling, compilation included)")

    # The paper's sampler and prior, given as many likelihood evaluations per chain (capped).
    evaluations = log_likelihood_evaluations(DEFAULT_SAMPLER, environment.mdp.n_states, {}, beta_prior=True) * (
        run_settings.num_samples + run_settings.num_warmup
    )
    paper_steps = int(min(evaluations, DEMO_PAPER_MAX_STEPS))
    print()
    print(
        f"For comparison, the paper's Grid Walk (flip ratio {PAPER_FLIP_RATIO:g}, step {PAPER_STEP_SIZE:g}, "
        f"prior {PAPER_CONSTRAINT_PRIOR}, all bits off at the start), {DEFAULT_CHAINS} chains x {paper_steps} steps:",
        flush=True,
    )
    paper_started = time.perf_counter()
    # The same problem with the paper's prior (validated by parse_priors).
    paper_problem = problem._replace(constraint_prior=parse_priors(DEFAULT_PENALTY_PRIOR, PAPER_CONSTRAINT_PRIOR)[1])
    paper_mcmc = run_sampler(
        "gridwalk",
        paper_problem,
        run_settings._replace(num_samples=paper_steps, num_warmup=None),
        flip_ratio=PAPER_FLIP_RATIO,
        step_size=PAPER_STEP_SIZE,
    )
    paper_mcmc.get_samples()["penalty"].block_until_ready()
    paper_time = time.perf_counter() - paper_started
    paper_tree = posterior_tree(paper_mcmc, environment, "gridwalk", {}, args.seed, {})
    paper_verdict = convergence(paper_tree)
    paper_penalty = float(paper_tree["posterior"]["penalty"].mean())
    print(
        f"  E[penalty] {paper_penalty:.2f} (default sampler: {float(tree['posterior']['penalty'].mean()):.2f}); "
        f"{format_convergence(paper_verdict).splitlines()[0]}"
    )
    print(f"  verdict: {'converged' if paper_verdict.converged else 'NOT converged: ' + paper_verdict.cause}")
    print(f"  ({paper_time:.2f} s sampling, compilation included)")

    figure = figure1(state_vector(posterior_mean_constraints(tree)), environment, demonstrations)
    table = summary_table(tree)
    writers = (posterior_writer(tree), table.to_csv, lambda temporary: figure.savefig(temporary, dpi=150))
    atomic_write_all([(out / name, write) for name, write in zip(OUTPUT_FILES, writers, strict=True)])
    print()
    total_time = time.perf_counter() - started
    print(f"Wall time: {total_time:.2f} s total")
    print(f"Wrote {out / 'posterior.nc'}, {out / 'summary.csv'}, {out / 'figure1.png'}")
    return 0
