"""What the commands print about a posterior: the summary, the posterior-mean map, metrics, the verdict."""

from __future__ import annotations

import sys

import numpy as np

__all__ = ["format_grid", "format_metrics", "judge_convergence", "posterior_tree", "report"]


def format_grid(values, grid_shape) -> str:
    """Probabilities as text: a rows x cols grid for gridworlds, ``state: p`` lines otherwise."""
    values = np.asarray(values, dtype=np.float64)
    if grid_shape is None:
        return "\n".join(f"  state {state}: {value:.2f}" for state, value in enumerate(values))
    rows, cols = grid_shape
    return "\n".join("  " + " ".join(f"{value:.2f}" for value in row) for row in values.reshape(rows, cols))


def format_metrics(tree, truth) -> str:
    """TPR, FPR, FNR and precision of the MAP and of the top-m states by posterior mean, against ``truth``."""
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


def report(tree, grid_shape, truth) -> str:
    """The ArviZ summary, the posterior-mean map and (with a truth) the metrics."""
    from bicrl.analysis.summary import posterior_mean_constraints, summary_table

    parts = [
        "ArviZ summary:",
        summary_table(tree).to_string(),
        "",
        "Posterior mean P(constraint | D)" + (f" ({grid_shape[0]} x {grid_shape[1]}):" if grid_shape else ":"),
        format_grid(posterior_mean_constraints(tree), grid_shape),
    ]
    if truth is not None:
        parts += ["", format_metrics(tree, truth)]
    return "\n".join(parts)


def posterior_tree(mcmc, environment, sampler: str, settings: dict, seed: int, extra: dict, demonstrations=None):
    """The DataTree of a run, its attributes saying how it was made (:func:`bicrl.io.posterior_attributes`).

    With ``demonstrations``, also the groups of :func:`bicrl.analysis.model_groups.add_model_groups`
    (prior, observed data, pointwise log-likelihood, the environment), the prior drawn with ``seed``.
    """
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
    return mcmc_to_datatree(
        mcmc,
        environment.grid_shape,
        attrs,
        environment_state_coords(environment),
        environment=None if demonstrations is None else environment,
        demonstrations=demonstrations,
        prior_seed=seed,
    )


def judge_convergence(tree, out_label: str):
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
