"""Figures of planned policies (:mod:`bicrl.analysis.planning`): return against risk, and the policies on the grid."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from bicrl.analysis.plots import plot_constraint_map

__all__ = ["discounted_occupancy", "planning_figure", "plot_policy", "plot_tradeoff", "policy_moves"]

_COLOURS = {
    "bayes_optimal": "tab:blue",
    "chance_constrained": "tab:green",
    "map": "tab:red",
    "mean_threshold": "tab:orange",
    "truth": "tab:purple",
}
# Arrows of states the policy visits less than this (expected discounted visits from the starts) are drawn faint.
_VISITED = 0.01


def policy_moves(mdp, actions, grid_shape) -> tuple[np.ndarray, np.ndarray]:
    """The expected ``(row, col)`` displacement of one step from each state under its action, each shape (S,).

    Read from the transitions, so that it needs no action names (a gridworld's or a point mass's).
    """
    rows, cols = grid_shape
    next_state = np.asarray(mdp.next_state)
    prob = np.asarray(mdp.prob, dtype=np.float64)
    states = np.arange(mdp.n_states)
    successors, weights = next_state[states, actions], prob[states, actions]
    row, col = np.divmod(states, cols)
    next_row, next_col = np.divmod(successors, cols)
    return (weights * (next_row - row[:, None])).sum(axis=1), (weights * (next_col - col[:, None])).sum(axis=1)


def discounted_occupancy(mdp, actions, start_states) -> np.ndarray:
    """Expected discounted visits ``sum_t gamma^t P(s_t = s)`` of each state, from a uniform start, shape (S,)."""
    from scipy import sparse
    from scipy.sparse.linalg import spsolve

    from bicrl.analysis.policy_evaluation import policy_transition_matrix

    start = np.zeros(mdp.n_states)
    np.add.at(start, np.asarray(start_states), 1.0 / len(start_states))
    system = sparse.identity(mdp.n_states, format="csc") - float(mdp.gamma) * policy_transition_matrix(mdp, actions).T
    return np.asarray(spsolve(sparse.csc_matrix(system), start))


def plot_policy(ax, policy, environment, posterior_mean, title: str = ""):
    """Arrows of a policy's moves over the posterior constraint map (true constraints outlined in red).

    States the policy visits (expected discounted visits >= 0.01) get bold arrows, the others faint ones.
    """
    plot_constraint_map(ax, posterior_mean, environment, title=title, colorbar=False)
    mdp = environment.mdp
    rows, cols = environment.grid_shape
    drow, dcol = policy_moves(mdp, policy.actions, environment.grid_shape)
    visited = discounted_occupancy(mdp, policy.actions, environment.start_states) >= _VISITED
    live = ~np.asarray(mdp.terminal, dtype=bool)
    row, col = np.divmod(np.arange(mdp.n_states), cols)
    colour = _COLOURS.get(policy.method, "black")
    for mask, alpha in ((live & ~visited, 0.3), (live & visited, 1.0)):
        # Data coordinates: a row step points down the image, as the rows do.
        ax.quiver(
            col[mask],
            row[mask],
            dcol[mask],
            drow[mask],
            color=colour,
            alpha=alpha,
            angles="xy",
            scale_units="xy",
            scale=1.4,
            width=0.006,
        )
    ax.set_xlim(-0.5, cols - 0.5)
    ax.set_ylim(rows - 0.5, -0.5)


def plot_tradeoff(ax, policies):
    """Return against violation probability: under the posterior (filled) and the truth (hollow), per policy."""
    from bicrl.analysis.planning import METHODS

    for policy in policies.values():
        colour = _COLOURS.get(policy.method, "black")
        metrics = policy.metrics
        risk, value = float(metrics.violation_probability.mean()), float(metrics.expected_return.mean())
        ax.plot(risk, value, "o", color=colour, markersize=8, label=METHODS[policy.method])
        if metrics.true_violation_probability is not None and metrics.true_return is not None:
            true_risk = float(metrics.true_violation_probability.mean())
            true_value = float(metrics.true_return.mean())
            ax.plot(true_risk, true_value, "s", color=colour, markerfacecolor="none", markersize=9)
            ax.plot([risk, true_risk], [value, true_value], color=colour, linewidth=0.8, alpha=0.6)
        if policy.frontier:
            frontier = sorted(policy.frontier, key=lambda entry: entry.lagrange_multiplier)
            ax.plot(
                [entry.violation_probability for entry in frontier],
                [entry.expected_return for entry in frontier],
                ".:",
                color="grey",
                linewidth=0.8,
                label="Lagrangian candidates",
            )
            ax.axvline(policy.risk, color=colour, linestyle="--", linewidth=0.8)
    ax.set_xlabel("P(violation): posterior (filled), truth (hollow)")
    ax.set_ylabel("expected discounted return")
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)


def planning_figure(environment, policies, posterior_mean) -> Figure:
    """Return against risk of every policy, and on a grid each policy's arrows (the oracle's left out).

    Parameters
    ----------
    environment : Environment
    policies : dict of PlannedPolicy
        From :func:`bicrl.analysis.planning.plan_policies`.
    posterior_mean : array_like, shape (S,)
        ``P(C_s = 1 | D)``, the maps' background.

    Returns
    -------
    matplotlib.figure.Figure
        Made without pyplot (``figure.savefig(path)`` writes it).
    """
    from bicrl.analysis.planning import METHODS

    shown = [policy for policy in policies.values() if policy.method != "truth"]
    maps = shown if environment.grid_shape is not None else []
    figure = Figure(figsize=(5.0 + 4.0 * len(maps), 4.2), layout="constrained")
    axes = np.atleast_1d(figure.subplots(1, 1 + len(maps)))
    plot_tradeoff(axes[0], policies)
    for ax, policy in zip(axes[1:], maps, strict=True):
        plot_policy(ax, policy, environment, posterior_mean, title=METHODS[policy.method])
    return figure
