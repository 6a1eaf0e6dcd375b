"""The DataTree groups that come from the model and the data, beside the draws.

:func:`add_model_groups` adds to a posterior DataTree (:mod:`bicrl.analysis.convert`):

``prior``
    Draws of the latent sites from their priors (NumPyro's ``Predictive`` on
    :func:`~bicrl.model.bicrl_model.bicrl_prior`), dims as in ``posterior``, one chain:
    ``az.plot_prior_posterior`` and prior-sensitivity checks.
``observed_data``
    The demonstrations: ``state``, ``action`` and ``trajectory`` (the file's id) per pair
    (dim ``pair``), and ``visits``, the states' visit counts (dims of ``constraints``).
``log_likelihood``
    ``demonstrations`` (chain, draw, trajectory): the Boltzmann log-likelihood of each
    trajectory's pairs at every kept draw, so that ``az.loo(tree)`` leaves one trajectory
    out and ``az.compare`` ranks models fitted to the same data.
``pair_log_likelihood``
    ``demonstrations`` (chain, draw, pair): ``log pi(a_i | s_i)`` of every pair;
    ``az.loo(pair_loo_view(tree))`` leaves single pairs out. (ArviZ reads the one group
    ``log_likelihood``; with two variables in it ``az.loo(tree)`` would need ``var_name``.)

Every kept draw's ``Q`` is solved again (value iteration, batched): one cold solve per draw.
``posterior_predictive``
    ``visits`` (chain, draw, dims of ``constraints``): the visit counts of as many
    trajectories as were observed, rolled out from the observed starts at about 200 evenly
    thinned draws (``attrs["thinned_by"]``), against ``observed_data.visits``:
    ``az.plot_ppc_dist(tree, var_names=["visits"])``.
``constant_data``
    The environment: ``rewards``, ``terminal`` (dim ``state``), ``next_state`` and
    ``transition_probability`` (``state, action, successor``), ``gamma``, ``start_states``,
    a point mass's state positions ``x`` and ``y``, and, when known, ``true_constraints``
    (dims of ``constraints``) and ``true_penalty``: a posterior file says what it was
    inferred on, and ``bicrl summarize`` scores it against the truth without ``--env``.
"""

from __future__ import annotations

import jax
import numpy as np
import xarray as xr

from bicrl.analysis.convert import constraint_dims, grid_constraints
from bicrl.model.bicrl_model import (
    CONSTRAINT_PROBABILITY_SITE,
    CONSTRAINTS_SITE,
    DEMONSTRATOR_DIM,
    PENALTY_SITE,
    RATIONALITY_SCALE_SITE,
    RATIONALITY_SITE,
    bicrl_prior,
)
from bicrl.model.demonstrations import simulated_visit_counts, state_visitation_counts
from bicrl.model.draw_policies import log_policies_of_draws

__all__ = [
    "DEFAULT_PREDICTIVE_DRAWS",
    "DEFAULT_PRIOR_DRAWS",
    "MAX_POINTWISE_VALUES",
    "OBSERVED_VARIABLE",
    "PAIR_GROUP",
    "add_model_groups",
    "constant_data_group",
    "observed_data_group",
    "pair_loo_view",
    "pointwise_log_likelihood",
    "posterior_predictive_group",
    "prior_group",
]

DEFAULT_PRIOR_DRAWS = 1000
DEFAULT_PREDICTIVE_DRAWS = 200
# Pointwise values kept per variable (float32: 4 bytes each); beyond it the draws are thinned evenly.
MAX_POINTWISE_VALUES = 25_000_000
# The name of the log-likelihood variables, as ArviZ pairs observed data with them.
OBSERVED_VARIABLE = "demonstrations"
PAIR_GROUP = "pair_log_likelihood"


def _thinned_draws(posterior, step: int):
    """Every ``step``-th kept draw of every chain: ``(draw labels, constraints (C * D', S), penalty (C * D',))``."""
    kept = np.arange(0, posterior.sizes["draw"], step)
    n_chains = posterior.sizes["chain"]
    constraints = np.asarray(posterior[CONSTRAINTS_SITE].values)[:, kept].reshape(n_chains * kept.size, -1)
    penalty = np.asarray(posterior[PENALTY_SITE].values)[:, kept].reshape(-1)
    return np.asarray(posterior["draw"].values)[kept], constraints, penalty


def _beta_of_draws(posterior, step: int, beta: float):
    """The run's fixed ``beta``, or each thinned draw's ``(C * D',)`` where the rationality was latent
    (``(C * D', n_demonstrators)`` with one beta per demonstrator)."""
    if RATIONALITY_SITE not in posterior:
        return beta
    kept = np.arange(0, posterior.sizes["draw"], step)
    values = np.asarray(posterior[RATIONALITY_SITE].values)[:, kept]
    return values.reshape(-1, *values.shape[2:])


def _per_demonstrator(demonstrations, beta) -> bool:
    """Whether ``beta`` holds one column per demonstrator of ``demonstrations``."""
    return np.ndim(beta) == 2 and getattr(demonstrations, "demonstrator_names", None) is not None


def prior_group(
    mdp,
    model_kwargs: dict,
    grid_shape,
    num_draws: int = DEFAULT_PRIOR_DRAWS,
    seed: int = 0,
    demonstrations=None,
):
    """``prior``: ``num_draws`` prior draws of every latent site as one chain (an ``xarray.Dataset``).

    Parameters
    ----------
    mdp : TabularMDP
    model_kwargs : dict
        The run's model keywords (``penalty_prior``, ``constraint_prior``, ``beta_prior``; the rest is ignored).
    grid_shape : (rows, cols) or None
    num_draws : int
    seed : int
    demonstrations : Demonstrations, optional
        With a demonstrator column and a ``beta_prior``: one ``beta`` per demonstrator (dim
        ``demonstrator``, the names as coordinate), and with a ``beta_scale_prior`` their
        shared ``beta_scale``.
    """
    from numpyro.infer import Predictive

    names = None if demonstrations is None else demonstrations.demonstrator_names
    per_demonstrator = names is not None and model_kwargs.get("beta_prior") is not None
    # Without demonstrators the prior is drawn exactly as before (no demonstrations argument).
    arguments = (mdp, demonstrations) if per_demonstrator else (mdp,)
    draws = Predictive(bicrl_prior, num_samples=num_draws)(jax.random.key(seed), *arguments, **model_kwargs)
    dims, coords = constraint_dims(grid_shape)
    if per_demonstrator:
        coords = {**coords, DEMONSTRATOR_DIM: np.asarray(list(names))}
    data = {}
    for name in (CONSTRAINT_PROBABILITY_SITE, CONSTRAINTS_SITE, PENALTY_SITE, RATIONALITY_SCALE_SITE, RATIONALITY_SITE):
        if name in draws:
            value = np.asarray(draws[name])[None]
            if name == RATIONALITY_SITE and per_demonstrator:
                data[name] = (["chain", "draw", DEMONSTRATOR_DIM], value)
                continue
            site_dims = dims if name == CONSTRAINTS_SITE else []
            data[name] = (["chain", "draw", *site_dims], grid_constraints(value, grid_shape) if site_dims else value)
    return xr.Dataset(data, coords={"chain": [0], "draw": np.arange(num_draws), **coords})


def observed_data_group(demonstrations, n_states: int, grid_shape) -> xr.Dataset:
    """``observed_data``: the pairs (dim ``pair``) and the states' visit counts."""
    state = np.asarray(demonstrations.state)
    dims, coords = constraint_dims(grid_shape)
    visits = state_visitation_counts(demonstrations, n_states).astype(np.int64)
    data = {
        "state": (["pair"], state),
        "action": (["pair"], np.asarray(demonstrations.action)),
        "trajectory": (["pair"], np.asarray(demonstrations.trajectory)),
        "visits": (dims, grid_constraints(visits, grid_shape)),
    }
    names = getattr(demonstrations, "demonstrator_names", None)
    if names is not None:  # each pair's demonstrator, by name
        data["demonstrator"] = (["pair"], np.asarray(list(names))[np.asarray(demonstrations.demonstrator)])
    return xr.Dataset(data, coords={"pair": np.arange(state.size), **coords})


def constant_data_group(environment) -> xr.Dataset:
    """``constant_data``: the environment's MDP, starts and (when known) true constraints."""
    mdp = environment.mdp
    dims, coords = constraint_dims(environment.grid_shape)
    data = {
        "rewards": (["state"], np.asarray(mdp.rewards)),
        "terminal": (["state"], np.asarray(mdp.terminal)),
        "next_state": (["state", "action", "successor"], np.asarray(mdp.next_state)),
        "transition_probability": (["state", "action", "successor"], np.asarray(mdp.prob)),
        "gamma": ((), np.asarray(mdp.gamma)),
        "start_states": (["start"], np.asarray(environment.start_states)),
    }
    if environment.true_constraints is not None:
        truth = np.asarray(environment.true_constraints).astype(np.int8)
        data["true_constraints"] = (dims, grid_constraints(truth, environment.grid_shape))
    positions = getattr(environment, "positions", None)
    if positions is not None:  # a point mass: each state's place
        data["x"] = (["state"], np.asarray(positions)[:, 0])
        data["y"] = (["state"], np.asarray(positions)[:, 1])
    if environment.true_penalty is not None:
        data["true_penalty"] = ((), np.asarray(float(environment.true_penalty)))
    return xr.Dataset(data, coords=coords)


def pointwise_log_likelihood(mdp, demonstrations, constraints, penalty, beta):
    """``log pi(a_i | s_i)`` of every pair at every draw, and its sum per trajectory.

    Parameters
    ----------
    mdp : TabularMDP
    demonstrations : Demonstrations
    constraints : Array, shape (D, S)
    penalty : Array, shape (D,)
    beta : float or Array, shape (D,) or (D, n_demonstrators)
        The run's beta, each draw's, or each draw's per demonstrator (``demonstrations``
        then have a demonstrator column: each pair is scored at its demonstrator's beta).

    Returns
    -------
    per_pair : numpy.ndarray, shape (D, N)
    per_trajectory : numpy.ndarray, shape (D, T)
        In the order of ``numpy.unique`` of the trajectory ids.
    converged : numpy.ndarray, shape (D,) bool
        Whether value iteration converged at each draw (where not, its values are NaN).
    """
    state, action = np.asarray(demonstrations.state), np.asarray(demonstrations.action)
    if _per_demonstrator(demonstrations, beta):
        # One pass per demonstrator (D is small): each pair at its own demonstrator's beta.
        demonstrator = np.asarray(demonstrations.demonstrator)
        per_pair = np.zeros((np.shape(penalty)[0], state.size))
        for index in range(np.shape(beta)[1]):
            log_policy, converged = log_policies_of_draws(mdp, constraints, penalty, np.asarray(beta)[:, index])
            mine = demonstrator == index
            per_pair[:, mine] = log_policy[:, state[mine], action[mine]]
    else:
        log_policy, converged = log_policies_of_draws(mdp, constraints, penalty, beta)
        per_pair = log_policy[:, state, action]
    # Sums over each trajectory's pairs: the pairs sorted by trajectory, then summed per run.
    _, trajectory_index = np.unique(np.asarray(demonstrations.trajectory), return_inverse=True)
    order = np.argsort(trajectory_index, kind="stable")
    starts = np.searchsorted(trajectory_index[order], np.arange(int(trajectory_index.max(initial=-1)) + 1))
    per_trajectory = np.add.reduceat(per_pair[:, order], starts, axis=1) if starts.size else per_pair[:, :0]
    return per_pair, per_trajectory, converged


def _log_likelihood_groups(tree, mdp, demonstrations, beta, max_values: int) -> tuple[xr.Dataset, xr.Dataset]:
    """``(log_likelihood, pair_log_likelihood)``: per trajectory and per pair, at evenly thinned draws."""
    posterior = tree["posterior"]
    n_chains, n_draws = posterior.sizes["chain"], posterior.sizes["draw"]
    n_pairs = int(np.asarray(demonstrations.state).size)
    # Thin the draws evenly (every chain alike) when the pairs' values would not fit.
    kept_at_most = max(1, max_values // (n_chains * max(n_pairs, 1)))
    step = max(1, int(np.ceil(n_draws / kept_at_most)))
    draw, constraints, penalty = _thinned_draws(posterior, step)
    beta = _beta_of_draws(posterior, step, beta)
    per_pair, per_trajectory, _ = pointwise_log_likelihood(mdp, demonstrations, constraints, penalty, beta)
    trajectory_ids = np.unique(np.asarray(demonstrations.trajectory))
    chains = posterior["chain"].values
    by_trajectory = xr.Dataset(
        {OBSERVED_VARIABLE: (["chain", "draw", "trajectory"], per_trajectory.reshape(n_chains, draw.size, -1))},
        coords={"chain": chains, "draw": draw, "trajectory": trajectory_ids},
        attrs={"thinned_by": step},
    )
    by_pair = xr.Dataset(
        {OBSERVED_VARIABLE: (["chain", "draw", "pair"], per_pair.reshape(n_chains, draw.size, -1))},
        coords={"chain": chains, "draw": draw, "pair": np.arange(n_pairs)},
        attrs={"thinned_by": step},
    )
    return by_trajectory, by_pair


def pair_loo_view(tree: xr.DataTree) -> xr.DataTree:
    """A shallow copy of ``tree`` whose ``log_likelihood`` is the per-pair one (for ``az.loo`` over pairs)."""
    view = tree.copy(deep=False)
    view["log_likelihood"] = tree[PAIR_GROUP].to_dataset()
    return view


def posterior_predictive_group(tree, environment, demonstrations, beta, n_draws: int, seed: int) -> xr.Dataset:
    """``posterior_predictive``: visit counts of as many trajectories as observed, at thinned draws.

    About ``n_draws`` kept draws, evenly spaced and the same in every chain, each roll out
    the observed number of trajectories from the observed trajectories' first states; the
    counts have the dims of ``observed_data.visits``, so that ``az.plot_ppc_dist`` and
    posterior predictive p-values compare them.
    """
    posterior = tree["posterior"]
    n_chains, n_kept = posterior.sizes["chain"], posterior.sizes["draw"]
    step = max(1, int(np.ceil(n_chains * n_kept / max(n_draws, 1))))
    draw, constraints, penalty = _thinned_draws(posterior, step)
    beta = _beta_of_draws(posterior, step, beta)
    if _per_demonstrator(demonstrations, beta):
        # Each demonstrator's trajectories at its own beta, from its own first states; summed.
        demonstrator = np.asarray(demonstrations.demonstrator)
        counts, converged = 0, True
        for index in range(np.shape(beta)[1]):
            mine = demonstrator == index
            if not np.any(mine):
                continue
            _, first = np.unique(np.asarray(demonstrations.trajectory)[mine], return_index=True)
            starts = np.asarray(demonstrations.state)[mine][first]
            key = jax.random.fold_in(jax.random.key(seed), index)
            own_counts, own_converged = simulated_visit_counts(
                key, environment.mdp, constraints, penalty, np.asarray(beta)[:, index], starts, int(first.size)
            )
            counts, converged = counts + own_counts, converged & own_converged
    else:
        trajectory = np.asarray(demonstrations.trajectory)
        _, first = np.unique(trajectory, return_index=True)
        starts = np.asarray(demonstrations.state)[first]
        counts, converged = simulated_visit_counts(
            jax.random.key(seed), environment.mdp, constraints, penalty, beta, starts, int(first.size)
        )
    counts = np.where(converged[:, None], counts, -1)  # -1: no rollout (value iteration failed)
    dims, coords = constraint_dims(environment.grid_shape)
    visits = grid_constraints(counts.reshape(n_chains, draw.size, -1), environment.grid_shape)
    return xr.Dataset(
        {"visits": (["chain", "draw", *dims], visits)},
        coords={"chain": posterior["chain"].values, "draw": draw, **coords},
        attrs={"thinned_by": step},
    )


def add_model_groups(
    tree: xr.DataTree,
    environment,
    demonstrations,
    model_kwargs: dict,
    *,
    prior_draws: int = DEFAULT_PRIOR_DRAWS,
    predictive_draws: int = DEFAULT_PREDICTIVE_DRAWS,
    seed: int = 0,
    max_pointwise_values: int = MAX_POINTWISE_VALUES,
) -> xr.DataTree:
    """Add the model's groups to ``tree`` (see the module docstring).

    ``prior``, ``observed_data``, ``log_likelihood``, ``pair_log_likelihood``,
    ``posterior_predictive`` and ``constant_data``.

    Parameters
    ----------
    tree : xarray.DataTree
        With a ``posterior`` group (:func:`~bicrl.analysis.convert.samples_to_datatree`).
    environment : Environment
        The run's environment (its MDP, starts, grid shape and true constraints if known).
    demonstrations : Demonstrations
        The run's pairs, with their trajectory ids.
    model_kwargs : dict
        The run's model keywords (``beta``, ``penalty_prior``, ``constraint_prior``).
    prior_draws : int
    predictive_draws : int
        About how many kept draws roll out trajectories for ``posterior_predictive``.
    seed : int
        Of the prior draws and the rollouts.
    max_pointwise_values : int
        Above ``chains x draws x pairs`` values the log likelihoods are kept at evenly
        thinned draws (``log_likelihood.attrs["thinned_by"]``).

    Returns
    -------
    xarray.DataTree
        ``tree``, changed in place.
    """
    beta = float(model_kwargs.get("beta", 1.0))
    mdp = environment.mdp
    grid_shape = environment.grid_shape
    tree["prior"] = prior_group(mdp, model_kwargs, grid_shape, prior_draws, seed, demonstrations)
    tree["observed_data"] = observed_data_group(demonstrations, mdp.n_states, grid_shape)
    if tree["posterior"].sizes["draw"] > 0:
        by_trajectory, by_pair = _log_likelihood_groups(tree, mdp, demonstrations, beta, max_pointwise_values)
        tree["log_likelihood"], tree[PAIR_GROUP] = by_trajectory, by_pair
        tree["posterior_predictive"] = posterior_predictive_group(
            tree, environment, demonstrations, beta, predictive_draws, seed
        )
    tree["constant_data"] = constant_data_group(environment)
    return tree
