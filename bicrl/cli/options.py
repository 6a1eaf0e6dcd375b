"""What the commands' options share: the usage error, argparse types, defaults, priors and kernel options.

Nothing here imports JAX (``--help`` and usage errors stay instant): a type that needs the
library imports it only when its option is given. Kernel names, defaults and settings come
from :mod:`bicrl.samplers.registry`, the one registry, and so do the help texts that name
the kernels an option applies to (:func:`kernel_option_help`, :func:`per_kernel`).
"""

from __future__ import annotations

import argparse
import math

from bicrl.samplers.registry import DEFAULT_KERNEL, KERNEL_NAMES, KERNELS, kernels_with_setting, setting_defaults
from bicrl.samplers.run_settings import MAX_SEED
from bicrl.samplers.source_signatures import module_constant

__all__ = [
    "DEFAULT_CHAINS",
    "DEFAULT_CONSTRAINT_PRIOR",
    "DEFAULT_PENALTY_PRIOR",
    "DEFAULT_PENALTY_SPREAD_PRIOR",
    "DEFAULT_SAMPLER",
    "HelpFormatter",
    "INIT_STRATEGIES",
    "INIT_WORDS",
    "KERNEL_OPTIONS",
    "PAPER_CONSTRAINT_PRIOR",
    "PAPER_FLIP_RATIO",
    "PAPER_STEP_SIZE",
    "Parser",
    "TASK_PENALTIES",
    "UsageError",
    "add_prior_options",
    "check_kernel_options",
    "finite_float",
    "fraction",
    "integer_at_least",
    "kernel_default",
    "kernel_option_help",
    "kernel_settings",
    "parse_penalty_spread_prior",
    "parse_priors",
    "per_kernel",
    "probability",
    "sampler_list",
    "seed",
    "temperature_ladder",
]

# The priors' defaults are the Python API's (bicrl.model.priors), read from its source: importing
# it would import JAX.
DEFAULT_PENALTY_PRIOR = module_constant("bicrl.model.priors", "DEFAULT_PENALTY_PRIOR")
DEFAULT_CONSTRAINT_PRIOR = module_constant("bicrl.model.priors", "DEFAULT_CONSTRAINT_PRIOR")
PAPER_CONSTRAINT_PRIOR = module_constant("bicrl.model.priors", "PAPER_CONSTRAINT_PRIOR")
DEFAULT_PENALTY_SPREAD_PRIOR = module_constant("bicrl.model.priors", "DEFAULT_PENALTY_SPREAD_PRIOR")
# bicrl.model.tasks.TASK_PENALTIES (--task-penalties' choices), read from its source likewise.
TASK_PENALTIES = module_constant("bicrl.model.tasks", "TASK_PENALTIES")
DEFAULT_SAMPLER = DEFAULT_KERNEL
DEFAULT_CHAINS = 4
# The paper's Grid Walk (Section 4.1): bit flips per penalty move and the penalty proposal's sd.
PAPER_FLIP_RATIO = 20.0
PAPER_STEP_SIZE = 1.0
# bicrl.samplers.initialization.INIT_STRATEGIES, read from its source: importing it would import JAX.
INIT_STRATEGIES = module_constant("bicrl.samplers.initialization", "INIT_STRATEGIES")
# How --help says each start strategy (bicrl.samplers.initialization).
INIT_WORDS = {"prior": "prior draws", "all_off": "all bits off"}
_FLOAT32_MAX = 3.4028234663852886e38


class UsageError(Exception):
    """Bad input: reported as one line on stderr, exit status 2."""


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors become :class:`UsageError` (one line, no usage dump)."""

    def error(self, message):
        raise UsageError(message.removeprefix("argument "))


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Show defaults in ``--help``, except for required options and those without one."""

    def _get_help_string(self, action):
        if action.required or action.default is None:
            return action.help
        return super()._get_help_string(action)


# --------------------------------------------------------------------------- option types


def integer_at_least(minimum: int, maximum: int | None = None):
    """The argparse type of an integer in ``[minimum, maximum]`` (no upper bound by default)."""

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


def finite_float(positive: bool):
    """The argparse type of a finite number ``>= 0`` (``> 0`` if ``positive``) that float32 can hold."""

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


# The library's bound (jax.random.key silently truncates larger seeds), checked here to name --seed.
seed = integer_at_least(0, MAX_SEED)


def temperature_ladder(text: str) -> tuple[float, ...]:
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


def fraction(text: str) -> float:
    """A number in (0, 1]."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r:.40}") from None
    if not 0.0 < value <= 1.0:  # also refuses nan
        raise argparse.ArgumentTypeError(f"must lie in (0, 1], got {text!r:.40}")
    return value


def probability(text: str) -> float:
    """A number in [0, 1]."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r:.40}") from None
    if not 0.0 <= value <= 1.0:  # also refuses nan
        raise argparse.ArgumentTypeError(f"must lie in [0, 1], got {text!r:.40}")
    return value


def sampler_list(text: str) -> tuple[str, ...]:
    """``"gridwalk,informed"`` -> the named samplers, in that order."""
    names = tuple(part.strip() for part in text.split(","))
    unknown = [name for name in names if name not in KERNEL_NAMES]
    if unknown or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"must be distinct names among {','.join(KERNEL_NAMES)}, got {text!r:.60}")
    return names


# --------------------------------------------------------------------------- priors


def add_prior_options(parser: argparse.ArgumentParser) -> None:
    """``--penalty-prior`` and ``--constraint-prior``, as every sampling command has them."""
    parser.add_argument(
        "--penalty-prior", default=DEFAULT_PENALTY_PRIOR, metavar="DIST", help="numpyro distribution with support <= 0"
    )
    parser.add_argument(
        "--constraint-prior", default=DEFAULT_CONSTRAINT_PRIOR, metavar="DIST", help="Bernoulli(p) or Beta(a, b)"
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


def parse_penalty_spread_prior(text: str):
    """The prior of the tasks' penalty spread, from ``--penalty-spread-prior``'s text.

    Raises
    ------
    UsageError
        ``"--penalty-spread-prior: ..."``: not a distribution, or one without positive support.
    """
    from bicrl.model.priors import validate_spread_prior

    return _parse_prior(text, "--penalty-spread-prior", validate_spread_prior)


def parse_priors(penalty_text: str, constraint_text: str):
    """The penalty and constraint priors of these option texts.

    Raises
    ------
    UsageError
        ``"--penalty-prior: ..."`` or ``"--constraint-prior: ..."``.
    """
    from bicrl.model.priors import validate_constraint_prior, validate_penalty_prior

    penalty_prior = _parse_prior(penalty_text, "--penalty-prior", validate_penalty_prior)
    constraint_prior = _parse_prior(constraint_text, "--constraint-prior", validate_constraint_prior)
    return penalty_prior, constraint_prior


def parse_rationality_prior(text: str):
    """The prior of a latent rationality, from ``--beta-prior``'s text.

    Raises
    ------
    UsageError
        ``"--beta-prior: ..."``: not a distribution, or one without positive support.
    """
    from bicrl.model.priors import validate_rationality_prior

    return _parse_prior(text, "--beta-prior", validate_rationality_prior)


def parse_rationality_scale_prior(text: str):
    """The prior of the demonstrators' shared rationality scale, from ``--beta-scale-prior``'s text.

    Raises
    ------
    UsageError
        ``"--beta-scale-prior: ..."``: not a distribution, or one without positive support.
    """
    from bicrl.model.priors import validate_rationality_prior

    return _parse_prior(text, "--beta-scale-prior", validate_rationality_prior)


# --------------------------------------------------------------------------- kernel options

# Kernel options of `infer` by registry setting; the samplers each applies to, and their
# defaults, are those of the kernels with that setting (bicrl.samplers.registry.setting_defaults).
KERNEL_OPTIONS = {
    "flip_ratio": "--flip-ratio",
    "step_size": "--step-size",
    "modified": "--modified",
    "temperatures": "--temperatures",
    "flip_scale": "--flip-scale",
    "penalty_jump": "--penalty-jump",
}


def _number(value) -> str:
    return f"{value:g}"


def _grouped(values: dict) -> dict:
    """Shown value -> the kernels with it, in registry order."""
    groups: dict = {}
    for name, value in values.items():
        groups.setdefault(value, []).append(name)
    return groups


def kernel_option_help(setting: str, text: str, show=_number, with_default: bool = True) -> str:
    """The help of a kernel option, naming the kernels that take ``setting`` and their defaults.

    The kernels and defaults come from the registry (:func:`setting_defaults`), so that a new
    kernel needs no help edited: ``"bit flips per penalty move (gridwalk, tempered: default
    20; informed, multiflip: default 4)"``, or ``"multiflip only: <text> (default 0.5)"`` for
    one kernel. ``show`` writes a default; ``with_default=False`` leaves the defaults out
    (a flag, whose default argparse shows).
    """
    groups = _grouped({name: show(value) for name, value in setting_defaults(setting).items()})
    if sum(len(names) for names in groups.values()) == 1:
        (shown, (name,)), *_ = groups.items()
        return f"{name} only: {text}" + (f" (default {shown})" if with_default else "")
    if not with_default:
        return f"{text} ({', '.join(name for names in groups.values() for name in names)})"
    return f"{text} (" + "; ".join(f"{', '.join(names)}: default {shown}" for shown, names in groups.items()) + ")"


def kernel_default(field: str) -> str:
    """A :class:`~bicrl.samplers.registry.KernelSpec` field's value per kernel, in words (see :func:`per_kernel`).

    ``kernel_default("default_warmup")`` -> ``"400 for gibbs; 200 for dhmcgibbs and mixedhmc; 0 otherwise"``.
    """
    return per_kernel({name: str(getattr(spec, field)) for name, spec in KERNELS.items()})


def per_kernel(values: dict) -> str:
    """``{"gibbs": "200", "gridwalk": "0", ...}`` -> ``"200 for gibbs, dhmcgibbs and mixedhmc; 0 otherwise"``.

    The value most kernels share is said last, as ``otherwise``; the others in the order their
    first kernel is registered.
    """
    groups = _grouped(values)
    if len(groups) == 1:
        return next(iter(groups))
    common = max(groups, key=lambda shown: len(groups[shown]))  # the first of equally common ones
    parts = []
    for shown, names in groups.items():
        if shown != common:
            listed = names[0] if len(names) == 1 else f"{', '.join(names[:-1])} and {names[-1]}"
            parts.append(f"{shown} for {listed}")
    return "; ".join([*parts, f"{common} otherwise"])


def kernel_settings(name: str, args) -> dict:
    """The registry settings of sampler ``name`` given on the command line (unset ones keep its defaults)."""
    settings = {} if getattr(args, "init", None) is None else {"init": args.init}
    for key in KERNEL_OPTIONS:
        value = getattr(args, key, None)
        if value is not None and name in kernels_with_setting(key):
            settings[key] = value
    return settings


def check_kernel_options(args) -> None:
    """Refuse a kernel option given for a sampler it does not apply to; fill in the sampler's warm-up."""
    for key, option in KERNEL_OPTIONS.items():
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
