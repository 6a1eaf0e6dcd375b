"""ArviZ DataTrees from BICRL runs.

Layout of the DataTree
----------------------
``posterior``
    ``constraints`` with dims ``(chain, draw, row, col)`` for a gridworld and
    ``(chain, draw, state)`` otherwise (``(chain, draw, feature)`` with feature constraints;
    ``(chain, draw, row, col, action)`` or ``(chain, draw, state, action)`` with state-action
    constraints, the ``action`` coordinate the action names); ``penalty`` ``(chain, draw)``; and
    ``constraint_probability`` under a Beta prior.
``sample_stats``
    ``lp`` (the log joint, NumPyro's ``-potential_energy``) and ``acceptance_rate``; with
    :class:`~bicrl.samplers.gibbs.GibbsSweep`, ``conditional_probability`` (dims of
    ``constraints``): each bit's ``P(C_k = 1 | rest)`` at its visit, and per move type the
    share of a sweep's moves taken (``flip_rate``, ``pair_flip_rate``,
    ``penalty_accept_prob``; ``joint_flip_rate`` when collected). From a run that
    collected the kernel's diagnostic fields (``bicrl infer`` does:
    :func:`bicrl.samplers.registry.extra_fields` with ``diagnostics=True``):

    - Grid Walk, ``informed``, ``multiflip``, ``tempered``: ``flip_rate`` and
      ``penalty_accept_rate``, the share of the bit-flip and of the penalty moves made since
      the previous kept draw that were accepted (NaN where there was none; for ``tempered``
      the moves of the ``t = 1`` replica);
    - ``tempered``: also ``swap_rate`` (dims ``chain, draw, swap_pair``), the same for the swaps
      of the replicas ``k`` and ``k + 1`` (``swap_pair = k``): with the even-odd scheme a
      pair is offered a swap every second step, so with no thinning half of its entries
      are NaN, and its mean over the draws (NaN skipped) is the pair's swap rate;
    - the HMC kernels (``dhmcgibbs``, ``mixedhmc``): NumPyro's ``diverging``, ``energy``
      (the Hamiltonian in the unconstrained space, for ``az.plot_energy`` and the BFMI) and
      ``step_size``, and ``n_steps`` (leapfrog steps); for NUTS (``dhmcgibbs``) also
      ``tree_depth``, ``floor(log2(n_steps)) + 1`` as ArviZ's NumPyro converter computes it.

    The rates come from the cumulative counters of the kernel's state, differenced between
    kept draws; the first draw of a run with a warm-up has no count before it and is NaN.
``map_estimate``
    Per chain, the highest log-joint state the chain visited (``lp`` and the sites).

Per-state coordinates (``state_coords``, e.g. the ``x`` and ``y`` position of each
point-mass state, see :func:`environment_state_coords`) sit on the state dimension(s)
of ``constraints`` in both groups: on ``state`` for a flat layout, as 2-D coordinates on
``(row, col)`` for a grid, so that every constraint bit can be mapped to its place
without knowing the state numbering.
Root attributes record the sampler, its settings, the seed and the package version.
"""

from __future__ import annotations

# ArviZ's base package (the top-level ``arviz`` also imports its plotting, about 1 s more).
import arviz_base as az
import numpy as np
import xarray as xr

from bicrl.model.bicrl_model import CONSTRAINTS_SITE, DEMONSTRATOR_DIM, PENALTY_SITE, RATIONALITY_SITE, TASK_DIM
from bicrl.model.features import FEATURE_DIM
from bicrl.model.state_actions import ACTION_DIM

CONDITIONAL_FIELD = "conditional_probability"
# Per-draw acceptance rates of each move type (GibbsSweep's), kept in sample_stats under these names.
MOVE_RATE_FIELDS = ("flip_rate", "pair_flip_rate", "joint_flip_rate", "penalty_accept_prob")
# sample_stats name -> (accepted, proposed) cumulative counters (registry.MOVE_COUNTER_FIELDS and
# SWAP_COUNTER_FIELDS), turned into the acceptance rate of the moves between two kept draws.
COUNTER_RATE_FIELDS = {
    "flip_rate": ("stats.flip_accepts", "stats.flip_proposals"),
    "penalty_accept_rate": ("stats.penalty_accepts", "stats.penalty_proposals"),
    "swap_rate": ("swaps.accepts", "swaps.proposals"),
}
# sample_stats name of each of NumPyro's HMC fields (registry.HMC_FIELDS, num_steps), as ArviZ names them.
HMC_STAT_FIELDS = {
    "inner.hmc_state.diverging": "diverging",
    "inner.hmc_state.energy": "energy",
    "inner.hmc_state.adapt_state.step_size": "step_size",
    "num_steps": "n_steps",
}
SWAP_DIM = "swap_pair"
# Attributes of a run whose kernel restarted trapped chains in its warm-up (one entry per chain).
RESTARTS_ATTRIBUTE = "warmup_restarts"
MASS_BOUND_ATTRIBUTE = "warmup_log_mass_bound"

__all__ = [
    "COUNTER_RATE_FIELDS",
    "HMC_STAT_FIELDS",
    "MASS_BOUND_ATTRIBUTE",
    "MOVE_RATE_FIELDS",
    "RESTARTS_ATTRIBUTE",
    "constraint_dims",
    "environment_state_coords",
    "flat_constraints",
    "grid_constraints",
    "mcmc_to_datatree",
    "rates_between_draws",
    "samples_to_datatree",
]

_SAMPLE_DIMS = ("chain", "draw")


def constraint_dims(grid_shape) -> tuple[list[str], dict]:
    """Dimension names and coordinates of ``constraints`` (without chain and draw)."""
    if grid_shape is None:
        return ["state"], {}
    rows, cols = grid_shape
    return ["row", "col"], {"row": np.arange(rows), "col": np.arange(cols)}


def environment_state_coords(environment) -> dict | None:
    """Per-state coordinates of an environment: ``x`` and ``y`` where it has ``positions``.

    Parameters
    ----------
    environment : Environment or PointMassEnvironment
        A point-mass environment has ``positions``, shape (S, 2).

    Returns
    -------
    dict or None
        ``{"x": positions[:, 0], "y": positions[:, 1]}``, or None without positions.
    """
    positions = getattr(environment, "positions", None)
    if positions is None:
        return None
    positions = np.asarray(positions, dtype=np.float64)
    return {"x": positions[:, 0], "y": positions[:, 1]}


def _state_coordinates(state_coords, grid_shape, n_states: int) -> dict:
    """``name -> (dims, values)`` of the per-state coordinates, checked against the layout."""
    if not state_coords:
        return {}
    dims, _ = constraint_dims(grid_shape)
    reserved = {*_SAMPLE_DIMS, *dims, "state"}
    coordinates = {}
    for name, value in state_coords.items():
        if not isinstance(name, str) or name in reserved:
            raise ValueError(f"state_coords: name {name!r} must be a string other than {sorted(reserved)}")
        values = np.asarray(value)
        if values.shape != (n_states,):
            raise ValueError(
                f"state_coords[{name!r}] must have shape ({n_states},) (one value per state), got {values.shape}"
            )
        coordinates[name] = (dims, grid_constraints(values, grid_shape))
    return coordinates


def grid_constraints(values, grid_shape, n_actions: int | None = None) -> np.ndarray:
    """A trailing ``(S,)`` state axis reshaped to ``(rows, cols)`` (unchanged without a grid); see flat_constraints.

    With ``n_actions``, the trailing axis holds ``S * A`` state-action bits, state-major (bit
    ``s * A + a``), and becomes ``(rows, cols, A)``, or ``(S, A)`` without a grid.
    """
    values = np.asarray(values)
    if n_actions is not None:
        states = (-1,) if grid_shape is None else tuple(grid_shape)
        return values.reshape(*values.shape[:-1], *states, n_actions)
    return values if grid_shape is None else values.reshape(*values.shape[:-1], *grid_shape)


def samples_to_datatree(
    samples: dict,
    sample_stats: dict | None = None,
    map_estimate: dict | None = None,
    grid_shape=None,
    attrs: dict | None = None,
    state_coords: dict | None = None,
    demonstrator_names=None,
    feature_names=None,
    action_names=None,
    task_names=None,
) -> xr.DataTree:
    """Build the DataTree from arrays with leading ``(chain, draw)`` dims.

    Parameters
    ----------
    samples : dict
        Site -> array of shape (chain, draw, ...); ``constraints`` is (chain, draw, S).
    sample_stats : dict, optional
        ``lp`` and ``acceptance_rate``, shape (chain, draw).
    map_estimate : dict, optional
        ``lp`` (chain,) and site values with a leading chain dim.
    grid_shape : (rows, cols), optional
    attrs : dict, optional
        Root attributes (netCDF-compatible scalars and strings).
    state_coords : dict, optional
        Coordinates of each state (for instance ``x`` and ``y`` positions), name -> array
        of shape (S,) in state order; put on ``state``, or reshaped to ``(row, col)`` on
        a grid, in ``posterior`` and ``map_estimate``.
    demonstrator_names : sequence of str, optional
        The coordinate of the ``demonstrator`` dim of a ``beta`` of shape (chain, draw, D)
        (one rationality per demonstrator); by default ``0 .. D-1``.
    feature_names : sequence of K str, optional
        Feature constraints: ``constraints`` (chain, draw, K) gets dims (chain, draw,
        feature) with these names as the ``feature`` coordinate (``grid_shape`` and
        ``state_coords`` then do not apply to it).
    action_names : sequence of A str, optional
        State-action constraints: ``constraints`` (chain, draw, S * A), state-major, gets
        dims (chain, draw, row, col, action) on a grid, else (chain, draw, state, action),
        with these names as the ``action`` coordinate (``state_coords`` sit on the state dims).
    task_names : sequence of T str, optional
        Per-task penalties: the coordinate of the ``task`` dim of a ``penalty`` of shape
        (chain, draw, T); by default ``0 .. T-1``.

    Raises
    ------
    ValueError
        If ``feature_names`` does not name each of ``constraints``' K bits, or ``action_names``
        do not divide its bits into states; if a
        ``state_coords`` entry does not have one value per state, or its name is a
        dimension name; if ``demonstrator_names`` does not name each of ``beta``'s ``D``, or
        ``task_names`` each of ``penalty``'s ``T``.
    """
    if feature_names is not None:
        names = np.asarray(list(feature_names))
        n_features = np.shape(samples[CONSTRAINTS_SITE])[-1]
        if names.shape != (n_features,):
            raise ValueError(
                f"feature_names must name each of the {n_features} feature bits, got {names.tolist()!r:.80}"
            )
        # The bits are features, not states: no grid and no per-state coordinates.
        grid_shape, state_coords = None, None
        dims, coords = [FEATURE_DIM], {FEATURE_DIM: names}
    else:
        dims, coords = constraint_dims(grid_shape)
    n_actions = None
    if action_names is not None:
        if feature_names is not None:
            raise ValueError("action_names: state-action constraints with feature_names are not implemented")
        action_names = np.asarray(list(action_names))
        n_actions = len(action_names)
        n_bits = np.shape(samples[CONSTRAINTS_SITE])[-1]
        if action_names.ndim != 1 or n_actions == 0 or n_bits % n_actions:
            raise ValueError(
                f"action_names must name the actions of {n_bits} state-action bits, got {action_names.tolist()!r:.80}"
            )
        dims, coords = [*dims, ACTION_DIM], {**coords, ACTION_DIM: action_names}
    stat_dims = {CONSTRAINTS_SITE: dims, CONDITIONAL_FIELD: dims, "swap_rate": [SWAP_DIM]}
    beta = samples.get(RATIONALITY_SITE)
    if beta is not None and np.ndim(beta) == 3:
        n_demonstrators = np.shape(beta)[2]
        names = np.arange(n_demonstrators) if demonstrator_names is None else np.asarray(list(demonstrator_names))
        if names.shape != (n_demonstrators,):
            raise ValueError(
                f"demonstrator_names must name each of beta's {n_demonstrators} demonstrators, "
                f"got {names.tolist()!r:.80}"
            )
        stat_dims[RATIONALITY_SITE] = [DEMONSTRATOR_DIM]
        coords = {**coords, DEMONSTRATOR_DIM: names}
    penalty = samples.get(PENALTY_SITE)
    if penalty is not None and np.ndim(penalty) == 3:
        n_tasks = np.shape(penalty)[2]
        names = np.arange(n_tasks) if task_names is None else np.asarray(list(task_names))
        if names.shape != (n_tasks,):
            raise ValueError(f"task_names must name each of penalty's {n_tasks} tasks, got {names.tolist()!r:.80}")
        stat_dims[PENALTY_SITE] = [TASK_DIM]
        coords = {**coords, TASK_DIM: names}
    posterior = {name: np.asarray(value) for name, value in samples.items()}
    n_states = posterior[CONSTRAINTS_SITE].shape[-1] // (n_actions or 1)
    coordinates = _state_coordinates(state_coords, grid_shape, n_states)
    posterior[CONSTRAINTS_SITE] = grid_constraints(posterior[CONSTRAINTS_SITE], grid_shape, n_actions)
    groups = {"posterior": posterior}
    if sample_stats:
        groups["sample_stats"] = {name: np.asarray(value) for name, value in sample_stats.items()}
        if CONDITIONAL_FIELD in groups["sample_stats"]:
            groups["sample_stats"][CONDITIONAL_FIELD] = grid_constraints(
                groups["sample_stats"][CONDITIONAL_FIELD], grid_shape, n_actions
            )
    tree = az.from_dict(groups, dims=stat_dims, coords=coords)
    if coordinates:
        tree["posterior"] = tree["posterior"].to_dataset().assign_coords(coordinates)
    if map_estimate:
        data_vars = {}
        for name, value in map_estimate.items():
            value = np.asarray(value)
            if name == CONSTRAINTS_SITE:
                data_vars[name] = (["chain", *dims], grid_constraints(value, grid_shape, n_actions))
            elif name in (RATIONALITY_SITE, PENALTY_SITE) and name in stat_dims:
                data_vars[name] = (["chain", *stat_dims[name]], value)
            else:
                data_vars[name] = (["chain"], value)
        tree["map_estimate"] = xr.Dataset(
            data_vars, coords={"chain": np.arange(len(map_estimate["lp"])), **coords, **coordinates}
        )
    tree.attrs.update(attrs or {})
    return tree


def mcmc_to_datatree(
    mcmc,
    grid_shape=None,
    attrs: dict | None = None,
    state_coords: dict | None = None,
    *,
    environment=None,
    demonstrations=None,
    prior_seed: int = 0,
    demonstrator_names=None,
    feature_names=None,
    action_names=None,
    task_names=None,
) -> xr.DataTree:
    """Convert a finished :class:`numpyro.infer.MCMC` run of a BICRL kernel.

    With the run's ``environment`` and ``demonstrations`` (the pairs: the samplers see only
    their counts), the tree also gets the model's groups (prior, observed data, pointwise
    log-likelihood, the environment: :func:`bicrl.analysis.model_groups.add_model_groups`,
    the prior drawn with ``prior_seed``, the priors and ``beta`` those the run was given).

    ``sample_stats`` is filled from the extra fields ``potential_energy`` and
    ``accept_prob`` when they were collected; ``map_estimate`` from the kernel's last
    state when it tracks one (``GridWalk`` does). ``grid_shape``, ``attrs`` and
    ``state_coords`` are as in :func:`samples_to_datatree` (for a point mass,
    ``state_coords=environment_state_coords(environment)`` adds ``x`` and ``y``). A kernel
    that restarts chains in its warm-up (``GibbsSweep``) adds the attributes
    ``warmup_restarts`` and ``warmup_log_mass_bound``, one entry per chain. With one ``beta``
    per demonstrator, ``beta`` has dims (chain, draw, demonstrator), its coordinate
    ``demonstrator_names`` (by default the names in ``demonstrations``, else ``0 .. D-1``).
    With feature constraints, ``feature_names`` (the problem's) gives ``constraints`` dims
    (chain, draw, feature); the model's groups are then not implemented (refused). With
    state-action constraints, ``action_names`` (the environment's) gives ``constraints`` dims
    (chain, draw, row, col, action) on a grid (:func:`samples_to_datatree`); the model's
    groups are not implemented for them either. With per-task penalties, ``penalty`` has dims
    (chain, draw, task), its coordinate ``task_names`` (the problem's).
    """
    if feature_names is not None and environment is not None:
        raise ValueError("mcmc_to_datatree: the model's groups with feature constraints are not implemented")
    if action_names is not None and environment is not None:
        raise ValueError("mcmc_to_datatree: the model's groups with state-action constraints are not implemented")
    if demonstrator_names is None and demonstrations is not None:
        demonstrator_names = getattr(demonstrations, "demonstrator_names", None)
    samples = {name: np.asarray(value) for name, value in mcmc.get_samples(group_by_chain=True).items()}
    extra = mcmc.get_extra_fields(group_by_chain=True)
    sample_stats = {}
    if "potential_energy" in extra:
        sample_stats["lp"] = -np.asarray(extra["potential_energy"])
    if "accept_prob" in extra:
        sample_stats["acceptance_rate"] = np.asarray(extra["accept_prob"])
    if CONDITIONAL_FIELD in extra:
        # GibbsSweep's P(C_k = 1 | rest) per draw: the Rao-Blackwellised marginals.
        sample_stats[CONDITIONAL_FIELD] = np.asarray(extra[CONDITIONAL_FIELD])
    for name in MOVE_RATE_FIELDS:
        if name in extra:
            sample_stats[name] = np.asarray(extra[name])
    # Counted from zero only when the first kept draw follows the kernel's initial state.
    counted_from_zero = getattr(mcmc, "num_warmup", 0) == 0 and getattr(mcmc, "post_warmup_state", None) is None
    for name, (accepted, proposed) in COUNTER_RATE_FIELDS.items():
        if accepted in extra and proposed in extra:
            sample_stats[name] = rates_between_draws(extra[accepted], extra[proposed], counted_from_zero)
    for field, name in HMC_STAT_FIELDS.items():
        if field in extra:
            sample_stats[name] = np.asarray(extra[field])
    if "n_steps" in sample_stats and getattr(mcmc.sampler, "builds_trees", False):
        n_steps = np.asarray(sample_stats["n_steps"], dtype=np.int64)
        sample_stats["tree_depth"] = np.where(n_steps > 0, np.floor(np.log2(np.maximum(n_steps, 1))) + 1, 0).astype(
            np.int64
        )
    map_estimate = None
    last_state = mcmc.last_state
    if hasattr(last_state, "map_estimate"):
        n_chains = samples[CONSTRAINTS_SITE].shape[0]
        map_estimate = {
            # A single chain's state has no chain dim; vectorised chains have one.
            name: np.asarray(value).reshape(n_chains, *samples[name].shape[2:])
            for name, value in last_state.map_estimate.z.items()
        }
        map_estimate["lp"] = -np.asarray(last_state.map_estimate.potential_energy).reshape(n_chains)
    if hasattr(last_state, "restarts"):
        # GibbsSweep's warm-up restarts, per chain: part of the convergence report.
        n_chains = samples[CONSTRAINTS_SITE].shape[0]
        attrs = {
            **(attrs or {}),
            RESTARTS_ATTRIBUTE: np.asarray(last_state.restarts).reshape(n_chains).astype(np.int64).tolist(),
            MASS_BOUND_ATTRIBUTE: np.asarray(last_state.log_mass_bound).reshape(n_chains).astype(float).tolist(),
        }
    tree = samples_to_datatree(
        samples,
        sample_stats,
        map_estimate,
        grid_shape,
        attrs,
        state_coords,
        demonstrator_names=demonstrator_names,
        feature_names=feature_names,
        action_names=action_names,
        task_names=task_names,
    )
    if (environment is None) != (demonstrations is None):
        raise ValueError("mcmc_to_datatree: the model's groups need both environment= and demonstrations=")
    if environment is not None:
        from bicrl.analysis.model_groups import add_model_groups

        add_model_groups(tree, environment, demonstrations, getattr(mcmc, "_kwargs", None) or {}, seed=prior_seed)
    return tree


def rates_between_draws(accepted, proposed, counted_from_zero: bool) -> np.ndarray:
    """Acceptance rate of the moves made between consecutive kept draws, from cumulative counters.

    Parameters
    ----------
    accepted, proposed : array_like, shape (chain, draw, ...), int
        A kernel's running counts of accepted and proposed moves of one kind, at each kept draw.
    counted_from_zero : bool
        Whether the counts started at 0 just before the first kept draw (no warm-up);
        otherwise the first draw's rate is unknown (NaN).

    Returns
    -------
    numpy.ndarray, shape (chain, draw, ...), float64
        ``Δaccepted / Δproposed`` since the previous kept draw (over ``thinning`` steps),
        NaN where no such move was proposed.
    """
    accepted = np.asarray(accepted, dtype=np.int64)
    proposed = np.asarray(proposed, dtype=np.int64)
    zero = np.zeros_like(accepted[:, :1])
    new_accepted = np.diff(accepted, axis=1, prepend=zero)
    new_proposed = np.diff(proposed, axis=1, prepend=zero)
    rates = new_accepted / np.where(new_proposed > 0, new_proposed, 1)
    rates = np.where(new_proposed > 0, rates, np.nan)
    if not counted_from_zero:
        rates[:, 0] = np.nan
    return rates


def flat_constraints(values, grid_shape=None) -> np.ndarray:
    """Collapse trailing ``(row, col)`` dims of a constraints array back to ``(S,)``."""
    values = np.asarray(values)
    return values if grid_shape is None else values.reshape(*values.shape[:-2], -1)
