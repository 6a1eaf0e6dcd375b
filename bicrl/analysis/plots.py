"""Figures in the style of the paper's Figure 1."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from bicrl.model.demonstrations import Demonstrations, state_visitation_counts
from bicrl.model.environment import Environment

__all__ = ["figure1", "plot_constraint_map"]


def plot_constraint_map(ax, posterior_mean, environment: Environment, title: str = "", colorbar: bool = True):
    """Draw the posterior constraint probability of each grid cell on ``ax``.

    True constraints (where known) are outlined in red; goals marked ``G``, starts ``S``.

    Parameters
    ----------
    ax : matplotlib Axes
    posterior_mean : array_like, shape (S,)
    environment : Environment
        Must be a gridworld (``grid_shape`` set).
    """
    if environment.grid_shape is None:
        raise ValueError("environment must be a gridworld (grid_shape is None)")
    rows, cols = environment.grid_shape
    image = ax.imshow(np.asarray(posterior_mean).reshape(rows, cols), cmap="Greys", vmin=0.0, vmax=1.0)
    if colorbar:
        ax.figure.colorbar(image, ax=ax, fraction=0.04, label="P(constraint | D)")
    _mark_cells(ax, environment)
    ax.set_title(title)
    return image


def _mark_cells(ax, environment: Environment):
    rows, cols = environment.grid_shape
    if environment.true_constraints is not None:
        for state in np.flatnonzero(environment.true_constraints):
            row, col = divmod(int(state), cols)
            ax.add_patch(Rectangle((col - 0.5, row - 0.5), 1, 1, fill=False, edgecolor="red", linewidth=2))
    for state in np.flatnonzero(np.asarray(environment.mdp.terminal)):
        row, col = divmod(int(state), cols)
        ax.text(col, row, "G", ha="center", va="center", color="tab:green", fontsize=12, fontweight="bold")
    for state in environment.start_states:
        row, col = divmod(int(state), cols)
        ax.text(col, row, "S", ha="center", va="center", color="tab:blue", fontsize=12, fontweight="bold")
    ax.set_xticks(range(cols))
    ax.set_yticks(range(rows))


def figure1(posterior_mean, environment: Environment, demonstrations: Demonstrations):
    """Expert state visitation (left) and posterior mean constraint map (right).

    Parameters
    ----------
    posterior_mean : array_like, shape (S,)
        Posterior probability of each state being a constraint.
    environment : Environment
        A gridworld; its true constraints, goals and starts are marked.
    demonstrations : Demonstrations
        The data; their state-visitation frequencies are shown.

    Returns
    -------
    matplotlib.figure.Figure
        Made without pyplot, so it needs no display or backend and no ``plt.close``;
        ``figure.savefig(path)`` writes it.
    """
    if environment.grid_shape is None:
        raise ValueError("environment must be a gridworld (grid_shape is None)")
    rows, cols = environment.grid_shape
    counts = state_visitation_counts(demonstrations, environment.mdp.n_states)
    frequency = counts / max(counts.sum(), 1)
    figure = Figure(figsize=(11, 4.2), layout="constrained")
    ax_visits, ax_map = figure.subplots(1, 2)
    image = ax_visits.imshow(frequency.reshape(rows, cols), cmap="Blues")
    figure.colorbar(image, ax=ax_visits, fraction=0.04, label="visitation frequency")
    _mark_cells(ax_visits, environment)
    ax_visits.set_title(f"Expert state visitation ({demonstrations.n_pairs} pairs)")
    plot_constraint_map(ax_map, posterior_mean, environment, title="Posterior mean of the constraints")
    return figure
