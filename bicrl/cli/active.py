"""``bicrl active``: active constraint learning (Algorithm 2, :mod:`bicrl.active`) from the command line.

Files written into ``--out DIR``, all-or-nothing (:func:`bicrl.io.atomic_write_all`) and
only once every round has run, so a failed or interrupted run leaves earlier outputs as
they were:

``rounds.csv``, ``queries.csv``
    The rounds' metrics and the expert's answers (:mod:`bicrl.io.queries`); ``--replay``
    reads a ``queries.csv`` back.
``demonstrations.csv``
    The initial pairs followed by the queried ones (query round ``q`` as trajectory
    ``max(initial ids) + q``), in DEMOS.csv format: ``bicrl infer`` replays the last round.
``posterior.nc``
    The last round's posterior, as ``bicrl infer`` writes it.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from bicrl.active import STRATEGIES
from bicrl.cli.files import environment_inputs
from bicrl.cli.options import (
    PAPER_FLIP_RATIO,
    PAPER_STEP_SIZE,
    HelpFormatter,
    UsageError,
    add_prior_options,
    finite_float,
    integer_at_least,
    parse_priors,
    seed,
)
from bicrl.cli.report import run_record

__all__ = ["OUTPUT_FILES", "add_parser", "files", "run"]

OUTPUT_FILES = ("rounds.csv", "queries.csv", "demonstrations.csv", "posterior.nc")


def add_parser(commands) -> None:
    """Add ``active`` to the sub-parsers ``commands``."""
    active = commands.add_parser(
        "active", help="active constraint learning: query the expert where unsure", formatter_class=HelpFormatter
    )
    active.add_argument("--env", required=True, metavar="ENV.json", help="its true constraints simulate the expert")
    active.add_argument("--demos", required=True, metavar="DEMOS.csv", help="the initial demonstrations")
    active.add_argument("--queries", type=integer_at_least(0), required=True, metavar="M_Q", help="queries")
    active.add_argument("--per-query", type=integer_at_least(1), required=True, metavar="M_D", help="pairs a query")
    active.add_argument(
        "--strategy",
        choices=STRATEGIES,
        default=STRATEGIES[0],
        help="which state to ask: the most informative answers, the largest variance (the paper's), or at random",
    )
    active.add_argument("--out", required=True, metavar="DIR", help="output folder (rounds, queries, posterior)")
    active.add_argument("--seed", type=seed, default=0, help="seed of the sampler, ties and the expert")
    active.add_argument("--steps", type=integer_at_least(1), default=4000, help="Grid-Walk steps per round")
    active.add_argument("--beta", type=finite_float(positive=False), default=1.0, help="demonstrator rationality")
    active.add_argument(
        "--expert-beta", type=finite_float(positive=False), default=None, help="simulated expert's (default --beta)"
    )
    active.add_argument(
        "--replay", default=None, metavar="QUERIES.csv", help="answer from a recorded queries.csv instead"
    )
    add_prior_options(active)
    active.add_argument(
        "--flip-ratio", type=finite_float(positive=True), default=PAPER_FLIP_RATIO, help="bit flips per penalty move"
    )
    active.add_argument(
        "--step-size", type=finite_float(positive=True), default=PAPER_STEP_SIZE, help="sd of the penalty proposal"
    )
    active.add_argument("--init", choices=("all_off", "prior"), default="all_off", help="start of round 0")


def files(args):
    """``(outputs, inputs)`` of the command (see :mod:`bicrl.cli.files`)."""
    from bicrl.io import NamedPath

    inputs = [*environment_inputs(args.env), NamedPath("--demos", Path(args.demos))]
    if args.replay is not None:
        inputs.append(NamedPath("--replay", Path(args.replay)))
    return [NamedPath("--out", Path(args.out) / name) for name in OUTPUT_FILES], inputs


def _prepare_out(out: Path) -> Path:
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out: {out} exists and is not a directory")
    if not out.exists() and not out.parent.is_dir():
        raise UsageError(f"--out: folder {out.parent} does not exist")
    return out


def _format_rounds(metrics, environment) -> str:
    from bicrl.io.queries import state_columns

    names, cells = state_columns(metrics.queried_state, environment)
    lines = [
        f"{'round':>5}  {'queried':>8}  {'pairs':>5}   MAP: TPR   FPR   FNR   top-m: TPR   FPR   FNR  "
        f"{'sum var':>7}  {'time s':>6}"
    ]
    for index, round_ in enumerate(metrics.round):
        cell = "-" if metrics.queried_state[index] < 0 else ",".join(str(value) for value in cells[index])
        lines.append(
            f"{int(round_):>5}  {cell:>8}  {int(metrics.n_pairs[index]):>5}  "
            f"{metrics.map_tpr[index]:9.2f} {metrics.map_fpr[index]:5.2f} {metrics.map_fnr[index]:5.2f}  "
            f"{metrics.top_m_tpr[index]:11.2f} {metrics.top_m_fpr[index]:5.2f} {metrics.top_m_fnr[index]:5.2f}  "
            f"{metrics.variance_sum[index]:7.2f}  {metrics.wall_time[index]:6.2f}"
        )
    return "\n".join(lines)


def run(args) -> int:
    """Run ``bicrl active``; return the exit status.

    Raises
    ------
    UsageError
        ``"<file or option>: <what is wrong>"``, before anything is compiled.
    """
    from bicrl.io import read_demonstrations, read_environment, read_queries

    penalty_prior, constraint_prior = parse_priors(args.penalty_prior, args.constraint_prior)
    out = _prepare_out(Path(args.out))
    environment = read_environment(args.env)
    demonstrations = read_demonstrations(args.demos, environment)
    truth = environment.true_constraints
    if args.replay is not None:
        queries = read_queries(args.replay, environment)
    elif truth is None or environment.true_penalty is None:
        missing = "true_constraints" if truth is None else "true_penalty"
        raise UsageError(f"{args.env}: {missing}: needed to simulate the expert (add it, or answer with --replay)")
    if not np.any(~np.asarray(environment.mdp.terminal)):
        raise UsageError(f"{args.env}: every state is terminal, there is no state to query")

    import numpyro  # noqa: F401  # before arviz (see the project's API notes)

    from bicrl.active import active_learning, boltzmann_expert, final_posterior_datatree, replay_expert
    from bicrl.io import (
        atomic_write_all,
        demonstrations_text,
        posterior_attributes,
        posterior_writer,
        queries_text,
        rounds_text,
        text_writer,
    )
    from bicrl.model.problem import make_problem
    from bicrl.samplers.run_settings import make_run_settings

    expert_beta = args.beta if args.expert_beta is None else args.expert_beta
    if args.replay is not None:
        expert = replay_expert(queries)
    else:
        expert = boltzmann_expert(environment.mdp, truth, environment.true_penalty, expert_beta)
    out.mkdir(exist_ok=True)
    if not os.access(out, os.W_OK | os.X_OK):
        raise UsageError(f"--out: folder {out} is not writable")

    problem = make_problem(
        environment.mdp, demonstrations, beta=args.beta, penalty_prior=penalty_prior, constraint_prior=constraint_prior
    )
    # One Grid-Walk chain per round, no warm-up (Algorithm 2).
    run_settings = make_run_settings(num_samples=args.steps, num_warmup=0, num_chains=1, seed=args.seed)
    started = time.perf_counter()
    result = active_learning(
        problem,
        expert,
        run_settings,
        n_queries=args.queries,
        pairs_per_query=args.per_query,
        strategy=args.strategy,
        true_constraints=truth,
        flip_ratio=args.flip_ratio,
        step_size=args.step_size,
        init=args.init,
    )
    elapsed = time.perf_counter() - started
    settings = {
        "flip_ratio": args.flip_ratio,
        "step_size": args.step_size,
        "init": args.init,
        **run_record(run_settings, args.beta, args.penalty_prior, args.constraint_prior),
    }
    extra = {
        "command": "bicrl active",
        "environment": str(args.env),
        "demonstrations": str(args.demos),
        "strategy": args.strategy,
        "queries": args.queries,
        "per_query": args.per_query,
        "expert": f"replay of {args.replay}" if args.replay is not None else f"simulated Boltzmann, beta {expert_beta}",
    }
    attrs = posterior_attributes(
        sampler="gridwalk",
        settings=settings,
        seed=args.seed,
        grid_shape=environment.grid_shape,
        n_states=environment.mdp.n_states,
        extra=extra,
    )
    tree = final_posterior_datatree(result, environment.grid_shape, attrs)
    writers = {
        "rounds.csv": text_writer(rounds_text(result.metrics, environment)),
        "queries.csv": text_writer(queries_text(result.queries, environment)),
        "demonstrations.csv": text_writer(demonstrations_text(result.demonstrations, environment)),
        "posterior.nc": posterior_writer(tree),
    }
    atomic_write_all([(out / name, writers[name]) for name in OUTPUT_FILES])

    n_true = "?" if truth is None else int(np.sum(truth))
    print(
        f"Active learning ({args.strategy}): {args.queries} queries x {args.per_query} pairs, "
        f"Grid Walk {args.steps} steps per round, seed {args.seed}; top-m with m = {n_true}"
    )
    print(_format_rounds(result.metrics, environment))
    print(f"Wall time: {elapsed:.2f} s (compilation included)")
    print(f"Wrote {', '.join(str(out / name) for name in OUTPUT_FILES)}")
    return 0
