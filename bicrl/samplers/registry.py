"""The sampler kernels by name: how to build each, how to run its chains, what to record.

======================  ====================================================  ==============
name                    kernel                                                chains run by
======================  ====================================================  ==============
``gridwalk``            :class:`~bicrl.samplers.GridWalk` (the paper's)       the kernel itself
``dhmcgibbs``           NumPyro ``DiscreteHMCGibbs(NUTS(model))``             ``jax.vmap``
``mixedhmc``            NumPyro ``MixedHMC(HMC(model))``                      ``jax.vmap``
``informed``            :class:`~bicrl.samplers.informed.InformedFlip`        the kernel itself
``tempered``            :class:`~bicrl.samplers.tempered.ReplicaExchange`     the kernel itself
``multiflip``           :class:`~bicrl.samplers.multiflip.InformedMultiFlip`  the kernel itself
======================  ====================================================  ==============

"The kernel itself" is ``chain_method="vectorized"``: the kernel gets a batch of keys and
batches its chains (the fastest form on one device); NumPyro's Gibbs-type kernels refuse
it and run under ``chain_method=jax.vmap``. Every kernel starts its chains from the same
points for the same seed: :func:`~bicrl.samplers.initialization.initial_latent_values`
of the same key split (setting ``init``, ``"all_off"`` or ``"prior"``).

This is the one list of kernels: the command line reads its names and flags from here.
A kernel's settings and their defaults are the keyword parameters of its constructor
(after ``model``), read with :func:`inspect.signature` when first needed; the constructor
validates them. Importing this module imports neither JAX nor any kernel (``bicrl --help``
needs neither); a kernel's module is imported when it is built or its settings' values
are read. Which kernels have a setting, and the defaults ``--help`` shows, are read from
the constructor's source instead (:mod:`bicrl.samplers.source_signatures`), so a default
must be a literal or a module constant bound to one.
Adding a kernel is its module and one entry of :data:`KERNELS` (see :mod:`bicrl.samplers`).

The module is about 400 lines on purpose: it is the one list of kernels, each entry with
its cost model beside it (one source of truth), and every function below works from that
list (to look a kernel up by name, build it or run it); split off, a kernel's facts would
live in two places.
"""

from __future__ import annotations

import functools
import importlib
import inspect
from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

from bicrl.samplers.source_signatures import keyword_defaults

if TYPE_CHECKING:
    from bicrl.model.problem import Problem
    from bicrl.samplers.hooks import RunHooks
    from bicrl.samplers.run_settings import RunSettings

__all__ = [
    "DEFAULT_KERNEL",
    "KERNELS",
    "KERNEL_NAMES",
    "KernelSpec",
    "build_kernel",
    "check_constraint_kind",
    "chain_method",
    "extra_fields",
    "kernel_run_settings",
    "kernel_settings",
    "kernels_with",
    "kernels_with_setting",
    "log_likelihood_evaluations",
    "recorded_settings",
    "run_sampler",
    "setting_defaults",
]

BASE_FIELDS = ("potential_energy", "accept_prob")

# Diagnostic state fields (KernelSpec.diagnostic_fields), collected only when asked for:
# reading them does not change a draw, but the pinned fields of tests/samplers/test_draw_hashes.py
# are the default ones. bicrl.analysis.convert turns them into sample_stats.
MOVE_COUNTER_FIELDS = ("stats.flip_proposals", "stats.flip_accepts", "stats.penalty_proposals", "stats.penalty_accepts")
SWAP_COUNTER_FIELDS = ("swaps.proposals", "swaps.accepts")
HMC_FIELDS = ("inner.hmc_state.diverging", "inner.hmc_state.energy", "inner.hmc_state.adapt_state.step_size")


class KernelSpec(NamedTuple):
    """One registered kernel.

    Attributes
    ----------
    summary : str
        One line for help texts and tables.
    constructor : str
        ``"module:name"`` of the class or function that builds it as
        ``constructor(model, **settings) -> MCMCKernel``; its keyword parameters after
        ``model`` are the kernel's settings and their defaults.
    vectorized : bool
        Whether the kernel batches its own chains (``chain_method="vectorized"``);
        otherwise chains run under ``jax.vmap``.
    default_warmup : int
        Warm-up draws when none are asked for (HMC needs them to adapt its step size).
    hmc : bool
        Whether an iteration includes leapfrog steps (collected as ``num_steps``).
    default_samples : int
        Kept draws per chain when none are asked for (a Gibbs sweep visits every bit, a
        Grid-Walk step one).
    extra_fields : tuple of str
        State fields collected beside :data:`BASE_FIELDS` (and ``num_steps`` for HMC).
    diagnostic_fields : tuple of str
        State fields collected only with ``diagnostics=True`` (:func:`extra_fields`): the
        cumulative move or swap counters, or NumPyro's HMC statistics, from which
        :func:`bicrl.analysis.convert.mcmc_to_datatree` writes per-move-type acceptance
        rates, swap rates, ``diverging``, ``energy`` and ``step_size`` to ``sample_stats``.
    latent_rationality : bool
        Whether the kernel samples a latent ``beta`` (a model with a ``beta_prior``;
        ``bicrl infer --beta-prior``). The others refuse one.
    per_demonstrator_rationality : bool
        Whether it moves one latent ``beta`` per demonstrator (a ``beta_prior`` with
        per-demonstrator data; tested against enumeration), and with a ``beta_scale_prior``
        their shared ``beta_scale`` (tested too): ``bicrl infer`` refuses the others then.
    feature_constraints : bool
        Whether it samples feature constraints (a problem with ``features``: one bit per
        feature; tested against enumeration). :func:`run_sampler` refuses the others.
    state_action_constraints : bool
        Whether it samples state-action constraints (a problem with
        ``constraint_on="state_action"``: one bit per (state, action); tested against
        enumeration). :func:`run_sampler` refuses the others.
    task_penalties : bool
        Whether it samples per-task penalties under their hierarchical prior (several tasks
        with ``task_penalties="hierarchical"``, ``bicrl infer --task-penalties hierarchical``;
        tested against enumeration). :func:`run_sampler` and ``bicrl infer`` refuse the others.
    solves : callable or None
        The cost model: ``solves(n_states, settings, mean_num_steps, beta_prior)``, the
        value-iteration solves of one iteration (see :func:`log_likelihood_evaluations`).
        ``None`` for a kernel without one (``bicrl compare`` then refuses it by name).
    """

    summary: str
    constructor: str
    vectorized: bool
    default_warmup: int
    hmc: bool
    default_samples: int = 4000
    extra_fields: tuple = ()
    solves: Callable | None = None
    diagnostic_fields: tuple = ()
    latent_rationality: bool = False
    per_demonstrator_rationality: bool = False
    feature_constraints: bool = False
    state_action_constraints: bool = False
    task_penalties: bool = False

    @property
    def build(self):
        """The constructor itself (its module imported now)."""
        module, name = self.constructor.split(":")
        return getattr(importlib.import_module(module), name)

    @property
    def defaults(self) -> dict:
        """The kernel's settings and their defaults (``init`` for every kernel, last)."""
        return _constructor_defaults(self.constructor)

    @property
    def declared_defaults(self) -> dict:
        """:attr:`defaults` as the constructor's source declares them, read without importing its module."""
        return keyword_defaults(self.constructor, exclude=("model",))


@functools.cache
def _constructor_defaults(constructor: str) -> dict:
    module, name = constructor.split(":")
    parameters = inspect.signature(getattr(importlib.import_module(module), name)).parameters
    defaults = {key: p.default for key, p in parameters.items() if key != "model" and p.default is not p.empty}
    # init last: tables and netCDF attributes list a kernel's own settings before its start.
    return {**{key: value for key, value in defaults.items() if key != "init"}, "init": defaults["init"]}


def _gibbs_solves(n_states, settings, mean_num_steps, beta_prior):
    # Bits, pairs, the grid, the penalty draws, and K + 1 per joint move; one more with Beta.
    pairs = n_states if settings["pair_moves"] is None else settings["pair_moves"]
    grid = settings["grid_size"]
    penalty = settings["penalty_moves"] + settings["walk_moves"]
    return n_states + pairs + grid + penalty + settings["joint_moves"] * (grid + 1) + beta_prior


def _one_point_solves(n_states, settings, mean_num_steps, beta_prior):
    return 1.0 + beta_prior


def _neighbourhood_solves(n_states, settings, mean_num_steps, beta_prior):
    return n_states + 1.0 + beta_prior


def _replica_solves(n_states, settings, mean_num_steps, beta_prior):
    return len(settings["temperatures"]) * (1.0 + beta_prior)


def _discrete_hmc_gibbs_solves(n_states, settings, mean_num_steps, beta_prior):
    return n_states + mean_num_steps + 2.0


def _mixed_hmc_solves(n_states, settings, mean_num_steps, beta_prior):
    return (settings["num_discrete_updates"] or n_states) + mean_num_steps


KERNELS: dict[str, KernelSpec] = {
    "gibbs": KernelSpec(
        summary="Gibbs sweeps: every bit, sibling pairs, griddy penalty draws, joint bit+penalty moves (the default)",
        constructor="bicrl.samplers.gibbs:GibbsSweep",
        vectorized=True,
        default_warmup=400,
        hmc=False,
        default_samples=1000,
        extra_fields=("conditional_probability", "flip_rate", "pair_flip_rate", "penalty_accept_prob"),
        solves=_gibbs_solves,
        latent_rationality=True,
        per_demonstrator_rationality=True,
        feature_constraints=True,
        state_action_constraints=True,
        task_penalties=True,
    ),
    "gridwalk": KernelSpec(
        summary="Grid Walk (the paper's Metropolis: one bit flip or a penalty step)",
        constructor="bicrl.samplers.grid_walk:GridWalk",
        vectorized=True,
        default_warmup=0,
        hmc=False,
        solves=_one_point_solves,
        diagnostic_fields=MOVE_COUNTER_FIELDS,
        latent_rationality=True,
        per_demonstrator_rationality=True,
        feature_constraints=True,
        state_action_constraints=True,
    ),
    "dhmcgibbs": KernelSpec(
        summary="NumPyro DiscreteHMCGibbs(NUTS): a Gibbs sweep over the bits, then NUTS on the penalty",
        constructor="bicrl.samplers.hmc_kernels:discrete_hmc_gibbs",
        vectorized=False,
        default_warmup=200,
        hmc=True,
        solves=_discrete_hmc_gibbs_solves,
        diagnostic_fields=HMC_FIELDS,
        latent_rationality=True,
    ),
    "mixedhmc": KernelSpec(
        summary="NumPyro MixedHMC(HMC): bit updates interleaved with HMC sub-trajectories",
        constructor="bicrl.samplers.hmc_kernels:mixed_hmc",
        vectorized=False,
        default_warmup=200,
        hmc=True,
        solves=_mixed_hmc_solves,
        diagnostic_fields=HMC_FIELDS,
        latent_rationality=True,
    ),
    "informed": KernelSpec(
        summary="informed single-bit flips (Zanella 2020, sqrt-balanced, all neighbours in one batch)",
        constructor="bicrl.samplers.informed:InformedFlip",
        vectorized=True,
        default_warmup=0,
        hmc=False,
        solves=_neighbourhood_solves,
        diagnostic_fields=MOVE_COUNTER_FIELDS,
    ),
    "tempered": KernelSpec(
        summary="replica exchange over likelihood temperatures, Grid-Walk moves",
        constructor="bicrl.samplers.tempered:ReplicaExchange",
        vectorized=True,
        default_warmup=0,
        hmc=False,
        solves=_replica_solves,
        diagnostic_fields=MOVE_COUNTER_FIELDS + SWAP_COUNTER_FIELDS,
    ),
    "multiflip": KernelSpec(
        summary="informed multi-bit flips (each bit from its scaled Gibbs probability) and prior penalty jumps",
        constructor="bicrl.samplers.multiflip:InformedMultiFlip",
        vectorized=True,
        default_warmup=0,
        hmc=False,
        solves=_neighbourhood_solves,
        diagnostic_fields=MOVE_COUNTER_FIELDS,
    ),
}
"""Name -> :class:`KernelSpec` of every kernel ``bicrl infer --sampler`` accepts."""

KERNEL_NAMES = tuple(KERNELS)
DEFAULT_KERNEL = "gibbs"
"""The kernel of ``bicrl infer``, ``bicrl demo`` and ``bicrl active`` (and their Python functions) by default."""


def _spec(name: str) -> KernelSpec:
    if name not in KERNELS:
        raise ValueError(f"sampler must be one of {', '.join(KERNEL_NAMES)}; got {name!r}")
    return KERNELS[name]


def kernel_settings(name: str, **settings) -> dict:
    """The kernel's full settings: its defaults updated by ``settings``.

    Raises
    ------
    ValueError
        If the sampler is unknown or a setting is not one of its own (naming both).
    """
    spec = _spec(name)
    unknown = sorted(set(settings) - set(spec.defaults))
    if unknown:
        raise ValueError(
            f"{name} has no setting {', '.join(map(repr, unknown))}; its settings are {', '.join(spec.defaults)}"
        )
    return {**spec.defaults, **settings}


def setting_defaults(setting: str) -> dict:
    """Kernel name -> its default of ``setting``, for the kernels (in registry order) that have it.

    Read from the constructors' source (:attr:`KernelSpec.declared_defaults`): no kernel
    and no JAX is imported, so that ``--help`` can show them.
    """
    defaults = {name: spec.declared_defaults for name, spec in KERNELS.items()}
    return {name: declared[setting] for name, declared in defaults.items() if setting in declared}


def kernels_with(capability: str) -> tuple[str, ...]:
    """The kernels (in registry order) whose :class:`KernelSpec` flag ``capability`` is true (e.g.
    ``"feature_constraints"``): the ones an error message offers instead."""
    return tuple(name for name, spec in KERNELS.items() if getattr(spec, capability))


def kernels_with_setting(setting: str) -> tuple[str, ...]:
    """The kernels (in registry order) that have the setting ``setting`` (no kernel imported)."""
    return tuple(setting_defaults(setting))


def build_kernel(name: str, model=None, **settings):
    """Build the kernel ``name`` on ``model`` (default :func:`~bicrl.model.bicrl_model`).

    Raises
    ------
    ValueError
        On an unknown sampler or setting, or a bad setting value (from the kernel).
    """
    if model is None:
        from bicrl.model.bicrl_model import bicrl_model

        model = bicrl_model
    return _spec(name).build(model, **kernel_settings(name, **settings))


def chain_method(name: str):
    """The fastest ``chain_method`` that works for the kernel: ``"parallel"``, ``"vectorized"`` or ``jax.vmap``.

    A kernel that batches its own chains runs them ``"vectorized"`` on an accelerator
    (the chain axis sharded over the devices), and ``"parallel"`` on CPU: there each chain
    is its own call of the one-chain program on the host's devices in turn, because a
    batch of value-iteration solves runs until its slowest member converges (4 gibbs
    chains on 2 cores: benchmarks/README.md). The per-chain program is the same for any
    number of cores, so that a seed gives the same draws on every CPU machine.
    """
    import jax

    if _spec(name).vectorized:
        return "parallel" if jax.default_backend() == "cpu" else "vectorized"
    return jax.vmap


def extra_fields(name: str, diagnostics: bool = False) -> tuple[str, ...]:
    """State fields to collect: ``potential_energy``, ``accept_prob``, ``num_steps`` (HMC), and the kernel's own.

    With ``diagnostics``, also the kernel's :attr:`KernelSpec.diagnostic_fields` (move and
    swap counters, HMC statistics); the draws are the same either way.
    """
    spec = _spec(name)
    fields = BASE_FIELDS + (("num_steps",) if spec.hmc else ()) + spec.extra_fields
    return fields + (spec.diagnostic_fields if diagnostics else ())


def recorded_settings(name: str, settings: dict) -> dict:
    """The kernel's settings as netCDF attributes (unset ones left out, temperatures as text)."""
    recorded = {}
    for key, value in kernel_settings(name, **settings).items():
        if value is None:
            continue
        if key == "temperatures":
            value = ",".join(f"{float(t):g}" for t in value)
        recorded[key] = value
    return recorded


def log_likelihood_evaluations(
    name: str, n_states: int, settings: dict, mean_num_steps: float = 0.0, beta_prior: bool = False
) -> float:
    """Value-iteration solves (log-likelihood evaluations) per iteration of the kernel: its ``solves``.

    ``gridwalk`` 1; ``informed`` and ``multiflip`` ``n + 1`` (one batch: the centre and its
    ``n`` neighbours); ``tempered`` one per replica; ``gibbs`` ``n`` bit visits,
    ``pair_moves`` pair visits, ``grid_size`` grid points, ``penalty_moves`` + ``walk_moves`` penalty moves
    and ``grid_size + 1`` per joint move; ``dhmcgibbs`` ``n`` (the Gibbs sweep) plus the
    NUTS leapfrog steps and two refreshes; ``mixedhmc`` ``n`` discrete updates (default)
    plus its leapfrog steps (a lower bound: a refracted bit update costs one more). With a
    Beta constraint prior, the Grid-Walk-type kernels and ``gibbs`` re-evaluate after the
    Gibbs step on the shared probability (one more solve per chain or replica). A leapfrog
    step also solves the adjoint system for the gradient (not counted).

    Parameters
    ----------
    mean_num_steps : float
        Mean ``num_steps`` of the run (HMC kernels).

    Raises
    ------
    ValueError
        For an unknown name, or a kernel registered without a cost model.
    """
    spec = _spec(name)
    if spec.solves is None:
        raise ValueError(f"sampler {name!r} has no cost model (KernelSpec.solves): it cannot be compared per solve")
    return float(spec.solves(n_states, kernel_settings(name, **settings), mean_num_steps, beta_prior))


def kernel_run_settings(name: str, run_settings: RunSettings) -> RunSettings:
    """``run_settings`` with the kernel's ``default_samples`` and ``default_warmup`` where they are None."""
    spec = _spec(name)
    return run_settings.with_defaults(num_samples=spec.default_samples, num_warmup=spec.default_warmup)


# What each kind of constraint bit is called in an error, the registry flag of the kernels that take
# it, and whether a problem has that kind.
_CONSTRAINT_KINDS = (
    (
        "feature constraints (features)",
        "feature_constraints",
        lambda problem: getattr(problem, "features", None) is not None,
    ),
    (
        "state-action constraints (constraint_on state_action)",
        "state_action_constraints",
        lambda problem: getattr(problem, "constraint_on", "state") == "state_action",
    ),
    (
        "per-task penalties (task_penalties hierarchical)",
        "task_penalties",
        lambda problem: getattr(problem, "task_membership", None) is not None,
    ),
)


def check_constraint_kind(name: str, problem: Problem) -> None:
    """Refuse feature or state-action constraints, or per-task penalties, for a kernel not tested on them.

    Raises
    ------
    ValueError
        ``"sampler <name>: ..."``, naming the kernels that take them.
    """
    spec = KERNELS.get(name)
    if spec is None:  # an unknown name is build_kernel's to refuse
        return
    for what, flag, has_kind in _CONSTRAINT_KINDS:
        if has_kind(problem) and not getattr(spec, flag):
            supported = " or ".join(kernels_with(flag))
            raise ValueError(f"sampler {name}: {what} need sampler {supported}, not {name}")


def run_sampler(
    name: str,
    problem: Problem,
    run_settings: RunSettings,
    *,
    init_params: dict | None = None,
    progress_bar: bool = False,
    model=None,
    chain_method_override=None,
    hooks: RunHooks | None = None,
    diagnostics: bool = False,
    **settings,
):
    """Build the kernel ``name`` and sample ``problem`` with :func:`~bicrl.samplers.run.run_kernel`.

    The chain method comes from :func:`chain_method` (unless overridden), the fields from
    :func:`extra_fields`, draws and warm-up left None from the kernel's :class:`KernelSpec`
    (:func:`kernel_run_settings`).

    Parameters
    ----------
    name : str
        One of :data:`KERNEL_NAMES`.
    problem : Problem
        From :func:`~bicrl.model.problem.make_problem` (trusted: not validated again).
    run_settings : RunSettings
        From :func:`~bicrl.samplers.run_settings.make_run_settings`.
    init_params : dict, optional
        Constrained starting values (leading chain dimension with several chains).
    chain_method_override : str or callable, optional
        A ``chain_method`` of :class:`~bicrl.samplers.chunked.ChunkedMCMC` to use instead of
        :func:`chain_method`'s (the draws are the same; the log densities may differ in the
        last bits, since a batch of solves stops when its slowest member converges).
    hooks : RunHooks, optional
        Handed to :func:`~bicrl.samplers.run.run_kernel` (checkpoints, resumption, progress).
    diagnostics : bool
        Also collect the kernel's diagnostic fields (:func:`extra_fields`); ``bicrl infer``
        does. The draws are the same either way.
    **settings
        The kernel's settings (see :data:`KERNELS`).
    Other parameters as in :func:`~bicrl.samplers.run.run_kernel`.

    Returns
    -------
    numpyro.infer.MCMC
        After ``run``; its extra fields include ``potential_energy`` and ``accept_prob``.

    Raises
    ------
    ValueError
        Naming the sampler or setting, before anything is compiled.
    """
    from bicrl.samplers.run import run_kernel

    check_constraint_kind(name, problem)
    kernel = build_kernel(name, model, **settings)
    return run_kernel(
        kernel,
        problem,
        kernel_run_settings(name, run_settings),
        chain_method=chain_method(name) if chain_method_override is None else chain_method_override,
        init_params=init_params,
        progress_bar=progress_bar,
        extra_fields=extra_fields(name, diagnostics),
        hooks=hooks,
    )
