"""Posterior summaries of a BICRL DataTree: mean map, MAP, classification metrics.

The per-state results (:func:`posterior_mean_constraints`, :func:`map_constraints`,
:func:`top_m_constraints` of a DataArray) are :class:`xarray.DataArray` objects with the
posterior's state dims and coordinates: ``(row, col)`` for a gridworld, ``(state,)``
otherwise, with a point mass's ``x`` and ``y``. :func:`state_vector` flattens any of them to
the ``(S,)`` numpy array of state ids (row-major, ``s = row * cols + col``) that the MDP's
arrays use.

R-hat, ESS and MCSE come from ArviZ (:func:`summary_table` wraps ``az.summary``);
nothing here re-implements them.
"""

from __future__ import annotations

import arviz as az
import numpy as np
import pandas as pd
import xarray as xr

from bicrl.model.bicrl_model import CONSTRAINTS_SITE, PENALTY_SITE

__all__ = [
    "classification_metrics",
    "map_constraints",
    "posterior_mean_constraints",
    "posterior_mean_penalty",
    "state_vector",
    "summary_table",
    "top_m_constraints",
]

# The state dims of a gridworld's constraints, in the order of the state ids (row-major).
_GRID_DIMS = ("row", "col")


def state_vector(values) -> np.ndarray:
    """Per-state values as a flat numpy array in state-id order.

    Parameters
    ----------
    values : xarray.DataArray or array_like
        A DataArray over the state dims ``(row, col)`` (in either order) or ``(state,)``,
        or any array of the states' values in state order.

    Returns
    -------
    numpy.ndarray, shape (S,)
        Row-major for a grid: entry ``row * cols + col``.
    """
    if isinstance(values, xr.DataArray) and set(values.dims) == set(_GRID_DIMS):
        # The state ids are row-major whatever order an operation left the dims in.
        values = values.transpose(*_GRID_DIMS)
    return np.asarray(values).reshape(-1)


def posterior_mean_constraints(tree) -> xr.DataArray:
    """Posterior probability of each state being a constraint.

    Parameters
    ----------
    tree : xarray.DataTree
        With ``posterior.constraints``.

    Returns
    -------
    xarray.DataArray, shape (rows, cols) or (S,)
        The mean over chains and draws, with the posterior's state dims and coordinates
        (``state_vector`` of it: shape (S,), in state order).
    """
    constraints = tree["posterior"][CONSTRAINTS_SITE]
    return constraints.mean(dim=("chain", "draw")).rename("posterior_mean_constraints")


def posterior_mean_penalty(tree) -> float:
    """Posterior mean of the penalty over all chains and draws."""
    return float(tree["posterior"][PENALTY_SITE].mean().values)


def _scalar_or_tasks(value):
    """A shared penalty as a float; per-task penalties as a float array (T,)."""
    value = np.asarray(value, dtype=float)
    return float(value) if value.ndim == 0 else value


def map_constraints(tree) -> tuple[xr.DataArray, float]:
    """The MAP estimate (highest log joint visited by any chain): constraints and penalty.

    Uses the ``map_estimate`` group that :func:`~bicrl.analysis.convert.mcmc_to_datatree`
    writes; without it, the draw with the highest ``sample_stats.lp``.

    Returns
    -------
    constraints : xarray.DataArray of bool, shape (rows, cols) or (S,)
        With the posterior's state dims and coordinates.
    penalty : float, or ndarray of shape (T,)
        One per task with per-task penalties (``penalty`` of dims (chain, draw, task)).
    """
    if "map_estimate" in tree.children:
        group = tree["map_estimate"]
        best = int(np.argmax(group["lp"].values))
        constraints = group[CONSTRAINTS_SITE].isel(chain=best)
        penalty = _scalar_or_tasks(group[PENALTY_SITE].values[best])
    else:
        lp = tree["sample_stats"]["lp"].values
        chain, draw = np.unravel_index(int(np.argmax(lp)), lp.shape)
        constraints = tree["posterior"][CONSTRAINTS_SITE].isel(chain=chain, draw=draw)
        penalty = _scalar_or_tasks(tree["posterior"][PENALTY_SITE].values[chain, draw])
    # The sample coordinates of the chosen draw say nothing about the states.
    constraints = constraints.drop_vars([name for name in ("chain", "draw") if name in constraints.coords])
    return constraints.astype(bool).rename("map_constraints"), penalty


def top_m_constraints(posterior_mean, m: int):
    """Boolean mask of the ``m`` states of largest posterior mean (ties: lower state id first).

    Parameters
    ----------
    posterior_mean : xarray.DataArray or array_like, shape (rows, cols) or (S,)
        For instance :func:`posterior_mean_constraints`.
    m : int

    Returns
    -------
    xarray.DataArray or numpy.ndarray of bool
        Of ``posterior_mean``'s dims and coordinates for a DataArray; otherwise shape (S,).

    Raises
    ------
    ValueError
        If ``m`` is not in ``[0, S]``.
    """
    flat = state_vector(posterior_mean)
    if not 0 <= m <= flat.size:
        raise ValueError(f"m must lie in [0, {flat.size}], got {m}")
    order = np.argsort(-flat, kind="stable")
    mask = np.zeros(flat.size, dtype=bool)
    mask[order[:m]] = True
    if not isinstance(posterior_mean, xr.DataArray):
        return mask
    template = posterior_mean.transpose(*_GRID_DIMS) if set(posterior_mean.dims) == set(_GRID_DIMS) else posterior_mean
    return template.copy(data=mask.reshape(template.shape)).rename("top_m_constraints")


def classification_metrics(predicted, truth) -> dict[str, float]:
    """TPR, FPR, FNR and precision of a predicted constraint set against the truth.

    Parameters
    ----------
    predicted, truth : xarray.DataArray or array_like of bool
        Arrays of the same shape, or DataArrays over the state dims (compared in state
        order through :func:`state_vector`, so a ``(row, col)`` DataArray matches an
        ``(S,)`` truth).

    Returns
    -------
    dict
        ``tpr = TP / (TP + FN)``, ``fpr = FP / (FP + TN)``, ``fnr = 1 - tpr``,
        ``precision = TP / (TP + FP)`` (NaN where a denominator is 0).

    Raises
    ------
    ValueError
        If the shapes differ.
    """
    predicted, truth = (state_vector(x) if isinstance(x, xr.DataArray) else x for x in (predicted, truth))
    predicted = np.asarray(predicted, dtype=bool)
    truth = np.asarray(truth, dtype=bool)
    if predicted.shape != truth.shape:
        raise ValueError(f"predicted has shape {predicted.shape} but truth has {truth.shape}")
    true_positive = np.sum(predicted & truth)
    false_positive = np.sum(predicted & ~truth)
    false_negative = np.sum(~predicted & truth)
    true_negative = np.sum(~predicted & ~truth)

    def ratio(numerator, denominator):
        return float(numerator / denominator) if denominator else float("nan")

    return {
        "tpr": ratio(true_positive, true_positive + false_negative),
        "fpr": ratio(false_positive, false_positive + true_negative),
        "fnr": ratio(false_negative, true_positive + false_negative),
        "precision": ratio(true_positive, true_positive + false_positive),
    }


def summary_table(tree, var_names=None) -> pd.DataFrame:
    """ArviZ summary (mean, sd, interval, ESS, R-hat, MCSE) of the continuous sites by default."""
    if var_names is None:
        var_names = [name for name in tree["posterior"].data_vars if name != CONSTRAINTS_SITE]
    return az.summary(tree, var_names=var_names)
