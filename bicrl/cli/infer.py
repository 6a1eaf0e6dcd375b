"""``bicrl infer``: sample the posterior over constraints and penalty into POSTERIOR.nc, with checkpoints.

The sampler is any kernel of :mod:`bicrl.samplers.registry`; the kernel options given
must apply to it (:func:`bicrl.cli.options.check_kernel_options`). One writer per output
(:mod:`bicrl.io.output_lock`); Ctrl-C or SIGTERM writes what has been drawn and a
checkpoint that ``--resume`` continues (:mod:`bicrl.checkpoint`).
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

from bicrl import __version__
from bicrl.cli.files import check_memory, check_output_file, environment_inputs
from bicrl.cli.options import (
    DEFAULT_CHAINS,
    DEFAULT_CONSTRAINT_PRIOR,
    DEFAULT_PENALTY_PRIOR,
    DEFAULT_PENALTY_SPREAD_PRIOR,
    DEFAULT_SAMPLER,
    INIT_STRATEGIES,
    INIT_WORDS,
    TASK_PENALTIES,
    HelpFormatter,
    UsageError,
    add_prior_options,
    check_kernel_options,
    finite_float,
    fraction,
    integer_at_least,
    kernel_default,
    kernel_option_help,
    kernel_settings,
    parse_penalty_spread_prior,
    parse_priors,
    parse_rationality_prior,
    parse_rationality_scale_prior,
    per_kernel,
    probability,
    seed,
    temperature_ladder,
)
from bicrl.cli.report import judge_convergence, posterior_tree, run_record
from bicrl.cli.task_inputs import check_task_options, task_files, task_pair
from bicrl.cli.termination import exit_status_of
from bicrl.samplers.registry import KERNEL_NAMES, KERNELS, kernels_with, setting_defaults

# The rationality without --beta or --beta-prior.
DEFAULT_BETA = 1.0
# The point-mass defaults of --positions (recorded trajectories), where --beta / --constraint-prior are not
# given. Why (measured on the shipped human data, README "Your own trajectories"): people and robots steer
# deliberately, step after step, towards a goal they can see, more consistently than beta 1 says (beta 1
# leaves the chains in dense layouts, the obstacle barely above the walked cells). Not the authors' beta 10:
# at beta 10 (and 5) the posterior has modes a few bits apart (penalty -2.8 with about 14 bits on, -1.9 with
# about 20), each as heavy as the other, that no chain crosses (R-hat 2.6 on seed 0); at beta 3 the chains
# move between them, with the same contrast between the obstacle and the walked cells. A recorded obstacle
# is a small share of the states the data span, and that share is
# fixed (Bernoulli), not learnt: under Beta(1, 19), of the same mean 0.05, a learnt share of 0.65 lets a chain
# settle in a dense "bonus" layout (every walked state on, penalty -0.5, above the living reward), which the
# warm-up restarts did not free (1 chain of 4, seed 0); under Bernoulli(0.05) each bit on costs 2.9 nats.
POSITIONS_BETA = 3.0
POSITIONS_CONSTRAINT_PRIOR = "Bernoulli(0.05)"
# gibbs's penalty moves with --positions. Why: at a high beta the penalty's conditional is narrower than a cell of
# the default grid (16 cells over a span of 30, 1.9 wide), and can have spikes narrower still: the independence
# draws within a cell are then mostly refused and a chain's penalty sticks, and every bit whose conditional moves
# with the penalty inherits its R-hat. A finer grid, and random-walk steps of about the conditional's width
# beside it, let the penalty move (measured in benchmarks/README.md, "Recorded positions").
POSITIONS_GIBBS_SETTINGS = {"grid_size": 64, "walk_moves": 4, "walk_step_size": 0.25}
# gibbs's kept sweeps with --positions (instead of its 1000): the bits of a sparse real data set mix slowly
# enough that on the human data a walked state beside the obstacle flips about once in 70 sweeps, and 2000 or
# 6000 sweeps left the smallest ESS at 122 or 344, below the verdict's 400 (benchmarks/README.md, "Recorded
# positions, ninth session").
POSITIONS_GIBBS_STEPS = 8000
KERNELS_WITH_LATENT_BETA = kernels_with("latent_rationality")

__all__ = ["MAX_CHECKPOINTS_PER_RUN", "add_parser", "files", "run", "run_identity"]

# Every checkpoint rewrites all draws so far, so that N checkpoints of a run cost ~N/2 full writes
# (benchmarks/README.md).
MAX_CHECKPOINTS_PER_RUN = 100


def add_parser(commands) -> None:
    """Add ``infer`` to the sub-parsers ``commands``."""
    infer = commands.add_parser(
        "infer", help="sample the posterior over constraints and penalty", formatter_class=HelpFormatter
    )
    infer.add_argument("--env", default=None, metavar="ENV.json", help="the environment (required, except with --task)")
    data = infer.add_mutually_exclusive_group(required=True)
    data.add_argument("--demos", metavar="DEMOS.csv", help="the demonstrations (state-action pairs)")
    data.add_argument(
        "--task",
        action="append",
        type=task_pair,
        metavar="ENV.json:DEMOS.csv",
        help="instead of --env and --demos, one of several tasks (repeat it): the tasks share the constraint bits "
        "and the penalty, by state (the same grid or state count, e.g. other goals) or by feature (every ENV.json "
        'constraint_on "feature", the same feature names); the posterior has the bits of one task\'s layout',
    )
    infer.add_argument(
        "--task-penalties",
        choices=TASK_PENALTIES,
        default=None,
        help="with two or more --task: 'shared' (the default) one penalty for every task; 'hierarchical' one per task "
        "(the posterior's penalty has a task dim), given a shared location (prior --penalty-prior) and spread "
        f"(--penalty-spread-prior) each a TruncatedNormal(location, spread, high=0); sampler "
        f"{' or '.join(kernels_with('task_penalties'))} only",
    )
    infer.add_argument(
        "--penalty-spread-prior",
        default=None,
        metavar="DIST",
        help=f"with --task-penalties hierarchical: the prior of the tasks' penalty spread (positive support; default "
        f"{DEFAULT_PENALTY_SPREAD_PRIOR!r})",
    )
    data.add_argument(
        "--positions",
        nargs="+",
        metavar="'DIR/*.csv'",
        help="continuous trajectories instead of --demos (pointmass ENV.json only): CSV files or quoted globs, "
        "one trajectory a file, rows x,y (inside ENV.json's bounds where set), optional header x,y. Each "
        "position maps to its nearest grid state; each step to the action whose successor lies nearest the next "
        "position, among the actions that "
        "leave the cell (a step longer than the fastest action gives that one best action; a step within one "
        "cell gives no pair); a trajectory ends at its first goal state. The bounds, the grid (n_grid) and the "
        "speeds that ENV.json does not set are chosen from the data (bounds: the positions' extent plus one median "
        "step, made square; spacing ~ the median step; speeds its multiples up to the 95th-percentile step; the "
        "choice is printed and kept in the posterior's attributes). Without --beta and --constraint-prior, "
        f"recorded positions get the point-mass defaults beta {POSITIONS_BETA:g}, {POSITIONS_CONSTRAINT_PRIOR} and a "
        "penalty below the living reward, the goal states never constrained, longer gibbs runs (noted on stderr "
        "and in the posterior)",
    )
    infer.add_argument("--out", required=True, metavar="POSTERIOR.nc", help="output file (ArviZ DataTree, netCDF)")
    infer.add_argument(
        "--sampler",
        choices=KERNEL_NAMES,
        default=DEFAULT_SAMPLER,
        help="MCMC kernel (compare them with bicrl compare; gridwalk is the paper's)",
    )
    infer.add_argument(
        "--steps",
        type=integer_at_least(1),
        default=None,
        help="kept draws per chain (default " + kernel_default("default_samples") + ")",
    )
    infer.add_argument(
        "--warmup",
        type=integer_at_least(0),
        default=None,
        help="discarded draws per chain (default " + kernel_default("default_warmup") + ")",
    )
    infer.add_argument(
        "--chains",
        type=integer_at_least(1),
        default=DEFAULT_CHAINS,
        help="chains, started apart so that R-hat can tell whether they agree: batched by the kernel "
        f"({', '.join(name for name, spec in KERNELS.items() if spec.vectorized)}) or under jax.vmap "
        f"({', '.join(name for name, spec in KERNELS.items() if not spec.vectorized)})",
    )
    infer.add_argument("--seed", type=seed, default=0, help="seed of jax.random.key")
    rationality = infer.add_mutually_exclusive_group()
    rationality.add_argument(
        "--beta",
        type=finite_float(positive=False),
        default=None,
        help=f"demonstrator rationality, fixed (default {DEFAULT_BETA:g}; {POSITIONS_BETA:g} with --positions)",
    )
    rationality.add_argument(
        "--beta-prior",
        default=None,
        metavar="DIST",
        help="learn the rationality instead: a numpyro distribution with positive support, e.g. 'LogNormal(0, 1)' "
        f"(the posterior's variable beta; sampler {' or '.join(KERNELS_WITH_LATENT_BETA)}); with a demonstrator "
        "column in DEMOS.csv, one beta per demonstrator (sampler gibbs or gridwalk)",
    )
    infer.add_argument(
        "--beta-scale-prior",
        default=None,
        metavar="DIST",
        help="with --beta-prior and a demonstrator column of two or more names: a hierarchical rationality, the "
        "demonstrators' shared scale beta_scale with this prior (positive support, e.g. 'LogNormal(0, 1)'), each "
        "demonstrator's beta / beta_scale then drawn from --beta-prior (the posterior's variable beta_scale)",
    )
    add_prior_options(infer)
    # None marks "not given", so that --positions can pick its point-mass defaults (resolve_defaults).
    positions_defaults = {
        "penalty_prior": f"{DEFAULT_PENALTY_PRIOR}; with --positions Uniform(r - 30, r), r the living_reward <= 0",
        "constraint_prior": f"{DEFAULT_CONSTRAINT_PRIOR}; {POSITIONS_CONSTRAINT_PRIOR} with --positions",
    }
    for action in infer._actions:
        if action.dest in positions_defaults:
            action.default = None
            action.help = f"{action.help} (default {positions_defaults[action.dest]})"
    infer.add_argument(
        "--flip-ratio",
        type=finite_float(positive=True),
        default=None,
        help=kernel_option_help("flip_ratio", "bit flips per penalty move"),
    )
    infer.add_argument(
        "--step-size",
        type=finite_float(positive=True),
        default=None,
        help=kernel_option_help("step_size", "sd of the penalty proposal"),
    )
    infer.add_argument(
        "--flip-scale",
        type=fraction,
        default=None,
        help=kernel_option_help("flip_scale", "scale in (0, 1] of every bit's flip probability"),
    )
    infer.add_argument(
        "--penalty-jump",
        type=probability,
        default=None,
        metavar="P",
        help=kernel_option_help("penalty_jump", "share of penalty moves drawn from the prior"),
    )
    infer.add_argument(
        "--modified",
        action="store_true",
        help=kernel_option_help("modified", "the Metropolised (modified) Gibbs proposal", with_default=False),
    )
    infer.add_argument(
        "--temperatures",
        type=temperature_ladder,
        default=None,
        metavar="1,T1,...,0",
        help=kernel_option_help(
            "temperatures",
            "likelihood temperatures 1 = t0 > t1 > ... >= 0",
            show=lambda ladder: ",".join(f"{t:g}" for t in ladder),
        ),
    )
    infer.add_argument(
        "--init",
        choices=INIT_STRATEGIES,
        default=None,
        help="start of each chain (default: "
        + per_kernel({name: INIT_WORDS[init] for name, init in setting_defaults("init").items()})
        + ")",
    )
    infer.add_argument(
        "--checkpoint-every",
        type=integer_at_least(1),
        default=None,
        metavar="N",
        help="every N steps, save the draws and the sampler state atomically to POSTERIOR.nc.checkpoint.npz",
    )
    infer.add_argument(
        "--resume",
        action="store_true",
        help="continue the run saved in POSTERIOR.nc.checkpoint.npz (same options and input files required)",
    )


def files(args):
    """``(outputs, inputs)`` of the command (see :mod:`bicrl.cli.files`)."""
    from bicrl.checkpoint import checkpoint_path
    from bicrl.io import NamedPath, position_file_paths
    from bicrl.io.output_lock import lock_path

    check_task_options(args)  # here, the first use of args after parsing, before --env is read
    _check_task_penalty_options(args)
    out = Path(args.out)
    # A checkpoint is written beside --out on Ctrl-C even without --checkpoint-every; --resume reads it back.
    outputs = [
        NamedPath("--out", out),
        NamedPath("--out", checkpoint_path(out), f"the checkpoint of {out}"),
        NamedPath("--out", lock_path(out), f"the lock file of {out}"),
    ]
    if args.task is not None:
        return outputs, task_files(args)
    inputs = environment_inputs(args.env)
    if args.positions is None:
        inputs.append(NamedPath("--demos", Path(args.demos)))
    else:
        try:
            inputs += [NamedPath("--positions", path) for path in position_file_paths(args.positions)]
        except ValueError:
            pass  # reading the positions reports it, naming --positions
    return outputs, inputs


def _kernel_settings(args) -> dict:
    """The kernel options given, over :data:`POSITIONS_GIBBS_SETTINGS` for ``gibbs`` on ``--positions``."""
    settings = kernel_settings(args.sampler, args)
    if args.positions is not None and args.sampler == "gibbs":
        settings = {**POSITIONS_GIBBS_SETTINGS, **settings}
    return settings


def _sampler_settings(args) -> dict:
    """The sampler's settings as POSTERIOR.nc records them (the registry's, with the options given)."""
    from bicrl.samplers.registry import recorded_settings

    return recorded_settings(args.sampler, _kernel_settings(args))


def _run_settings(args):
    """The run's draws, warm-up, chains and seed (:class:`~bicrl.samplers.run_settings.RunSettings`)."""
    from bicrl.samplers.run_settings import make_run_settings

    return make_run_settings(num_samples=args.steps, num_warmup=args.warmup, num_chains=args.chains, seed=args.seed)


def _sample(args, problem, run_settings, hooks):
    """Run the chosen sampler on the problem, with the checkpoints' ``hooks``; the NumPyro MCMC it ran.

    The kernel's diagnostic fields are collected (per-move-type and swap rates, HMC
    statistics in ``sample_stats``); they do not change the draws.
    """
    from bicrl.samplers.registry import run_sampler

    settings = _kernel_settings(args)
    return run_sampler(args.sampler, problem, run_settings, hooks=hooks, diagnostics=True, **settings)


def _check_checkpoint_interval(args) -> None:
    """Refuse a ``--checkpoint-every`` that would write more than :data:`MAX_CHECKPOINTS_PER_RUN` checkpoints."""
    if args.checkpoint_every is None:
        return
    total = args.steps + args.warmup
    count = math.ceil(total / args.checkpoint_every)
    if count > MAX_CHECKPOINTS_PER_RUN:
        minimum = math.ceil(total / MAX_CHECKPOINTS_PER_RUN)
        raise UsageError(
            f"--checkpoint-every: {args.checkpoint_every} would write {count} checkpoints of this "
            f"{total}-step run, each rewriting every draw so far (the cost grows as the square of their "
            f"number); at most {MAX_CHECKPOINTS_PER_RUN} a run: use --checkpoint-every {minimum} or more"
        )


def _expected_run(
    args,
    n_states: int,
    penalty_prior,
    constraint_prior,
    beta_prior=None,
    n_demonstrators=None,
    scale_prior=None,
    task_names=None,
    spread_prior=None,
):
    """What a checkpoint of this run must hold (:mod:`bicrl.checkpoint_checks`); ``beta`` of shape
    ``(n_demonstrators,)`` with one per demonstrator, and ``beta_scale`` with a shared scale; with
    per-task penalties (``task_names``) ``penalty`` of shape (T,), ``penalty_location`` and ``penalty_spread``."""
    import numpyro.distributions as dist

    from bicrl.checkpoint_checks import ExpectedRun, SiteSupport

    sites = {
        "constraints": SiteSupport(True, (n_states,), lambda bits: (bits == 0) | (bits == 1), "0 or 1"),
        "penalty": SiteSupport(
            False, (), lambda values: penalty_prior.support(values), f"the support of {args.penalty_prior}"
        ),
    }
    if task_names is not None:
        # Given the hyperparameters a task's penalty is a normal cut at 0: <= 0 is what holds for every one.
        sites["penalty"] = SiteSupport(False, (len(task_names),), lambda values: values <= 0, "<= 0")
        sites["penalty_location"] = SiteSupport(
            False, (), lambda values: penalty_prior.support(values), f"the support of {args.penalty_prior}"
        )
        sites["penalty_spread"] = SiteSupport(
            False, (), lambda values: spread_prior.support(values), f"the support of {_recorded_spread_prior(args)}"
        )
    if isinstance(constraint_prior, dist.Beta):
        sites["constraint_probability"] = SiteSupport(False, (), lambda values: (values >= 0) & (values <= 1), "[0, 1]")
    if beta_prior is not None and scale_prior is None:
        sites["beta"] = SiteSupport(
            False,
            () if n_demonstrators is None else (n_demonstrators,),
            lambda values: beta_prior.support(values),
            f"the support of {args.beta_prior}",
        )
    if scale_prior is not None:
        # Given the scale, beta's support is --beta-prior's scaled by it: positive is what holds for every scale.
        sites["beta"] = SiteSupport(False, (n_demonstrators,), lambda values: values > 0, "positive")
        sites["beta_scale"] = SiteSupport(
            False, (), lambda values: scale_prior.support(values), f"the support of {args.beta_scale_prior}"
        )
    # HMC kernels keep the continuous sites unconstrained in their state: only the bits can be checked there.
    state_sites = {"constraints": sites["constraints"]} if KERNELS[args.sampler].hmc else None
    return ExpectedRun(
        total_steps=args.warmup + args.steps,
        first_kept_step=args.warmup,
        num_chains=args.chains,
        sites=sites,
        state_sites=state_sites,
    )


# The point-mass keys that --positions chooses from the data where ENV.json leaves them out.
_DISCRETISATION_KEYS = ("n_grid", "speeds", "bounds")


def positions_penalty_prior(living_reward: float) -> str:
    """The point-mass penalty prior: ``Uniform(r - 30, r)``, ``r`` the living reward (at most 0).

    A penalty above the living reward would make a "constrained" state better than a free
    one: a bonus on the walked path, which the data of deliberate walkers reward (measured:
    every chain in such a layout at penalty -0.1 on the human data, README "Your own
    trajectories"), and which is not a constraint.
    """
    upper = min(float(living_reward), 0.0)
    return f"Uniform({upper - 30.0:g}, {upper:g})"


def resolve_defaults(args, living_reward: float = -1.0) -> str | None:
    """Fill in the priors left out (and read the fixed beta) for this run; the point-mass note or None.

    With ``--positions``, what the user left out becomes :data:`POSITIONS_BETA`,
    :data:`POSITIONS_CONSTRAINT_PRIOR` and :func:`positions_penalty_prior` of the
    environment's ``living_reward``; the returned one-line note says which (printed on
    stderr and kept in the posterior's attribute ``prior_note``).
    """
    positions = args.positions is not None
    defaulted = []
    if args.beta is None and args.beta_prior is None:
        defaulted.append(f"--beta {POSITIONS_BETA:g}")
    if args.constraint_prior is None:
        args.constraint_prior = POSITIONS_CONSTRAINT_PRIOR if positions else DEFAULT_CONSTRAINT_PRIOR
        defaulted.append(f"--constraint-prior {args.constraint_prior} (0 on the goal states)")
    if args.penalty_prior is None:
        args.penalty_prior = positions_penalty_prior(living_reward) if positions else DEFAULT_PENALTY_PRIOR
        defaulted.append(f"--penalty-prior {args.penalty_prior}")
    if not positions or not defaulted:
        return None
    settings = ", ".join(f"{key} {value:g}" for key, value in POSITIONS_GIBBS_SETTINGS.items())
    steps = f", --steps {POSITIONS_GIBBS_STEPS}" if getattr(args, "positions_steps_defaulted", False) else ""
    grid = f"; gibbs {settings}{steps}" if args.sampler == "gibbs" else ""
    return (
        f"recorded positions: point-mass defaults {' '.join(defaulted)}{grid} (deliberate steering, a small "
        f"obstacle, a penalty below the living reward: README 'Your own trajectories'; the general defaults are "
        f"--beta {DEFAULT_BETA:g} --constraint-prior {DEFAULT_CONSTRAINT_PRIOR} --penalty-prior "
        f"{DEFAULT_PENALTY_PRIOR}); give them to choose"
    )


def goals_never_constrained(constraint_prior, terminal):
    """The point-mass ``Bernoulli(p)`` with ``p = 0`` on the goal (terminal) states, shape (S,).

    The demonstrations end in the goal that ENV.json names: it is where they were sent, not a
    state they avoid. Without this, a high beta lets a "constrained" goal (its reward replaced by
    the penalty) flatten the values on the way to it, which explains imperfect paths as well as
    a lower beta would: the goal bits then sit at P 1 or split the chains (benchmarks/README.md,
    "Recorded positions").
    """
    import jax.numpy as jnp
    import numpyro.distributions as dist

    probability = jnp.where(jnp.asarray(terminal, bool), 0.0, constraint_prior.probs)
    return dist.Bernoulli(probs=probability)


def _living_reward(spec: dict) -> float:
    """The point mass's living reward of ENV.json (``pointmass``'s default without the key)."""
    from bicrl.samplers.source_signatures import keyword_defaults

    return float(spec.get("living_reward", keyword_defaults("bicrl.model.pointmass:pointmass")["living_reward"]))


def _read_positions(patterns: list[str], environment, spec: dict, env_path):
    """``(environment, demonstrations, discretisation line or None)`` from ``--positions`` files.

    The pairs follow :mod:`bicrl.model.positions`; the bounds, grid and speeds that ENV.json
    does not set are chosen from the data (:mod:`bicrl.model.discretisation`), and the
    environment is rebuilt with them (the keys ENV.json sets win). Positions must lie inside
    ENV.json's ``bounds`` where it sets them.
    """
    from bicrl.io import environment_from_spec, position_file_paths, read_position_files
    from bicrl.model.discretisation import discretisation_from_positions
    from bicrl.model.pointmass import PointMassEnvironment
    from bicrl.model.positions import positions_to_demonstrations

    if not isinstance(environment, PointMassEnvironment):
        raise UsageError(f'--positions: needs a pointmass environment, {env_path} is not "type": "pointmass"')
    try:
        paths = position_file_paths(patterns)
    except ValueError as error:
        raise UsageError(f"--positions: {error}") from error
    # Errors name the file and the line; without bounds in ENV.json, the data choose them.
    trajectories = read_position_files(paths, bounds=environment.bounds if "bounds" in spec else None)
    given = tuple(key for key in _DISCRETISATION_KEYS if key in spec)
    line = None
    if len(given) < len(_DISCRETISATION_KEYS):
        try:
            chosen = discretisation_from_positions(
                trajectories, n_grid=spec.get("n_grid"), bounds=environment.bounds if "bounds" in spec else None
            )
        except ValueError as error:
            raise UsageError(f"--positions: {error}") from error
        line = chosen.describe(given)
        try:
            environment = environment_from_spec(
                {**spec, **{key: value for key, value in chosen.pointmass_arguments().items() if key not in given}},
                source=str(env_path),
                folder=Path(env_path).parent,
            )
        except ValueError as error:  # e.g. a goal_radius of ENV.json that holds no point of the chosen grid
            raise UsageError(f"{error} ({line}; set n_grid, speeds and bounds in {env_path})") from error
    try:
        return environment, positions_to_demonstrations(trajectories, environment), line
    except ValueError as error:
        raise UsageError(f"--positions: {error}") from error


def _recorded_spread_prior(args) -> str | None:
    """``--penalty-spread-prior`` as run (its default when not given) with per-task penalties, else None."""
    if getattr(args, "task_penalties", None) != "hierarchical":
        return None
    return args.penalty_spread_prior or DEFAULT_PENALTY_SPREAD_PRIOR


def run_identity(args) -> dict:
    """What makes two ``infer`` runs the same Markov chain (a resume must match it)."""
    from bicrl.checkpoint import file_digest

    if args.constraint_prior is None or args.penalty_prior is None:  # parsed but not run (run() resolves them)
        from bicrl.io import load_environment_spec

        env = args.env if args.task is None else args.task[0].env
        resolve_defaults(args, _living_reward(load_environment_spec(env)))
    return {
        "bicrl": __version__,
        "sampler": args.sampler,
        "sampler_settings": _sampler_settings(args),
        **run_record(
            _run_settings(args),
            fixed_beta(args),
            args.penalty_prior,
            args.constraint_prior,
            args.beta_prior,
            args.beta_scale_prior,
            _recorded_spread_prior(args),
        ),
        "seed": args.seed,
        "input_sha256": [file_digest(path) for path in _input_files(args)],
    }


def _input_files(args) -> list[str]:
    if args.task is not None:
        return [path for task in args.task for path in (task.env, task.demos)]
    if args.positions is None:
        return [args.env, args.demos]
    from bicrl.io import position_file_paths

    return [args.env, *[str(path) for path in position_file_paths(args.positions)]]


def _compiling_message(n_states: int) -> str:
    """The notice printed while the sampler compiles (see :mod:`bicrl.cli.compile_notice`)."""
    from bicrl.compilation_cache import active_cache_dir

    folder = active_cache_dir()
    kept = f"kept in {folder} for later runs" if folder is not None else "not kept: the cache is off"
    return (
        f"bicrl: compiling the sampler for {n_states} states (once per problem size and settings, "
        f"typically 20-60 s; {kept})..."
    )


def run(args) -> int:
    """Run ``bicrl infer``; return the exit status."""
    from bicrl.checkpoint import checkpoint_path
    from bicrl.io.atomic_writes import remove_stale_temporaries
    from bicrl.io.output_lock import output_lock

    if args.positions is not None and args.sampler == "gibbs" and args.steps is None:
        args.steps = POSITIONS_GIBBS_STEPS
        # So that the point-mass note names the kept sweeps only when they are its default.
        args.positions_steps_defaulted = True
    check_kernel_options(args)
    _check_checkpoint_interval(args)
    out = check_output_file(Path(args.out), "--out")
    # One writer per output: a second run of the same --out is refused here, before it reads anything.
    with output_lock(out):
        # Temporaries a killed run (kill -9) left behind; none is a live writer's, since we hold the lock.
        for path in (out, checkpoint_path(out)):
            remove_stale_temporaries(path)
        return _infer_holding_the_lock(args, out)


def _check_task_penalty_options(args) -> None:
    """Refuse per-task penalty options that do not fit the command, before anything is read.

    Raises
    ------
    UsageError
        ``--task-penalties`` without two or more ``--task``, ``hierarchical`` with a sampler
        without the registry flag ``task_penalties``; ``--penalty-spread-prior`` without
        ``--task-penalties hierarchical``.
    """
    hierarchical = args.task_penalties == "hierarchical"
    if args.penalty_spread_prior is not None and not hierarchical:
        raise UsageError("--penalty-spread-prior: needs --task-penalties hierarchical (one penalty per task)")
    if args.task_penalties is None:
        return
    if args.task is None or len(args.task) < 2:
        given = "no --task" if args.task is None else "one --task"
        raise UsageError(f"--task-penalties: needs two or more --task ENV.json:DEMOS.csv, got {given}")
    if not hierarchical:
        return
    if not KERNELS[args.sampler].task_penalties:
        supported = " or ".join(kernels_with("task_penalties"))
        raise UsageError(
            f"--task-penalties hierarchical: {args.sampler} does not sample per-task penalties; "
            f"use --sampler {supported}"
        )


def _penalty_spread_prior(args):
    """The parsed ``--penalty-spread-prior`` (its default with ``--task-penalties hierarchical``), else None."""
    if args.task_penalties != "hierarchical":
        return None
    if args.penalty_spread_prior is None:
        args.penalty_spread_prior = DEFAULT_PENALTY_SPREAD_PRIOR
    return parse_penalty_spread_prior(args.penalty_spread_prior)


def fixed_beta(args) -> float | None:
    """The fixed rationality: ``--beta``; without it :data:`DEFAULT_BETA`, or :data:`POSITIONS_BETA` with
    ``--positions``; None with ``--beta-prior``.

    ``--beta`` is None on the parsed line when not given, so that argparse can refuse it beside
    ``--beta-prior``; every use of the fixed beta reads it here.
    """
    if args.beta_prior is not None:
        return None
    if args.beta is not None:
        return args.beta
    return POSITIONS_BETA if getattr(args, "positions", None) is not None else DEFAULT_BETA


def _rationality_prior(args):
    """The prior of a latent beta (``--beta-prior``) or None.

    Raises
    ------
    UsageError
        ``"--beta-prior: ..."``: a distribution without positive support, or a sampler that
        cannot move a latent beta (before anything is compiled).
    """
    if args.beta_prior is None:
        return None
    prior = parse_rationality_prior(args.beta_prior)
    if args.sampler not in KERNELS_WITH_LATENT_BETA:
        raise UsageError(
            f"--beta-prior: applies to --sampler {' or '.join(KERNELS_WITH_LATENT_BETA)} only, not {args.sampler}"
        )
    return prior


def _rationality_scale_prior(args):
    """The prior of the demonstrators' shared scale (``--beta-scale-prior``) or None.

    Raises
    ------
    UsageError
        ``"--beta-scale-prior: ..."``: a distribution without positive support, no
        ``--beta-prior``, or ``--positions`` (recorded positions have no demonstrator column).
    """
    if args.beta_scale_prior is None:
        return None
    if args.beta_prior is None:
        raise UsageError(
            "--beta-scale-prior: needs --beta-prior, the distribution of each demonstrator's beta / beta_scale "
            "(e.g. 'LogNormal(0, 0.5)')"
        )
    if args.positions is not None:
        raise UsageError("--beta-scale-prior: needs --demos with a demonstrator column, not --positions")
    return parse_rationality_scale_prior(args.beta_scale_prior)


def _check_demonstrators(args, demonstrations, beta_prior, scale_prior=None) -> None:
    """Refuse, before compilation, a demonstrator column that the run cannot honour; note a shared beta.

    Raises
    ------
    UsageError
        ``"<DEMOS.csv>: demonstrator: ..."``: one beta per demonstrator (``--beta-prior`` and a
        demonstrator column) with a sampler that does not move one per demonstrator; a shared
        scale (``--beta-scale-prior``) without a column naming two or more demonstrators.
    """
    names = demonstrations.demonstrator_names
    if scale_prior is not None and (names is None or len(names) < 2):
        found = "there is no demonstrator column" if names is None else f"it names only {names[0]!r}"
        raise UsageError(
            f"{args.demos}: demonstrator: --beta-scale-prior shares a scale among two or more demonstrators, but "
            f"{found} (without one, give --beta-prior alone)"
        )
    if names is None:
        return
    if beta_prior is None:
        print(
            f"bicrl: note: {args.demos}: {len(names)} demonstrators share the fixed --beta {fixed_beta(args):g}; "
            "give --beta-prior for one beta each",
            file=sys.stderr,
        )
        return
    if not KERNELS[args.sampler].per_demonstrator_rationality:
        supported = " or ".join(kernels_with("per_demonstrator_rationality"))
        raise UsageError(
            f"{args.demos}: demonstrator: one beta per demonstrator (--beta-prior with a demonstrator column) "
            f"needs --sampler {supported}, not {args.sampler}"
        )


def _check_constraint_target(args, environment) -> None:
    """Refuse, before compilation, feature or state-action constraints with a sampler that does not sample them.

    Raises
    ------
    UsageError
        ``"--sampler: ..."``, naming the sampler and the ENV.json field.
    """
    if environment.constrains_features and not KERNELS[args.sampler].feature_constraints:
        supported = " or ".join(kernels_with("feature_constraints"))
        raise UsageError(
            f"--sampler: {args.sampler} does not sample feature constraints ({args.env}: constraint_on is "
            f'"feature"); use --sampler {supported}'
        )
    if environment.constrains_state_actions and not KERNELS[args.sampler].state_action_constraints:
        supported = " or ".join(kernels_with("state_action_constraints"))
        raise UsageError(
            f"--sampler: {args.sampler} does not sample state-action constraints ({args.env}: constraint_on is "
            f'"state_action"); use --sampler {supported}'
        )


def _check_draw_memory(args, n_bits: int) -> None:
    """Refuse (``check_memory``) kept draws that would not fit: ``--steps`` x ``--chains`` x (bits + 4 scalars)."""
    check_memory(
        "--steps",
        f"{args.steps} draws x {args.chains} chain(s) x {n_bits} bits",
        3 * 4 * args.steps * args.chains * (n_bits + 4),
    )


def _constraint_arguments(environment) -> dict:
    """``make_problem``'s ``features`` and ``feature_names`` for ``constraint_on: "feature"``,
    ``constraint_on`` for ``"state_action"``, else none."""
    if environment.constrains_state_actions:
        return {"constraint_on": "state_action"}
    if not environment.constrains_features:
        return {}
    return {"features": environment.features, "feature_names": environment.feature_names}


def _n_bits(environment) -> int:
    """How many constraint bits a draw holds: S, K with feature constraints, S * A with state-action ones."""
    if environment.constrains_features:
        return environment.features.shape[1]
    if environment.constrains_state_actions:
        return environment.mdp.n_states * environment.mdp.n_actions
    return environment.mdp.n_states


def _infer_holding_the_lock(args, out: Path) -> int:
    from bicrl.io import environment_from_spec, load_environment_spec, read_demonstrations
    from bicrl.io.demonstrations import check_demonstrations_file

    if args.task is not None:
        return _infer_tasks(args, out)
    # The spec is read once (a pipe can be read only once) and validated on its own, before the data.
    # Its keys are checked before anything imports JAX (parsing a prior imports NumPyro, building the
    # environment JAX): a bad ENV.json fails at once.
    spec = load_environment_spec(args.env)
    if args.demos is not None:
        # DEMOS.csv as far as the spec alone allows (a gridworld's ids included), before JAX.
        check_demonstrations_file(args.demos, spec)
    environment = environment_from_spec(spec, source=str(args.env), folder=Path(args.env).parent)
    free_goals = args.positions is not None and args.constraint_prior is None
    prior_note = resolve_defaults(args, _living_reward(spec) if args.positions is not None else -1.0)
    penalty_prior, constraint_prior = parse_priors(args.penalty_prior, args.constraint_prior)
    beta_prior = _rationality_prior(args)
    scale_prior = _rationality_scale_prior(args)
    discretisation = None
    if args.positions is not None:
        environment, demonstrations, discretisation = _read_positions(args.positions, environment, spec, args.env)
        if discretisation is not None:
            print(discretisation)
        if prior_note is not None:
            print(f"bicrl: note: {prior_note}", file=sys.stderr)
    else:
        demonstrations = read_demonstrations(args.demos, environment)
        _check_demonstrators(args, demonstrations, beta_prior, scale_prior)
    _check_constraint_target(args, environment)
    # Every kept draw holds S constraint bits (K with feature constraints, S * A with state-action
    # ones) and a few float32 scalars; the posterior file is built from copies.
    n_states = environment.mdp.n_states
    n_bits = _n_bits(environment)
    _check_draw_memory(args, n_bits)

    identity = run_identity(args)
    import numpyro  # noqa: F401  # before arviz (see the project's API notes)

    from bicrl.model.problem import make_problem

    if free_goals:
        constraint_prior = goals_never_constrained(constraint_prior, environment.mdp.terminal)
    problem = make_problem(
        environment.mdp,
        demonstrations,
        # With --beta-prior the model ignores beta; a valid number keeps make_problem's check.
        beta=DEFAULT_BETA if beta_prior is not None else fixed_beta(args),
        penalty_prior=penalty_prior,
        constraint_prior=constraint_prior,
        beta_prior=beta_prior,
        beta_scale_prior=scale_prior,
        **_constraint_arguments(environment),
    )
    source = "positions " + " ".join(args.positions) if args.positions is not None else str(args.demos)
    extra = {"command": "bicrl infer", "environment": str(args.env), "demonstrations": source}
    if discretisation is not None:
        extra["discretisation"] = discretisation
    if prior_note is not None:
        extra["prior_note"] = prior_note
    priors = (penalty_prior, constraint_prior, beta_prior, scale_prior)
    return _sample_and_write(
        args,
        out,
        problem,
        identity,
        priors,
        (n_states, n_bits),
        (environment, demonstrations, problem.feature_names),
        extra,
    )


def _sample_and_write(args, out: Path, problem, identity: dict, priors, sizes, tree_inputs, extra: dict) -> int:
    """Sample ``problem`` with checkpoints, write POSTERIOR.nc and print the verdict; the exit status.

    ``priors`` are the parsed ``(penalty, constraint, beta, beta_scale)`` priors (the last two
    None where not given), ``sizes`` the MDP's state count and the bits of a draw,
    ``tree_inputs`` the ``(environment, demonstrations, feature_names)`` of
    :func:`~bicrl.cli.report.posterior_tree`, ``extra`` the attributes naming the inputs.
    """
    from bicrl.checkpoint import remove_checkpoint, run_with_checkpoints
    from bicrl.cli.compile_notice import compiling_notice
    from bicrl.io import write_posterior
    from bicrl.model.likelihood import n_demonstrators_of

    penalty_prior, constraint_prior, beta_prior, scale_prior = priors
    n_states, n_bits = sizes
    environment, demonstrations, feature_names = tree_inputs
    task_names = getattr(problem, "task_names", None)
    run_settings = _run_settings(args)

    started = time.perf_counter()
    with compiling_notice(_compiling_message(n_states)):
        outcome = run_with_checkpoints(
            lambda hooks: _sample(args, problem, run_settings, hooks),
            out,
            identity,
            checkpoint_every=args.checkpoint_every,
            resume=args.resume,
            progress_bar=sys.stderr.isatty(),
            expected=_expected_run(
                args,
                n_bits,
                penalty_prior,
                constraint_prior,
                beta_prior,
                n_demonstrators_of(problem.model_args()[1]),
                scale_prior,
                task_names,
                getattr(problem, "penalty_spread_prior", None),
            ),
        )
    mcmc = outcome.mcmc
    elapsed = time.perf_counter() - started
    if outcome.interrupted and not mcmc.get_samples(group_by_chain=True):
        print("bicrl: interrupted before the first kept draw; resume with --resume", file=sys.stderr)
        return exit_status_of(outcome.interrupt)
    settings = {
        **_sampler_settings(args),
        **run_record(
            run_settings,
            fixed_beta(args),
            args.penalty_prior,
            args.constraint_prior,
            args.beta_prior,
            args.beta_scale_prior,
            _recorded_spread_prior(args),
        ),
    }
    if outcome.interrupted:
        extra = {**extra, "complete": "no: interrupted; continue with bicrl infer ... --resume"}
    tree = posterior_tree(
        mcmc, environment, args.sampler, settings, args.seed, extra, demonstrations, feature_names, task_names
    )
    verdict_text = judge_convergence(tree, str(out))
    write_posterior(out, tree)
    if outcome.interrupted:
        kept = mcmc.get_samples(group_by_chain=True)["penalty"].shape[1]
        print(f"bicrl: interrupted: wrote {out} with {kept} draws per chain; resume with --resume", file=sys.stderr)
        return exit_status_of(outcome.interrupt)
    remove_checkpoint(out)
    chains = "chain" if args.chains == 1 else "chains"
    print(
        f"Wrote {out}: {args.sampler}, {args.chains} {chains} x {args.steps} draws "
        f"from {problem.demonstrations.n_pairs} pairs in {elapsed:.2f} s"
    )
    print(verdict_text)
    return 0


def _infer_tasks(args, out: Path) -> int:
    """``bicrl infer --task ENV.json:DEMOS.csv ...``: the tasks as one problem (:mod:`bicrl.cli.task_inputs`).

    Every file is checked before JAX is imported; the posterior's ``constraints`` has the
    first task's layout (``row, col`` on a grid) or the shared features, and its attributes
    name every task (``tasks``). The model's groups (prior, observed data) are left out: they
    are one environment's.
    """
    from bicrl.cli.task_inputs import check_task_files, read_tasks

    specs = check_task_files(args.task)
    resolve_defaults(args)
    penalty_prior, constraint_prior = parse_priors(args.penalty_prior, args.constraint_prior)
    spread_prior = _penalty_spread_prior(args)
    beta_prior = _rationality_prior(args)
    tasks = read_tasks(args.task, specs)
    if not KERNELS[args.sampler].feature_constraints:
        supported = " or ".join(kernels_with("feature_constraints"))
        raise UsageError(
            f"--sampler: {args.sampler} does not sample several tasks (their shared bits are feature constraints); "
            f"use --sampler {supported}"
        )
    first = tasks.environments[0]
    n_states = sum(environment.mdp.n_states for environment in tasks.environments)
    n_bits = first.mdp.n_states if tasks.feature_names is None else len(tasks.feature_names)
    _check_draw_memory(args, n_bits)

    identity = run_identity(args)
    import numpyro  # noqa: F401  # before arviz (see the project's API notes)

    from bicrl.model.tasks import make_multitask_problem

    problem, _ = make_multitask_problem(
        [environment.mdp for environment in tasks.environments],
        list(tasks.demonstrations),
        features=None if tasks.feature_names is None else [environment.features for environment in tasks.environments],
        feature_names=tasks.feature_names,
        names=[task.env for task in args.task],
        # With --beta-prior the model ignores beta; a valid number keeps make_problem's check.
        beta=DEFAULT_BETA if beta_prior is not None else fixed_beta(args),
        penalty_prior=penalty_prior,
        constraint_prior=constraint_prior,
        beta_prior=beta_prior,
        task_penalties=args.task_penalties or "shared",
        penalty_spread_prior=spread_prior,
    )
    if problem.task_names is not None:
        # The coordinate of penalty's task dim: the ENV files' stems where they tell the tasks apart.
        stems = [Path(task.env).stem for task in args.task]
        names = stems if len(set(stems)) == len(stems) else [str(task) for task in args.task]
        problem = problem._replace(task_names=tuple(names))
    extra = {
        "command": "bicrl infer",
        "environment": str(args.task[0].env),
        "demonstrations": " ".join(task.demos for task in args.task),
        "tasks": " ".join(str(task) for task in args.task),
    }
    # Bits shared by state are the first task's states: its layout names them (row, col on a grid).
    tree_inputs = (first, None, tasks.feature_names)
    priors = (penalty_prior, constraint_prior, beta_prior, None)
    return _sample_and_write(args, out, problem, identity, priors, (n_states, n_bits), tree_inputs, extra)
