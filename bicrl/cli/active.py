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
    The last round's posterior (all its chains), as ``bicrl infer`` writes it, with the
    verdict of its convergence, the queries asked and why the run stopped.

Each round runs ``--chains`` chains of ``--sampler`` (default ``gibbs``; ``gridwalk`` is the
paper's), later rounds each from a draw of its own chain of the round before (after
``--warm-start-warmup`` discarded draws), and prints its convergence verdict (``conv``: yes
or no, with the worst R-hat), which ``rounds.csv`` records in full. ``--queries`` is the most queries:
``--min-information`` and ``--until-confident`` stop sooner.

The expert is simulated from the environment's truth, replayed from a ``queries.csv``
(``--replay``), or a person: ``--expert-file ANSWERS.csv`` (DEMOS.csv's columns) holds their
answers, and with ``--ask`` the command prints each state to demonstrate at and waits for
the file to grow (:mod:`bicrl.active.answer_file`).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from bicrl.active import STRATEGIES
from bicrl.cli.files import check_memory, environment_inputs
from bicrl.cli.options import (
    DEFAULT_CHAINS,
    DEFAULT_SAMPLER,
    INIT_STRATEGIES,
    INIT_WORDS,
    HelpFormatter,
    UsageError,
    add_prior_options,
    check_kernel_options,
    finite_float,
    integer_at_least,
    kernel_default,
    kernel_option_help,
    kernel_settings,
    parse_priors,
    per_kernel,
    seed,
)
from bicrl.cli.report import refuse_non_state_constraints, run_record
from bicrl.samplers.registry import KERNEL_NAMES, setting_defaults
from bicrl.samplers.source_signatures import module_constant

__all__ = ["OUTPUT_FILES", "add_parser", "files", "run"]

OUTPUT_FILES = ("rounds.csv", "queries.csv", "demonstrations.csv", "posterior.nc")
# bicrl.active.answer_file's default, read from its source: importing it would import JAX.
DEFAULT_ASK_TIMEOUT = module_constant("bicrl.active.answer_file", "DEFAULT_ASK_TIMEOUT")
# bicrl.active.loop's default warm-up of warm-started rounds, read from its source for the same reason.
WARM_START_WARMUP = module_constant("bicrl.active.loop", "WARM_START_WARMUP")
# The kernel that runs without warm-up, batched over experiments (the paper's Figure 4).
GRID_WALK = module_constant("bicrl.active.rounds", "GRID_WALK")


def confidence_margin(text: str) -> float:
    """The argparse type of ``--until-confident``: a number in (0, 0.5)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r:.40}") from None
    if not 0.0 < value < 0.5:  # also refuses nan
        raise argparse.ArgumentTypeError(f"must lie in (0, 0.5), got {text!r:.40}")
    return value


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
    active.add_argument(
        "--sampler",
        choices=KERNEL_NAMES,
        default=DEFAULT_SAMPLER,
        help="MCMC kernel of every round (gridwalk is the paper's, run without warm-up)",
    )
    active.add_argument(
        "--steps",
        type=integer_at_least(1),
        default=None,
        help="kept draws per round and chain (default " + kernel_default("default_samples") + ")",
    )
    active.add_argument(
        "--warmup",
        type=integer_at_least(0),
        default=None,
        help="discarded draws per chain of round 0 (default "
        + kernel_default("default_warmup")
        + "; gridwalk takes none)",
    )
    active.add_argument(
        "--warm-start-warmup",
        type=integer_at_least(0),
        default=None,
        metavar="N",
        help=f"discarded draws per chain of the rounds after round 0, which start from the round before's draws "
        f"(default {WARM_START_WARMUP}; not for gridwalk)",
    )
    active.add_argument(
        "--chains",
        type=integer_at_least(1),
        default=DEFAULT_CHAINS,
        help="chains per round, so that each round's R-hat can tell whether they agree",
    )
    active.add_argument(
        "--min-information",
        type=finite_float(positive=False),
        default=None,
        metavar="NATS",
        help="stop once the best query would tell less than this (scored as for --strategy information)",
    )
    active.add_argument(
        "--until-confident",
        type=confidence_margin,
        default=None,
        metavar="EPS",
        help="stop once every state's posterior mean is within EPS of 0 or 1",
    )
    active.add_argument("--beta", type=finite_float(positive=False), default=1.0, help="demonstrator rationality")
    active.add_argument(
        "--expert-beta", type=finite_float(positive=False), default=None, help="simulated expert's (default --beta)"
    )
    active.add_argument(
        "--replay", default=None, metavar="QUERIES.csv", help="answer from a recorded queries.csv instead"
    )
    active.add_argument(
        "--expert-file",
        default=None,
        metavar="ANSWERS.csv",
        help="a person's answers, DEMOS.csv's columns, used by state in file order",
    )
    active.add_argument(
        "--ask", action="store_true", help="print each state to demonstrate at and wait for --expert-file to grow"
    )
    active.add_argument(
        "--ask-timeout",
        type=finite_float(positive=True),
        default=DEFAULT_ASK_TIMEOUT,
        metavar="SECONDS",
        help="with --ask: how long to wait for one query's answers",
    )
    add_prior_options(active)
    active.add_argument(
        "--flip-ratio",
        type=finite_float(positive=True),
        default=None,
        help=kernel_option_help("flip_ratio", "bit flips per penalty move"),
    )
    active.add_argument(
        "--step-size",
        type=finite_float(positive=True),
        default=None,
        help=kernel_option_help("step_size", "sd of the penalty proposal"),
    )
    active.add_argument(
        "--init",
        choices=INIT_STRATEGIES,
        default=None,
        help="start of round 0's chains (default: "
        + per_kernel({name: INIT_WORDS[init] for name, init in setting_defaults("init").items()})
        + ")",
    )


def files(args):
    """``(outputs, inputs)`` of the command (see :mod:`bicrl.cli.files`)."""
    from bicrl.io import NamedPath

    inputs = [*environment_inputs(args.env), NamedPath("--demos", Path(args.demos))]
    if args.replay is not None:
        inputs.append(NamedPath("--replay", Path(args.replay)))
    if args.expert_file is not None:
        inputs.append(NamedPath("--expert-file", Path(args.expert_file)))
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
        f"{'sum var':>7}  {'info':>5}  {'conv (R-hat)':>12}  {'time s':>6}"
    ]
    for index, round_ in enumerate(metrics.round):
        cell = "-" if metrics.queried_state[index] < 0 else ",".join(str(value) for value in cells[index])
        information = "-" if np.isnan(metrics.best_information[index]) else f"{metrics.best_information[index]:.2f}"
        verdict = f"{'yes' if metrics.converged[index] else 'no'} ({metrics.max_rhat[index]:.2f})"
        lines.append(
            f"{int(round_):>5}  {cell:>8}  {int(metrics.n_pairs[index]):>5}  "
            f"{metrics.map_tpr[index]:9.2f} {metrics.map_fpr[index]:5.2f} {metrics.map_fnr[index]:5.2f}  "
            f"{metrics.top_m_tpr[index]:11.2f} {metrics.top_m_fpr[index]:5.2f} {metrics.top_m_fnr[index]:5.2f}  "
            f"{metrics.variance_sum[index]:7.2f}  {information:>5}  {verdict:>12}  {metrics.wall_time[index]:6.2f}"
        )
    return "\n".join(lines)


_STOPPED_BECAUSE = {
    "budget": "asked all --queries",
    "until_confident": "every posterior mean within --until-confident of 0 or 1",
    "min_information": "the best query's information fell below --min-information",
}


def _check_sampler_options(args) -> None:
    """Refuse options that do not apply to ``--sampler``; fill in its draws and warm-up (before JAX is imported)."""
    if args.sampler == GRID_WALK:
        if args.warmup not in (None, 0):
            raise UsageError(f"--warmup: gridwalk runs without warm-up, got {args.warmup}")
        if args.warm_start_warmup is not None:
            raise UsageError("--warm-start-warmup: applies to samplers other than gridwalk")
    check_kernel_options(args)


def _check_expert_options(args) -> None:
    """Refuse expert options that do not go together (before anything is read)."""
    if args.ask and args.expert_file is None:
        raise UsageError("--ask: needs --expert-file, the file the answers are written to")
    if args.expert_file is not None and args.replay is not None:
        raise UsageError("--expert-file: answer from --expert-file or from --replay, not both")


def _check_expert_file(args, environment) -> None:
    """Read and validate ``--expert-file`` before any work; with ``--ask`` it may not exist yet."""
    from bicrl.io import read_demonstrations

    path = Path(args.expert_file)
    if args.ask and not path.exists():
        if not path.parent.is_dir():
            raise UsageError(f"--expert-file: folder {path.parent} does not exist")
        return
    # The same reader the expert uses at every query: errors name the file and the line.
    read_demonstrations(path, environment, allow_no_pairs=args.ask)


def _expert_description(args, expert_beta) -> str:
    if args.replay is not None:
        return f"replay of {args.replay}"
    if args.expert_file is not None:
        return f"answers in {args.expert_file}" + (" (asked with --ask)" if args.ask else "")
    return f"simulated Boltzmann, beta {expert_beta}"


def run(args) -> int:
    """Run ``bicrl active``; return the exit status.

    Raises
    ------
    UsageError
        ``"<file or option>: <what is wrong>"``, before anything is compiled.
    """
    from bicrl.io import read_demonstrations, read_environment, read_queries

    _check_sampler_options(args)
    _check_expert_options(args)
    out = _prepare_out(Path(args.out))
    # The environment's keys are checked before the priors are parsed (that imports NumPyro and JAX).
    environment = read_environment(args.env, demonstrations=args.demos)
    refuse_non_state_constraints(environment, args.env, "active")
    penalty_prior, constraint_prior = parse_priors(args.penalty_prior, args.constraint_prior)
    demonstrations = read_demonstrations(args.demos, environment)
    truth = environment.true_constraints
    if args.replay is not None:
        queries = read_queries(args.replay, environment)
    elif args.expert_file is not None:
        _check_expert_file(args, environment)
    elif truth is None or environment.true_penalty is None:
        missing = "true_constraints" if truth is None else "true_penalty"
        raise UsageError(
            f"{args.env}: {missing}: needed to simulate the expert (add it, or answer with --replay or --expert-file)"
        )
    if not np.any(~np.asarray(environment.mdp.terminal)):
        raise UsageError(f"{args.env}: every state is terminal, there is no state to query")
    # As infer's: a round's draws of S bits and a few float32 scalars, with copies for the verdict and the file.
    n_states = environment.mdp.n_states
    check_memory(
        "--steps",
        f"{args.steps} draws x {args.chains} chain(s) x {n_states} states",
        3 * 4 * args.steps * args.chains * (n_states + 4),
    )

    import numpyro  # noqa: F401  # before arviz (see the project's API notes)

    from bicrl.active import (
        active_learning,
        answer_file_expert,
        boltzmann_expert,
        final_posterior_datatree,
        replay_expert,
    )
    from bicrl.cli.report import judge_convergence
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
    from bicrl.samplers.registry import recorded_settings
    from bicrl.samplers.run_settings import make_run_settings

    expert_beta = args.beta if args.expert_beta is None else args.expert_beta
    if args.replay is not None:
        expert = replay_expert(queries)
    elif args.expert_file is not None:
        expert = answer_file_expert(args.expert_file, environment, ask=args.ask, timeout=args.ask_timeout)
    else:
        expert = boltzmann_expert(environment.mdp, truth, environment.true_penalty, expert_beta)
    out.mkdir(exist_ok=True)
    if not os.access(out, os.W_OK | os.X_OK):
        raise UsageError(f"--out: folder {out} is not writable")

    problem = make_problem(
        environment.mdp, demonstrations, beta=args.beta, penalty_prior=penalty_prior, constraint_prior=constraint_prior
    )
    # The warm-up is round 0's: later rounds go on from a draw of each chain of the round before.
    run_settings = make_run_settings(
        num_samples=args.steps, num_warmup=args.warmup, num_chains=args.chains, seed=args.seed
    )
    warm_start_warmup = None
    if args.sampler != GRID_WALK:
        warm_start_warmup = WARM_START_WARMUP if args.warm_start_warmup is None else args.warm_start_warmup
    n_true = "?" if truth is None else int(np.sum(truth))
    warmups = "" if warm_start_warmup is None else f" ({args.warmup} warm-up in round 0, {warm_start_warmup} after)"
    print(
        f"Active learning ({args.strategy}): at most {args.queries} queries x {args.per_query} pairs, "
        f"{args.chains} {args.sampler} chain(s) x {args.steps} draws per round{warmups}, seed {args.seed}; "
        f"top-m with m = {n_true}",
        flush=True,  # before --ask's first request
    )
    settings = kernel_settings(args.sampler, args)
    started = time.perf_counter()
    result = active_learning(
        problem,
        expert,
        run_settings,
        n_queries=args.queries,
        pairs_per_query=args.per_query,
        strategy=args.strategy,
        true_constraints=truth,
        min_information=args.min_information,
        until_confident=args.until_confident,
        sampler=args.sampler,
        warm_start_warmup=warm_start_warmup,
        **settings,
    )
    elapsed = time.perf_counter() - started
    settings = {
        **recorded_settings(args.sampler, settings),
        **({} if warm_start_warmup is None else {"warm_start_warmup": warm_start_warmup}),
        **run_record(run_settings, args.beta, args.penalty_prior, args.constraint_prior),
    }
    stopping = {
        name: value
        for name, value in (("min_information", args.min_information), ("until_confident", args.until_confident))
        if value is not None  # netCDF has no None
    }
    extra = {
        "command": "bicrl active",
        "environment": str(args.env),
        "demonstrations": str(args.demos),
        "strategy": args.strategy,
        "queries": args.queries,
        "per_query": args.per_query,
        "queries_asked": result.n_queries_asked,
        "stop_reason": result.stop_reason,
        **stopping,
        "expert": _expert_description(args, expert_beta),
    }
    attrs = posterior_attributes(
        sampler=args.sampler,
        settings=settings,
        seed=args.seed,
        grid_shape=environment.grid_shape,
        n_states=environment.mdp.n_states,
        extra=extra,
    )
    tree = final_posterior_datatree(result, environment.grid_shape, attrs)
    verdict_text = judge_convergence(tree, str(out / "posterior.nc"))
    writers = {
        "rounds.csv": text_writer(rounds_text(result.metrics, environment)),
        "queries.csv": text_writer(queries_text(result.queries, environment)),
        "demonstrations.csv": text_writer(demonstrations_text(result.demonstrations, environment)),
        "posterior.nc": posterior_writer(tree),
    }
    atomic_write_all([(out / name, writers[name]) for name in OUTPUT_FILES])

    print(_format_rounds(result.metrics, environment))
    print(
        f"Stopped after {result.n_queries_asked} of at most {args.queries} queries: "
        f"{_STOPPED_BECAUSE[result.stop_reason]}"
    )
    print(f"Last round: {verdict_text}")
    print(f"Wall time: {elapsed:.2f} s (compilation included)")
    print(f"Wrote {', '.join(str(out / name) for name in OUTPUT_FILES)}")
    return 0
