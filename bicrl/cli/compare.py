"""``bicrl compare``: every sampler kernel on one problem (:mod:`bicrl.compare`), as a Markdown table and a CSV."""

from __future__ import annotations

from pathlib import Path

from bicrl.cli.files import check_output_file, environment_inputs
from bicrl.cli.options import (
    INIT_STRATEGIES,
    HelpFormatter,
    UsageError,
    add_prior_options,
    finite_float,
    integer_at_least,
    parse_priors,
    sampler_list,
    seed,
)
from bicrl.cli.report import refuse_non_state_constraints
from bicrl.samplers.registry import KERNEL_NAMES

__all__ = ["EXACT_MAX_STATES", "add_parser", "files", "run"]

EXACT_MAX_STATES = 10
"""``bicrl compare`` enumerates the exact posterior up to this many states (2^S solves per penalty node)."""


def add_parser(commands) -> None:
    """Add ``compare`` to the sub-parsers ``commands``."""
    compare = commands.add_parser(
        "compare",
        help="run every sampler kernel on one problem: speed, ESS, R-hat, accuracy",
        formatter_class=HelpFormatter,
    )
    compare.add_argument("--env", required=True, metavar="ENV.json", help="the environment")
    compare.add_argument("--demos", required=True, metavar="DEMOS.csv", help="the demonstrations")
    compare.add_argument(
        "--out", default=None, metavar="TABLE.md", help="write the Markdown table here and a CSV beside it (TABLE.csv)"
    )
    compare.add_argument(
        "--samplers", type=sampler_list, default=KERNEL_NAMES, metavar="A,B", help="which kernels (default all)"
    )
    compare.add_argument("--steps", type=integer_at_least(10), default=1000, help="kept draws per chain")
    compare.add_argument(
        "--warmup", type=integer_at_least(0), default=None, help="discarded draws per chain (default: as infer)"
    )
    compare.add_argument("--chains", type=integer_at_least(2), default=4, help="chains (R-hat needs several)")
    compare.add_argument("--seed", type=seed, default=0, help="seed of jax.random.key (the same starts for all)")
    compare.add_argument("--beta", type=finite_float(positive=False), default=1.0, help="demonstrator rationality")
    add_prior_options(compare)
    compare.add_argument("--init", choices=INIT_STRATEGIES, default="prior", help="start of each chain")


def files(args):
    """``(outputs, inputs)`` of the command (see :mod:`bicrl.cli.files`)."""
    from bicrl.io import NamedPath

    inputs = [*environment_inputs(args.env), NamedPath("--demos", Path(args.demos))]
    if args.out is None:
        return [], inputs
    out = Path(args.out)
    return [
        NamedPath("--out", out),
        NamedPath("--out", out.with_suffix(".csv"), f"the CSV written beside {out}"),
    ], inputs


def _exact_in_float64(env_path, demos_path, beta, penalty_prior, constraint_prior):
    """The exact posterior of a small problem, re-read and enumerated in float64."""
    import jax

    from bicrl.analysis.exact import exact_posterior
    from bicrl.io import read_demonstrations, read_environment

    with jax.enable_x64(True):
        environment = read_environment(env_path)
        refuse_non_state_constraints(environment, env_path, "compare")
        demonstrations = read_demonstrations(demos_path, environment)
        return exact_posterior(
            environment.mdp,
            demonstrations,
            beta=beta,
            penalty_prior=penalty_prior,
            constraint_prior=constraint_prior,
        )


def run(args) -> int:
    """Run ``bicrl compare``: print the table (and write it with ``--out``); return the exit status."""
    if args.out is not None:
        out = check_output_file(Path(args.out), "--out")
        if out.suffix == ".csv":
            raise UsageError(f"--out: name the Markdown table (TABLE.md); its CSV is written beside it, got {out}")
    from bicrl.io import atomic_write_all, read_demonstrations, read_environment, text_writer

    # The environment's keys are checked before the priors are parsed (that imports NumPyro and JAX).
    environment = read_environment(args.env, demonstrations=args.demos)
    refuse_non_state_constraints(environment, args.env, "compare")
    penalty_prior, constraint_prior = parse_priors(args.penalty_prior, args.constraint_prior)
    import numpyro  # noqa: F401  # before arviz (see the project's API notes)

    from bicrl.compare import compare_kernels, csv_text, markdown_table
    from bicrl.model.problem import make_problem
    from bicrl.samplers.run_settings import make_run_settings

    demonstrations = read_demonstrations(args.demos, environment)
    problem = make_problem(
        environment.mdp, demonstrations, beta=args.beta, penalty_prior=penalty_prior, constraint_prior=constraint_prior
    )
    run_settings = make_run_settings(
        num_samples=args.steps, num_warmup=args.warmup, num_chains=args.chains, seed=args.seed
    )
    n_states = environment.mdp.n_states
    exact = None
    if n_states <= EXACT_MAX_STATES:
        exact = _exact_in_float64(args.env, args.demos, args.beta, penalty_prior, constraint_prior)
    truth = environment.true_constraints

    def report(row):
        print(f"  {row.sampler}: {row.wall_s:.1f} s, min ESS {row.min_ess_constraints:.0f}", flush=True)

    print(
        f"Comparing {', '.join(args.samplers)} on {args.env} ({n_states} states, {demonstrations.n_pairs} pairs): "
        f"{args.chains} chains x {args.steps} draws from {args.init} starts, seed {args.seed}"
    )
    rows = compare_kernels(
        problem,
        run_settings,
        samplers=args.samplers,
        init=args.init,
        exact=exact,
        truth=truth,
        grid_shape=environment.grid_shape,
        progress=report,
    )
    table = markdown_table(rows)
    notes = []
    if exact is None:
        notes.append(f"no exact posterior (more than {EXACT_MAX_STATES} states): accuracy columns empty")
    if truth is None:
        notes.append("no true_constraints in the environment: TPR/FPR columns empty")
    print()
    print(table, end="")
    for note in notes:
        print(f"({note})")
    if args.out is not None:
        out = Path(args.out)
        csv_path = out.with_suffix(".csv")
        # Both or neither: a failed CSV must not leave a new table beside an old CSV.
        atomic_write_all([(out, text_writer(table)), (csv_path, text_writer(csv_text(rows)))])
        print(f"Wrote {out} and {csv_path}")
    return 0
