"""The ``bicrl`` command line: ``demo``, ``simulate``, ``infer``, ``summarize``, ``active`` and ``compare``.

Every command validates all of its input (options, ENV.json, DEMOS.csv, output paths)
before JAX compiles anything; bad input exits with status 2 and one line on stderr,
``bicrl: error: <file or option>: <what is wrong>``. An output that is an input (through
symlinks and hard links too), a directory or a special file is refused first
(``_FILES_OF_COMMAND``). Outputs are written atomically, and a command's several outputs
all-or-nothing (:mod:`bicrl.io.atomic_writes`), so a failed run never replaces an existing file.
JAX, NumPyro and ArviZ are imported only once a command runs, so that ``--help`` and
usage errors are instant.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from bicrl import __version__
from bicrl.compilation_cache import enable_compilation_cache
from bicrl.samplers.registry import KERNEL_NAMES, KERNELS, kernels_with_setting
from bicrl.termination import EXIT_INTERRUPTED, exit_status_of, sigterm_as_interrupt

__all__ = ["main", "build_parser", "SAMPLERS"]

EXIT_USAGE = 2
EXIT_FAILURE = 1
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE, as a shell reports a writer whose reader went away
# Every checkpoint rewrites all draws so far, so that N checkpoints of a run cost ~N/2 full writes:
# `--checkpoint-every 1` over 5000 steps took 158 s against 1 s without (benchmarks/README.md).
MAX_CHECKPOINTS_PER_RUN = 100
DEFAULT_PENALTY_PRIOR = "Uniform(-30, 0)"
# Hierarchical: the share p of constrained states is learnt, with prior mean 0.1 (see the README's
# "Defaults" section: under Bernoulli(0.5) or Beta(1, 1) chains freeze in modes with dozens of bits on).
DEFAULT_CONSTRAINT_PRIOR = "Beta(1, 9)"
PAPER_CONSTRAINT_PRIOR = "Bernoulli(0.5)"
DEFAULT_SAMPLER = "gibbs"
DEFAULT_CHAINS = 4
# jax.random.key silently truncates seeds outside uint32 (without x64, 2**40 gives key(0)).
_MAX_SEED = 2**32 - 1
_FLOAT32_MAX = 3.4028234663852886e38

# The paper's Figure 1 run (Section 4.1).
DEMO_TRAJECTORIES = 40
DEMO_BETA = 1.0
# The paper's Grid Walk beside the default gets as many likelihood evaluations per chain, at most this many steps.
DEMO_PAPER_MAX_STEPS = 40_000
DEMO_FLIP_RATIO = 20.0
DEMO_STEP_SIZE = 1.0


class UsageError(Exception):
    """Bad input: reported as one line on stderr, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors become :class:`UsageError` (one line, no usage dump)."""

    def error(self, message):
        raise UsageError(message.removeprefix("argument "))


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Show defaults in ``--help``, except for required options and those without one."""

    def _get_help_string(self, action):
        if action.required or action.default is None:
            return action.help
        return super()._get_help_string(action)


# --------------------------------------------------------------------------- option types


def _integer_at_least(minimum: int, maximum: int | None = None):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r:.40}") from None
        if value < minimum or (maximum is not None and value > maximum):
            bound = f"in [{minimum}, {maximum}]" if maximum is not None else f">= {minimum}"
            raise argparse.ArgumentTypeError(f"must be an integer {bound}, got {text.strip():.40}")
        return value

    return parse


def _finite_float(positive: bool):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r:.40}") from None
        # Beyond float32's largest number a value is inf inside JAX (a beta of 1e39 makes the likelihood NaN).
        if not math.isfinite(value) or value > _FLOAT32_MAX or value < 0 or (positive and value == 0):
            bound = "> 0" if positive else ">= 0"
            raise argparse.ArgumentTypeError(f"must be finite (at most 3.4e38) and {bound}, got {text!r:.40}")
        return value

    return parse


_seed = _integer_at_least(0, _MAX_SEED)


def _temperature_ladder(text: str) -> tuple[float, ...]:
    """``"1,0.3,0.1,0"`` -> a validated ladder ``1 = t_0 > t_1 > ... >= 0``."""
    try:
        values = tuple(float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be comma-separated numbers such as 1,0.3,0.1,0, got {text!r:.40}"
        ) from None
    from bicrl.samplers.tempered import validate_temperatures  # only when the option is given: it imports JAX

    try:
        return validate_temperatures(values)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error).removeprefix("temperatures ")) from None


def _fraction(text: str) -> float:
    """A number in (0, 1]."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r:.40}") from None
    if not 0.0 < value <= 1.0:  # also refuses nan
        raise argparse.ArgumentTypeError(f"must lie in (0, 1], got {text!r:.40}")
    return value


def _probability(text: str) -> float:
    """A number in [0, 1]."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r:.40}") from None
    if not 0.0 <= value <= 1.0:  # also refuses nan
        raise argparse.ArgumentTypeError(f"must lie in [0, 1], got {text!r:.40}")
    return value


def _sampler_list(text: str) -> tuple[str, ...]:
    """``"gridwalk,informed"`` -> the named samplers, in that order."""
    names = tuple(part.strip() for part in text.split(","))
    unknown = [name for name in names if name not in SAMPLER_NAMES]
    if unknown or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"must be distinct names among {','.join(SAMPLER_NAMES)}, got {text!r:.60}")
    return names


# --------------------------------------------------------------------------- samplers


class Sampler(NamedTuple):
    """A sampler the ``infer`` command can run.

    Attributes
    ----------
    run : callable
        ``run(mdp, demonstrations, args, penalty_prior, constraint_prior) -> numpyro MCMC``.
    settings : callable
        ``settings(args) -> dict`` of its own settings, recorded in POSTERIOR.nc.
    """

    run: object
    settings: object


# The registry's names (importing it imports no JAX, so --help stays fast).
SAMPLER_NAMES = KERNEL_NAMES
# Kernel options of `infer` by registry setting; the samplers each applies to are those
# with that setting (bicrl.samplers.registry.kernels_with_setting, read when a command runs).
_KERNEL_OPTIONS = {
    "flip_ratio": "--flip-ratio",
    "step_size": "--step-size",
    "modified": "--modified",
    "temperatures": "--temperatures",
    "flip_scale": "--flip-scale",
    "penalty_jump": "--penalty-jump",
}


def _kernel_settings(name: str, args) -> dict:
    """The registry settings of sampler ``name`` given on the command line (unset ones keep its defaults)."""
    settings = {} if getattr(args, "init", None) is None else {"init": args.init}
    for key in _KERNEL_OPTIONS:
        value = getattr(args, key, None)
        if value is not None and name in kernels_with_setting(key):
            settings[key] = value
    return settings


def _registered_sampler(name: str) -> Sampler:
    def run(mdp, demonstrations, args, penalty_prior, constraint_prior):
        from bicrl.samplers.registry import run_sampler

        return run_sampler(
            name,
            mdp,
            demonstrations,
            seed=args.seed,
            num_samples=args.steps,
            num_warmup=args.warmup,
            num_chains=args.chains,
            beta=args.beta,
            penalty_prior=penalty_prior,
            constraint_prior=constraint_prior,
            **_kernel_settings(name, args),
        )

    def settings(args) -> dict:
        from bicrl.samplers.registry import recorded_settings

        return recorded_settings(name, _kernel_settings(name, args))

    return Sampler(run=run, settings=settings)


SAMPLERS: dict[str, Sampler] = {name: _registered_sampler(name) for name in SAMPLER_NAMES}
"""Sampler names accepted by ``bicrl infer --sampler`` (the kernels of :mod:`bicrl.samplers.registry`)."""


def _check_kernel_options(args) -> None:
    """Refuse a kernel option given for a sampler it does not apply to; fill in the sampler's warm-up."""
    for key, option in _KERNEL_OPTIONS.items():
        value = getattr(args, key, None)
        if value is None or value is False:  # not given (0 is given: no `in (None, False)`)
            continue
        samplers = kernels_with_setting(key)
        if args.sampler not in samplers:
            raise UsageError(f"{option}: applies to --sampler {' or '.join(samplers)} only, not {args.sampler}")
    if args.warmup is None:
        # HMC adapts its step size in the warm-up; gibbs anneals in it.
        args.warmup = KERNELS[args.sampler].default_warmup
    if args.steps is None:
        args.steps = KERNELS[args.sampler].default_samples


# --------------------------------------------------------------------------- helpers


def _check_output_file(path: Path, option: str) -> Path:
    """Refuse, before any work, an output whose folder is missing or that is a folder."""
    if path.is_dir():
        raise UsageError(f"{option}: {path} is a directory, not a file")
    folder = path.parent
    if not folder.is_dir():
        raise UsageError(f"{option}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UsageError(f"{option}: folder {folder} is not writable")
    return path


def _physical_memory() -> int | None:
    """Bytes of RAM on this machine, or None where the OS does not say."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None


def _check_memory(option: str, what: str, n_bytes: float) -> None:
    """Refuse, before any work, a run whose arrays cannot fit in memory (a typo such as --steps 10**11).

    Without this XLA fails late with RESOURCE_EXHAUSTED, or the run swaps for hours.
    """
    memory = _physical_memory()
    if memory is not None and n_bytes > memory:
        raise UsageError(
            f"{option}: {what} need about {n_bytes / 2**30:.3g} GiB of memory, "
            f"more than this machine's {memory / 2**30:.3g} GiB"
        )


def _parse_prior(text: str, option: str, validate):
    """Parse and validate a prior option; errors read ``"<option>: <what is wrong>"``."""
    from bicrl.model.priors import parse_distribution

    try:
        return validate(parse_distribution(text, option), option)
    except ValueError as error:
        message = str(error)
        # The validators say "<option> must ..."; keep the "<option>: ..." form of every error.
        if message.startswith(f"{option} "):
            message = f"{option}: {message.removeprefix(option + ' ')}"
        raise UsageError(message) from error


def _parse_priors(penalty_text: str, constraint_text: str):
    from bicrl.model.priors import validate_constraint_prior, validate_penalty_prior

    penalty_prior = _parse_prior(penalty_text, "--penalty-prior", validate_penalty_prior)
    constraint_prior = _parse_prior(constraint_text, "--constraint-prior", validate_constraint_prior)
    return penalty_prior, constraint_prior


def _format_grid(values, grid_shape) -> str:
    """Probabilities as text: a rows x cols grid for gridworlds, ``state: p`` lines otherwise."""
    values = np.asarray(values, dtype=np.float64)
    if grid_shape is None:
        return "\n".join(f"  state {state}: {value:.2f}" for state, value in enumerate(values))
    rows, cols = grid_shape
    return "\n".join("  " + " ".join(f"{value:.2f}" for value in row) for row in values.reshape(rows, cols))


def _format_metrics(tree, truth) -> str:
    from bicrl.analysis.summary import (
        classification_metrics,
        map_constraints,
        posterior_mean_constraints,
        top_m_constraints,
    )

    truth = np.asarray(truth, dtype=bool)
    n_true = int(truth.sum())
    map_mask, map_penalty = map_constraints(tree)
    top_mask = top_m_constraints(posterior_mean_constraints(tree), n_true)
    rows = [
        (f"MAP (penalty {map_penalty:.2f})", classification_metrics(map_mask, truth)),
        (f"top-{n_true} by posterior mean", classification_metrics(top_mask, truth)),
    ]
    width = max(len(label) for label, _ in rows)
    lines = [f"Metrics against {n_true} true constraints:", f"  {'':<{width}}    TPR    FPR    FNR  precision"]
    for label, metrics in rows:
        lines.append(
            f"  {label:<{width}}  {metrics['tpr']:5.3f}  {metrics['fpr']:5.3f}  {metrics['fnr']:5.3f}"
            f"  {metrics['precision']:9.3f}"
        )
    return "\n".join(lines)


def _report(tree, grid_shape, truth) -> str:
    """The ArviZ summary, the posterior-mean map and (with a truth) the metrics."""
    from bicrl.analysis.summary import posterior_mean_constraints, summary_table

    parts = [
        "ArviZ summary:",
        summary_table(tree).to_string(),
        "",
        "Posterior mean P(constraint | D)" + (f" ({grid_shape[0]} x {grid_shape[1]}):" if grid_shape else ":"),
        _format_grid(posterior_mean_constraints(tree), grid_shape),
    ]
    if truth is not None:
        parts += ["", _format_metrics(tree, truth)]
    return "\n".join(parts)


def _posterior_tree(mcmc, environment, sampler: str, settings: dict, seed: int, extra: dict):
    from bicrl.analysis.convert import environment_state_coords, mcmc_to_datatree
    from bicrl.io import posterior_attributes

    attrs = posterior_attributes(
        sampler=sampler,
        settings=settings,
        seed=seed,
        grid_shape=environment.grid_shape,
        n_states=environment.mdp.n_states,
        extra=extra,
    )
    # A point mass's posterior carries each state's (x, y) as coordinates x and y.
    return mcmc_to_datatree(mcmc, environment.grid_shape, attrs, environment_state_coords(environment))


def _judge_convergence(tree, out_label: str):
    """Add the convergence verdict to ``tree.attrs``; return its text (and warn on stderr when not converged)."""
    from bicrl.analysis.convergence import convergence, format_convergence

    verdict = convergence(tree)
    tree.attrs.update(verdict.as_attributes())
    if not verdict.converged:
        print(
            f"bicrl: warning: {out_label}: the posterior has NOT converged: {verdict.cause}; {verdict.remedy}",
            file=sys.stderr,
        )
    return format_convergence(verdict)


# --------------------------------------------------------------------------- commands


def _command_demo(args) -> int:
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out: {out} exists and is not a directory")
    started = time.perf_counter()

    import jax
    import numpyro  # noqa: F401  # before arviz (see the project's API notes)

    from bicrl.analysis.convergence import convergence, format_convergence
    from bicrl.analysis.plots import figure1
    from bicrl.analysis.summary import posterior_mean_constraints, summary_table
    from bicrl.io import posterior_writer
    from bicrl.io.atomic_writes import atomic_write_all
    from bicrl.model.demonstrations import simulate_boltzmann_demonstrations
    from bicrl.model.gridworld import paper_gridworld
    from bicrl.samplers.registry import log_likelihood_evaluations, recorded_settings, run_sampler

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
    penalty_prior, constraint_prior = _parse_priors(DEFAULT_PENALTY_PRIOR, DEFAULT_CONSTRAINT_PRIOR)
    print(
        f"BICRL demo (paper Figure 1): 8 x 10 gridworld, {DEMO_TRAJECTORIES} trajectories "
        f"({demonstrations.n_pairs} pairs), seed {args.seed}"
    )
    spec = KERNELS[DEFAULT_SAMPLER]
    print(
        f"Sampling: {DEFAULT_SAMPLER}, {DEFAULT_CHAINS} chains x ({spec.default_warmup} warm-up + "
        f"{spec.default_samples}) sweeps, constraint prior {DEFAULT_CONSTRAINT_PRIOR} (compiling first)...",
        flush=True,
    )
    sampling_started = time.perf_counter()
    mcmc = run_sampler(
        DEFAULT_SAMPLER,
        environment.mdp,
        demonstrations,
        seed=args.seed,
        num_samples=spec.default_samples,
        num_warmup=spec.default_warmup,
        num_chains=DEFAULT_CHAINS,
        beta=DEMO_BETA,
        penalty_prior=penalty_prior,
        constraint_prior=constraint_prior,
    )
    mcmc.get_samples()["penalty"].block_until_ready()
    sampling_time = time.perf_counter() - sampling_started

    settings = {
        **recorded_settings(DEFAULT_SAMPLER, {}),
        "steps": spec.default_samples,
        "warmup": spec.default_warmup,
        "chains": DEFAULT_CHAINS,
        "beta": DEMO_BETA,
        "penalty_prior": DEFAULT_PENALTY_PRIOR,
        "constraint_prior": DEFAULT_CONSTRAINT_PRIOR,
    }
    extra = {
        "command": "bicrl demo",
        "environment": "paper_gridworld()",
        "demonstrations": f"{DEMO_TRAJECTORIES} simulated Boltzmann trajectories, beta {DEMO_BETA}",
    }
    tree = _posterior_tree(mcmc, environment, DEFAULT_SAMPLER, settings, args.seed, extra)
    verdict_text = _judge_convergence(tree, str(out / "posterior.nc"))
    print()
    print(_report(tree, environment.grid_shape, environment.true_constraints))
    print()
    print(verdict_text)
    print(f"({sampling_time:.2f} s sampling, compilation included)")

    # The paper's sampler and prior, given as many likelihood evaluations per chain (capped).
    evaluations = log_likelihood_evaluations(DEFAULT_SAMPLER, environment.mdp.n_states, {}, beta_prior=True) * (
        spec.default_samples + spec.default_warmup
    )
    paper_steps = int(min(evaluations, DEMO_PAPER_MAX_STEPS))
    print()
    print(
        f"For comparison, the paper's Grid Walk (flip ratio {DEMO_FLIP_RATIO:g}, step {DEMO_STEP_SIZE:g}, "
        f"prior {PAPER_CONSTRAINT_PRIOR}, all bits off at the start), {DEFAULT_CHAINS} chains x {paper_steps} steps:",
        flush=True,
    )
    paper_started = time.perf_counter()
    paper_mcmc = run_sampler(
        "gridwalk",
        environment.mdp,
        demonstrations,
        seed=args.seed,
        num_samples=paper_steps,
        num_chains=DEFAULT_CHAINS,
        beta=DEMO_BETA,
        penalty_prior=penalty_prior,
        constraint_prior=_parse_priors(DEFAULT_PENALTY_PRIOR, PAPER_CONSTRAINT_PRIOR)[1],
        flip_ratio=DEMO_FLIP_RATIO,
        step_size=DEMO_STEP_SIZE,
    )
    paper_mcmc.get_samples()["penalty"].block_until_ready()
    paper_time = time.perf_counter() - paper_started
    paper_tree = _posterior_tree(paper_mcmc, environment, "gridwalk", {}, args.seed, {})
    paper_verdict = convergence(paper_tree)
    paper_penalty = float(paper_tree["posterior"]["penalty"].mean())
    print(
        f"  E[penalty] {paper_penalty:.2f} (default sampler: {float(tree['posterior']['penalty'].mean()):.2f}); "
        f"{format_convergence(paper_verdict).splitlines()[0]}"
    )
    print(f"  verdict: {'converged' if paper_verdict.converged else 'NOT converged: ' + paper_verdict.cause}")
    print(f"  ({paper_time:.2f} s sampling, compilation included)")

    figure = figure1(posterior_mean_constraints(tree), environment, demonstrations)
    table = summary_table(tree)
    writers = (posterior_writer(tree), table.to_csv, lambda temporary: figure.savefig(temporary, dpi=150))
    atomic_write_all([(out / name, write) for name, write in zip(DEMO_OUTPUT_FILES, writers, strict=True)])
    print()
    total_time = time.perf_counter() - started
    print(f"Wall time: {total_time:.2f} s total")
    print(f"Wrote {out / 'posterior.nc'}, {out / 'summary.csv'}, {out / 'figure1.png'}")
    return 0


def _command_simulate(args) -> int:
    from bicrl.io import read_environment, write_demonstrations

    out = _check_output_file(Path(args.out), "--out")
    environment = read_environment(args.env)
    if environment.true_constraints is None or environment.true_penalty is None:
        missing = "true_constraints" if environment.true_constraints is None else "true_penalty"
        raise UsageError(f"{args.env}: {missing}: needed to simulate an expert (add it to the environment file)")
    starts = np.asarray(environment.start_states)
    if np.all(np.asarray(environment.mdp.terminal)[starts]):
        raise UsageError(f"{args.env}: start: every start state is terminal, so trajectories would be empty")
    # Rollouts hold (trajectories, max length) states, actions, flags and two uniforms, and copies of them.
    max_length = args.max_length if args.max_length is not None else 10 * environment.mdp.n_states
    _check_memory(
        "--trajectories",
        f"{args.trajectories} trajectories of up to {max_length} steps",
        2 * 17 * args.trajectories * max_length,
    )

    import jax

    from bicrl.model.demonstrations import simulate_boltzmann_demonstrations

    demonstrations = simulate_boltzmann_demonstrations(
        jax.random.key(args.seed),
        environment.mdp,
        environment.true_constraints.astype(int),
        environment.true_penalty,
        args.beta,
        args.trajectories,
        environment.start_states,
        max_length=args.max_length,
    )
    write_demonstrations(out, demonstrations, environment)
    print(f"Wrote {out}: {args.trajectories} trajectories, {demonstrations.n_pairs} state-action pairs")
    return 0


def _read_positions(patterns: list[str], environment, env_path):
    """Demonstrations from ``--positions`` files (rule in :mod:`bicrl.model.positions`)."""
    from bicrl.io.positions import position_file_paths, read_position_files
    from bicrl.model.pointmass import PointMassEnvironment
    from bicrl.model.positions import positions_to_demonstrations

    if not isinstance(environment, PointMassEnvironment):
        raise UsageError(f'--positions: needs a pointmass environment, {env_path} is not "type": "pointmass"')
    try:
        paths = position_file_paths(patterns)
    except ValueError as error:
        raise UsageError(f"--positions: {error}") from error
    trajectories = read_position_files(paths)  # errors name the file and the line
    try:
        return positions_to_demonstrations(trajectories, environment)
    except ValueError as error:
        raise UsageError(f"--positions: {error}") from error


def _run_identity(args, sampler) -> dict:
    """What makes two ``infer`` runs the same Markov chain (a resume must match it)."""
    from bicrl.checkpoint import file_digest

    return {
        "bicrl": __version__,
        "sampler": args.sampler,
        "sampler_settings": sampler.settings(args),
        "steps": args.steps,
        "warmup": args.warmup,
        "chains": args.chains,
        "seed": args.seed,
        "beta": args.beta,
        "penalty_prior": args.penalty_prior,
        "constraint_prior": args.constraint_prior,
        "input_sha256": [file_digest(path) for path in _input_files(args)],
    }


def _input_files(args) -> list[str]:
    if args.positions is None:
        return [args.env, args.demos]
    from bicrl.io.positions import position_file_paths

    return [args.env, *[str(path) for path in position_file_paths(args.positions)]]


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


def _expected_run(args, n_states: int, penalty_prior, constraint_prior):
    """What a checkpoint of this run must hold (:mod:`bicrl.checkpoint_checks`)."""
    import numpyro.distributions as dist

    from bicrl.checkpoint_checks import ExpectedRun, SiteSupport

    sites = {
        "constraints": SiteSupport(True, (n_states,), lambda bits: (bits == 0) | (bits == 1), "0 or 1"),
        "penalty": SiteSupport(
            False, (), lambda values: penalty_prior.support(values), f"the support of {args.penalty_prior}"
        ),
    }
    if isinstance(constraint_prior, dist.Beta):
        sites["constraint_probability"] = SiteSupport(False, (), lambda values: (values >= 0) & (values <= 1), "[0, 1]")
    # HMC kernels keep the continuous sites unconstrained in their state: only the bits can be checked there.
    state_sites = {"constraints": sites["constraints"]} if KERNELS[args.sampler].hmc else None
    return ExpectedRun(
        total_steps=args.warmup + args.steps,
        first_kept_step=args.warmup,
        num_chains=args.chains,
        sites=sites,
        state_sites=state_sites,
    )


def _command_infer(args) -> int:
    from bicrl.checkpoint import checkpoint_path
    from bicrl.io.atomic_writes import remove_stale_temporaries
    from bicrl.output_lock import output_lock

    _check_kernel_options(args)
    _check_checkpoint_interval(args)
    penalty_prior, constraint_prior = _parse_priors(args.penalty_prior, args.constraint_prior)
    out = _check_output_file(Path(args.out), "--out")
    # One writer per output: a second run of the same --out is refused here, before it reads anything.
    with output_lock(out):
        # Temporaries a killed run (kill -9) left behind; none is a live writer's, since we hold the lock.
        for path in (out, checkpoint_path(out)):
            remove_stale_temporaries(path)
        return _infer_holding_the_lock(args, out, penalty_prior, constraint_prior)


def _infer_holding_the_lock(args, out: Path, penalty_prior, constraint_prior) -> int:
    from bicrl.io import read_demonstrations, read_environment, write_posterior

    environment = read_environment(args.env)
    if args.positions is not None:
        demonstrations = _read_positions(args.positions, environment, args.env)
    else:
        demonstrations = read_demonstrations(args.demos, environment)
    # Every kept draw holds S constraint bits and a few float32 scalars; the posterior file is built from copies.
    n_states = environment.mdp.n_states
    _check_memory(
        "--steps",
        f"{args.steps} draws x {args.chains} chain(s) x {n_states} states",
        3 * 4 * args.steps * args.chains * (n_states + 4),
    )

    sampler = SAMPLERS[args.sampler]
    identity = _run_identity(args, sampler)
    import numpyro  # noqa: F401  # before arviz (see the project's API notes)

    from bicrl.checkpoint import remove_checkpoint, run_with_checkpoints
    from bicrl.compile_notice import compiling_notice

    started = time.perf_counter()
    with compiling_notice(_compiling_message(n_states)):
        outcome = run_with_checkpoints(
            lambda: sampler.run(environment.mdp, demonstrations, args, penalty_prior, constraint_prior),
            out,
            identity,
            checkpoint_every=args.checkpoint_every,
            resume=args.resume,
            progress_bar=sys.stderr.isatty(),
            expected=_expected_run(args, n_states, penalty_prior, constraint_prior),
        )
    mcmc = outcome.mcmc
    elapsed = time.perf_counter() - started
    if outcome.interrupted and not mcmc.get_samples(group_by_chain=True):
        print("bicrl: interrupted before the first kept draw; resume with --resume", file=sys.stderr)
        return exit_status_of(outcome.interrupt)
    settings = {
        **sampler.settings(args),
        "steps": args.steps,
        "warmup": args.warmup,
        "chains": args.chains,
        "beta": args.beta,
        "penalty_prior": args.penalty_prior,
        "constraint_prior": args.constraint_prior,
    }
    source = "positions " + " ".join(args.positions) if args.positions is not None else str(args.demos)
    extra = {"command": "bicrl infer", "environment": str(args.env), "demonstrations": source}
    if outcome.interrupted:
        extra = {**extra, "complete": "no: interrupted; continue with bicrl infer ... --resume"}
    tree = _posterior_tree(mcmc, environment, args.sampler, settings, args.seed, extra)
    verdict_text = _judge_convergence(tree, str(out))
    write_posterior(out, tree)
    if outcome.interrupted:
        kept = mcmc.get_samples(group_by_chain=True)["penalty"].shape[1]
        print(f"bicrl: interrupted: wrote {out} with {kept} draws per chain; resume with --resume", file=sys.stderr)
        return exit_status_of(outcome.interrupt)
    remove_checkpoint(out)
    chains = "chain" if args.chains == 1 else "chains"
    print(
        f"Wrote {out}: {args.sampler}, {args.chains} {chains} x {args.steps} draws "
        f"from {demonstrations.n_pairs} pairs in {elapsed:.2f} s"
    )
    print(verdict_text)
    return 0


def _command_active(args) -> int:
    # Active learning (Algorithm 2) lives in bicrl.active_cli; only the options are parsed here.
    from bicrl.active_cli import run_active_command

    penalty_prior, constraint_prior = _parse_priors(args.penalty_prior, args.constraint_prior)
    return run_active_command(args, penalty_prior, constraint_prior)


def _command_compare(args) -> int:
    # The comparison lives in bicrl.compare; only the options are checked here.
    penalty_prior, constraint_prior = _parse_priors(args.penalty_prior, args.constraint_prior)
    if args.out is not None:
        out = _check_output_file(Path(args.out), "--out")
        if out.suffix == ".csv":
            raise UsageError(f"--out: name the Markdown table (TABLE.md); its CSV is written beside it, got {out}")
    import numpyro  # noqa: F401  # before arviz (see the project's API notes)

    from bicrl.compare import run_compare_command

    return run_compare_command(args, penalty_prior, constraint_prior)


def _command_summarize(args) -> int:
    from bicrl.io import grid_shape_of_posterior, read_environment, read_posterior

    environment = read_environment(args.env) if args.env is not None else None
    tree = read_posterior(args.posterior)
    grid_shape = grid_shape_of_posterior(tree)
    n_states = int(np.prod(tree["posterior"]["constraints"].shape[2:]))
    truth = None
    if environment is not None:
        if environment.mdp.n_states != n_states or (
            environment.grid_shape is not None and grid_shape is not None and environment.grid_shape != grid_shape
        ):
            shape = f"{grid_shape[0]} x {grid_shape[1]} grid" if grid_shape else f"{n_states} states"
            raise UsageError(f"{args.env}: does not match {args.posterior} (its posterior is over a {shape})")
        truth = environment.true_constraints
    attrs = tree.attrs
    posterior = tree["posterior"]
    print(
        f"{args.posterior}: sampler {attrs.get('sampler', '?')}, {posterior.sizes['chain']} chain(s) x "
        f"{posterior.sizes['draw']} draws, seed {attrs.get('seed', '?')}, bicrl {attrs.get('bicrl_version', '?')}"
    )
    print()
    print(_report(tree, grid_shape, truth))
    if posterior.sizes["draw"] > 0:
        print()
        print(_judge_convergence(tree, str(args.posterior)))
    if environment is not None and truth is None:
        print()
        print(f"({args.env} has no true_constraints: no metrics)")
    return 0


# --------------------------------------------------------------------------- files read and written

DEMO_OUTPUT_FILES = ("posterior.nc", "summary.csv", "figure1.png")
"""What ``bicrl demo`` writes into ``--out DIR``, all-or-nothing."""


def _environment_inputs(env) -> list:
    from bicrl.io import environment_files
    from bicrl.io.atomic_writes import NamedPath

    env_path, *arrays = environment_files(env)
    return [
        NamedPath("--env", env_path),
        *(NamedPath("--env", path, f"the transitions of {env_path}") for path in arrays),
    ]


def _demo_files(args):
    from bicrl.io.atomic_writes import NamedPath

    return [NamedPath("--out", Path(args.out) / name) for name in DEMO_OUTPUT_FILES], []


def _simulate_files(args):
    from bicrl.io.atomic_writes import NamedPath

    return [NamedPath("--out", Path(args.out))], _environment_inputs(args.env)


def _infer_files(args):
    from bicrl.checkpoint import checkpoint_path
    from bicrl.io.atomic_writes import NamedPath
    from bicrl.io.positions import position_file_paths
    from bicrl.output_lock import lock_path

    out = Path(args.out)
    # A checkpoint is written beside --out on Ctrl-C even without --checkpoint-every; --resume reads it back.
    outputs = [
        NamedPath("--out", out),
        NamedPath("--out", checkpoint_path(out), f"the checkpoint of {out}"),
        NamedPath("--out", lock_path(out), f"the lock file of {out}"),
    ]
    inputs = _environment_inputs(args.env)
    if args.positions is None:
        inputs.append(NamedPath("--demos", Path(args.demos)))
    else:
        try:
            inputs += [NamedPath("--positions", path) for path in position_file_paths(args.positions)]
        except ValueError:
            pass  # reading the positions reports it, naming --positions
    return outputs, inputs


def _compare_files(args):
    from bicrl.io.atomic_writes import NamedPath

    inputs = [*_environment_inputs(args.env), NamedPath("--demos", Path(args.demos))]
    if args.out is None:
        return [], inputs
    out = Path(args.out)
    return [
        NamedPath("--out", out),
        NamedPath("--out", out.with_suffix(".csv"), f"the CSV written beside {out}"),
    ], inputs


def _active_files(args):
    from bicrl.active_cli import OUTPUT_FILES
    from bicrl.io.atomic_writes import NamedPath

    inputs = [*_environment_inputs(args.env), NamedPath("--demos", Path(args.demos))]
    if args.replay is not None:
        inputs.append(NamedPath("--replay", Path(args.replay)))
    return [NamedPath("--out", Path(args.out) / name) for name in OUTPUT_FILES], inputs


_FILES_OF_COMMAND = {
    "demo": _demo_files,
    "simulate": _simulate_files,
    "infer": _infer_files,
    "compare": _compare_files,
    "active": _active_files,
    "summarize": lambda args: ([], []),  # it only prints
}
"""``files(args) -> (outputs, inputs)`` of every command, as :class:`bicrl.io.atomic_writes.NamedPath` lists:
every file it writes (derived ones included) and every file it reads. :func:`main` refuses, before the
command runs, an output that is an input, a directory or a special file."""


def _check_files(args) -> None:
    from bicrl.io.atomic_writes import check_outputs

    check_outputs(*_FILES_OF_COMMAND[args.command](args))


# --------------------------------------------------------------------------- parser


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``bicrl`` (errors raise :class:`UsageError`)."""
    parser = _Parser(prog="bicrl", description="Bayesian inverse constrained reinforcement learning (BICRL).")
    parser.add_argument("--version", action="version", version=f"bicrl {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    shown = {"formatter_class": _HelpFormatter}

    demo = commands.add_parser("demo", help="the paper's Figure 1 run, end to end", **shown)
    demo.add_argument("--out", default="bicrl-demo", metavar="DIR", help="output folder")
    demo.add_argument("--seed", type=_seed, default=0, help="seed of the demonstrations and the sampler")
    demo.set_defaults(handler=_command_demo)

    simulate = commands.add_parser(
        "simulate", help="simulate Boltzmann demonstrations of the true constraints", **shown
    )
    simulate.add_argument("--env", required=True, metavar="ENV.json", help="needs true_constraints and true_penalty")
    simulate.add_argument("--trajectories", type=_integer_at_least(1), required=True, metavar="N", help="how many")
    simulate.add_argument(
        "--beta", type=_finite_float(positive=False), required=True, metavar="B", help="rationality of the expert"
    )
    simulate.add_argument("--seed", type=_seed, required=True, metavar="S", help="seed of jax.random.key")
    simulate.add_argument("--out", required=True, metavar="DEMOS.csv", help="output file")
    simulate.add_argument(
        "--max-length", type=_integer_at_least(1), default=None, metavar="L", help="cut trajectories (default 10 S)"
    )
    simulate.set_defaults(handler=_command_simulate)

    infer = commands.add_parser("infer", help="sample the posterior over constraints and penalty", **shown)
    infer.add_argument("--env", required=True, metavar="ENV.json", help="the environment")
    data = infer.add_mutually_exclusive_group(required=True)
    data.add_argument("--demos", metavar="DEMOS.csv", help="the demonstrations (state-action pairs)")
    data.add_argument(
        "--positions",
        nargs="+",
        metavar="'DIR/*.csv'",
        help="continuous trajectories instead of --demos (pointmass ENV.json only): CSV files or quoted globs, "
        "one trajectory a file, rows x,y in [0, 1]^2, optional header x,y. Each position maps to its nearest grid "
        "state; each step to the action whose successor lies nearest the next position, among the actions that "
        "leave the cell (a step longer than the fastest action gives that one best action; a step within one "
        "cell gives no pair); a trajectory ends at its first goal state",
    )
    infer.add_argument("--out", required=True, metavar="POSTERIOR.nc", help="output file (ArviZ DataTree, netCDF)")
    infer.add_argument(
        "--sampler",
        choices=SAMPLER_NAMES,
        default=DEFAULT_SAMPLER,
        help="MCMC kernel (compare them with bicrl compare; gridwalk is the paper's)",
    )
    infer.add_argument(
        "--steps",
        type=_integer_at_least(1),
        default=None,
        help=(
            f"kept draws per chain (default {KERNELS['gibbs'].default_samples} sweeps for gibbs, "
            f"{KERNELS['gridwalk'].default_samples} steps otherwise)"
        ),
    )
    infer.add_argument(
        "--warmup",
        type=_integer_at_least(0),
        default=None,
        help="discarded draws per chain (default 200 for gibbs, dhmcgibbs and mixedhmc; 0 otherwise)",
    )
    infer.add_argument(
        "--chains",
        type=_integer_at_least(1),
        default=DEFAULT_CHAINS,
        help="chains, started apart so that R-hat can tell whether they agree: batched by the kernel "
        "(gibbs, gridwalk, informed, tempered, multiflip) or under jax.vmap (dhmcgibbs, mixedhmc)",
    )
    infer.add_argument("--seed", type=_seed, default=0, help="seed of jax.random.key")
    infer.add_argument("--beta", type=_finite_float(positive=False), default=1.0, help="demonstrator rationality")
    infer.add_argument(
        "--penalty-prior", default=DEFAULT_PENALTY_PRIOR, metavar="DIST", help="numpyro distribution with support <= 0"
    )
    infer.add_argument(
        "--constraint-prior", default=DEFAULT_CONSTRAINT_PRIOR, metavar="DIST", help="Bernoulli(p) or Beta(a, b)"
    )
    infer.add_argument(
        "--flip-ratio",
        type=_finite_float(positive=True),
        default=None,
        help="bit flips per penalty move (gridwalk, tempered: default 20; informed, multiflip: default 4)",
    )
    infer.add_argument(
        "--step-size",
        type=_finite_float(positive=True),
        default=None,
        help="sd of the penalty proposal (gridwalk, informed, tempered, multiflip: default 1)",
    )
    infer.add_argument(
        "--flip-scale",
        type=_fraction,
        default=None,
        help="multiflip only: scale in (0, 1] of every bit's flip probability (default 0.5)",
    )
    infer.add_argument(
        "--penalty-jump",
        type=_probability,
        default=None,
        metavar="P",
        help="informed, tempered, multiflip: share of penalty moves drawn from the prior (default 0; multiflip 0.5)",
    )
    infer.add_argument(
        "--modified", action="store_true", help="dhmcgibbs only: the Metropolised (modified) Gibbs proposal"
    )
    infer.add_argument(
        "--temperatures",
        type=_temperature_ladder,
        default=None,
        metavar="1,T1,...,0",
        help="tempered only: likelihood temperatures 1 = t0 > t1 > ... >= 0 (default 1,0.3,0.1,0)",
    )
    # bicrl.samplers.INIT_STRATEGIES, spelt out so that --help need not import JAX.
    infer.add_argument(
        "--init",
        choices=("all_off", "prior"),
        default=None,
        help="start of each chain (default: prior draws for gibbs, all bits off otherwise)",
    )
    infer.add_argument(
        "--checkpoint-every",
        type=_integer_at_least(1),
        default=None,
        metavar="N",
        help="every N steps, save the draws and the sampler state atomically to POSTERIOR.nc.checkpoint.npz",
    )
    infer.add_argument(
        "--resume",
        action="store_true",
        help="continue the run saved in POSTERIOR.nc.checkpoint.npz (same options and input files required)",
    )
    infer.set_defaults(handler=_command_infer)

    compare = commands.add_parser(
        "compare", help="run every sampler kernel on one problem: speed, ESS, R-hat, accuracy", **shown
    )
    compare.add_argument("--env", required=True, metavar="ENV.json", help="the environment")
    compare.add_argument("--demos", required=True, metavar="DEMOS.csv", help="the demonstrations")
    compare.add_argument(
        "--out", default=None, metavar="TABLE.md", help="write the Markdown table here and a CSV beside it (TABLE.csv)"
    )
    compare.add_argument(
        "--samplers", type=_sampler_list, default=SAMPLER_NAMES, metavar="A,B", help="which kernels (default all)"
    )
    compare.add_argument("--steps", type=_integer_at_least(10), default=1000, help="kept draws per chain")
    compare.add_argument(
        "--warmup", type=_integer_at_least(0), default=None, help="discarded draws per chain (default: as infer)"
    )
    compare.add_argument("--chains", type=_integer_at_least(2), default=4, help="chains (R-hat needs several)")
    compare.add_argument("--seed", type=_seed, default=0, help="seed of jax.random.key (the same starts for all)")
    compare.add_argument("--beta", type=_finite_float(positive=False), default=1.0, help="demonstrator rationality")
    compare.add_argument(
        "--penalty-prior", default=DEFAULT_PENALTY_PRIOR, metavar="DIST", help="numpyro distribution with support <= 0"
    )
    compare.add_argument(
        "--constraint-prior", default=DEFAULT_CONSTRAINT_PRIOR, metavar="DIST", help="Bernoulli(p) or Beta(a, b)"
    )
    compare.add_argument("--init", choices=("all_off", "prior"), default="prior", help="start of each chain")
    compare.set_defaults(handler=_command_compare)

    summarize = commands.add_parser("summarize", help="summary, posterior-mean map and metrics of a posterior", **shown)
    summarize.add_argument("posterior", metavar="POSTERIOR.nc", help="written by bicrl infer or bicrl demo")
    summarize.add_argument("--env", default=None, metavar="ENV.json", help="adds metrics when it has true constraints")
    summarize.set_defaults(handler=_command_summarize)

    active = commands.add_parser("active", help="active constraint learning: query the expert where unsure", **shown)
    active.add_argument("--env", required=True, metavar="ENV.json", help="its true constraints simulate the expert")
    active.add_argument("--demos", required=True, metavar="DEMOS.csv", help="the initial demonstrations")
    active.add_argument("--queries", type=_integer_at_least(0), required=True, metavar="M_Q", help="queries")
    active.add_argument("--per-query", type=_integer_at_least(1), required=True, metavar="M_D", help="pairs a query")
    active.add_argument("--strategy", choices=("variance", "random"), default="variance", help="which state to ask")
    active.add_argument("--out", required=True, metavar="DIR", help="output folder (rounds, queries, posterior)")
    active.add_argument("--seed", type=_seed, default=0, help="seed of the sampler, ties and the expert")
    active.add_argument("--steps", type=_integer_at_least(1), default=4000, help="Grid-Walk steps per round")
    active.add_argument("--beta", type=_finite_float(positive=False), default=1.0, help="demonstrator rationality")
    active.add_argument(
        "--expert-beta", type=_finite_float(positive=False), default=None, help="simulated expert's (default --beta)"
    )
    active.add_argument(
        "--replay", default=None, metavar="QUERIES.csv", help="answer from a recorded queries.csv instead"
    )
    active.add_argument(
        "--penalty-prior", default=DEFAULT_PENALTY_PRIOR, metavar="DIST", help="numpyro distribution with support <= 0"
    )
    active.add_argument(
        "--constraint-prior", default=DEFAULT_CONSTRAINT_PRIOR, metavar="DIST", help="Bernoulli(p) or Beta(a, b)"
    )
    active.add_argument(
        "--flip-ratio", type=_finite_float(positive=True), default=DEMO_FLIP_RATIO, help="bit flips per penalty move"
    )
    active.add_argument(
        "--step-size", type=_finite_float(positive=True), default=DEMO_STEP_SIZE, help="sd of the penalty proposal"
    )
    active.add_argument("--init", choices=("all_off", "prior"), default="all_off", help="start of round 0")
    active.set_defaults(handler=_command_active)
    return parser


def _one_line(message: str) -> str:
    return " ".join(str(message).split())


def _compiling_message(n_states: int) -> str:
    """The notice printed while the sampler compiles (see :mod:`bicrl.compile_notice`)."""
    from bicrl.compilation_cache import active_cache_dir

    folder = active_cache_dir()
    kept = f"kept in {folder} for later runs" if folder is not None else "not kept: the cache is off"
    return (
        f"bicrl: compiling the sampler for {n_states} states (once per problem size and settings, "
        f"typically 20-60 s; {kept})..."
    )


def _spread_chains_over_cores(args) -> None:
    """Let JAX see one CPU device per core (up to the chains a command runs), so that chains run side by side.

    It must run before anything starts JAX's backend (reading an environment makes arrays):
    XLA reads the device count once. Called again in a process where JAX runs already (the
    tests call :func:`main` in-process), it changes nothing there. No-op on accelerators.
    """
    chains = DEFAULT_CHAINS if args.command == "demo" else getattr(args, "chains", 1)
    if chains > 1 and "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        import numpyro

        numpyro.set_host_device_count(min(chains, os.cpu_count() or 1))


def main(argv=None) -> int:
    """Run ``bicrl`` with ``argv`` (default ``sys.argv[1:]``); return the exit status.

    SIGTERM is handled as Ctrl-C (:mod:`bicrl.termination`): ``infer`` writes what it has
    and a checkpoint, and the exit status is 143. A reader that goes away
    (``bicrl summarize ... | head``) ends the command quietly with status 141.

    Returns
    -------
    int
        0 on success, 2 on bad input (after one line on stderr), 1 on a library's
        runtime error (one line), 130 on Ctrl-C, 143 on SIGTERM, 141 on a broken pipe.
    """
    parser = build_parser()
    status = EXIT_USAGE
    try:
        with sigterm_as_interrupt():
            args = parser.parse_args(argv)
            _spread_chains_over_cores(args)
            enable_compilation_cache()
            if args.command is None:
                commands = ("demo", "simulate", "infer", "summarize", "active", "compare")
                raise UsageError(f"a command is required: {', '.join(commands)}")
            _check_files(args)
            status = args.handler(args)
            sys.stdout.flush()  # here, where a reader gone away is a BrokenPipeError handled below, not at exit
            return status
    except SystemExit as exit_request:  # --help and --version
        return exit_request.code if isinstance(exit_request.code, int) else 0
    except BrokenPipeError:
        return _quiet_broken_pipe()
    except (UsageError, ValueError) as error:
        message = str(error)
    except OSError as error:
        message = f"{error.filename}: {error.strerror}" if error.filename and error.strerror else str(error)
    except (RuntimeError, MemoryError) as error:
        # A library's error that no check caught (netCDF's "HDF error", XLA's RESOURCE_EXHAUSTED): one line.
        message, status = f"{type(error).__name__}: {error}", EXIT_FAILURE
    except KeyboardInterrupt as interrupt:
        status = exit_status_of(interrupt)
        print("bicrl: interrupted" if status == EXIT_INTERRUPTED else "bicrl: terminated", file=sys.stderr)
        return status
    print(f"bicrl: error: {_one_line(message)}", file=sys.stderr)
    return status


def _quiet_broken_pipe() -> int:
    """After stdout's reader went away: point stdout at /dev/null, so that the exit's flush cannot fail again.

    As the Python documentation recommends (signal module, "Note on SIGPIPE").
    """
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):  # stdout replaced by something without a descriptor
        pass
    return EXIT_BROKEN_PIPE


if __name__ == "__main__":
    sys.exit(main())
