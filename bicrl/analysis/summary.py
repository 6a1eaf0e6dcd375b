"""Posterior summaries of a BICRL DataTree: mean map, MAP, classification metrics.

R-hat, ESS and MCSE come from ArviZ (:func:`summary_table` wraps ``az.summary``);
nothing here re-implements them.
"""

from __future__ import annotations

import arviz as az
import numpy as np
import pandas as pd

from bicrl.model.bicrl_model import CONSTRAINTS_SITE, PENALTY_SITE

__all__ = [
    "classification_metrics",
    "map_constraints",
    "posterior_mean_constraints",
    "posterior_mean_penalty",
    "summary_table",
    "top_m_constraints",
]


def _flat_state(values) -> np.ndarray:
    """Stack the non-sample dims of a constraints DataArray into one state axis."""
    return np.asarray(values).reshape(-1)


def posterior_mean_constraints(tree) -> np.ndarray:
    """Posterior probability of each state being a constraint, shape (S,) (row-major for grids)."""
    constraints = tree["posterior"][CONSTRAINTS_SITE]
    return _flat_state(constraints.mean(dim=("chain", "draw")).values)


def posterior_mean_penalty(tree) -> float:
    """Posterior mean of the penalty over all chains and draws."""
    return float(tree["posterior"][PENALTY_SITE].mean().values)


def map_constraints(tree) -> tuple[np.ndarray, float]:
    """The MAP estimate (highest log joint visited by any chain): constraints (S,) and penalty.

    Uses the ``map_estimate`` group that :func:`~bicrl.analysis.convert.mcmc_to_datatree`
    writes; without it, the draw with the highest ``sample_stats.lp``.
    """
    if "map_estimate" in tree.children:
        group = tree["map_estimate"]
        best = int(np.argmax(group["lp"].values))
        constraints = group[CONSTRAINTS_SITE].isel(chain=best).values
        return _flat_state(constraints).astype(bool), float(group[PENALTY_SITE].values[best])
    lp = tree["sample_stats"]["lp"].values
    chain, draw = np.unravel_index(int(np.argmax(lp)), lp.shape)
    constraints = tree["posterior"][CONSTRAINTS_SITE].isel(chain=chain, draw=draw).values
    return _flat_state(constraints).astype(bool), float(tree["posterior"][PENALTY_SITE].values[chain, draw])


def top_m_constraints(posterior_mean, m: int) -> np.ndarray:
    """Boolean mask of the ``m`` states of largest posterior mean (ties: lower state id first)."""
    posterior_mean = np.asarray(posterior_mean)
    if not 0 <= m <= posterior_mean.size:
        raise ValueError(f"m must lie in [0, {posterior_mean.size}], got {m}")
    order = np.argsort(-posterior_mean, kind="stable")
    mask = np.zeros(posterior_mean.size, dtype=bool)
    mask[order[:m]] = True
    return mask


def classification_metrics(predicted, truth) -> dict[str, float]:
    """TPR, FPR, FNR and precision of a predicted constraint set against the truth.

    Parameters
    ----------
    predicted, truth : array_like, shape (S,), bool

    Returns
    -------
    dict
        ``tpr = TP / (TP + FN)``, ``fpr = FP / (FP + TN)``, ``fnr = 1 - tpr``,
        ``precision = TP / (TP + FP)`` (NaN where a denominator is 0).
    """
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
