"""The constraint map of a posterior file: where the constraints are, what the data saw, what they did not.

:func:`constraint_map_figure` draws the posterior mean of every constraint bit (the
paper's Figure 1, right) from a POSTERIOR.nc's DataTree alone, with what the file stores
beside the draws: the true constraints, goals and starts (``constant_data``), the
demonstrations (``observed_data``) and the states they never approach. A point mass is
drawn on its ``x`` and ``y`` axes (:func:`map_layout`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle

from bicrl.analysis.figure_data import (
    checked_states,
    n_states,
    never_approached_states,
    observed_pairs,
    per_state,
    run_label,
    set_title,
    true_constraints,
    variable,
)
from bicrl.model.bicrl_model import CONSTRAINTS_SITE

__all__ = ["OVERLAYS", "MapLayout", "constraint_map_figure", "map_layout", "outline_cells"]

OVERLAYS = ("auto", "trajectories", "visits", "none")
"""What :func:`constraint_map_figure` draws of the demonstrations over the map (``auto``: trajectories
for a point mass, visits for any other grid, where lines along cell centres would hide the map)."""

TRUTH_COLOR = "red"
GOAL_COLOR = "tab:green"
START_COLOR = "gold"
DEMONSTRATION_COLOR = "tab:blue"
UNAPPROACHED_COLOR = "tab:orange"
UNAPPROACHED_HATCH = "///"


class MapLayout(NamedTuple):
    """Where a grid's states are drawn: their cells' edges in the axes' data coordinates.

    Attributes
    ----------
    grid_shape : (rows, cols)
    x_edges : ndarray, shape (cols + 1,)
        From left to right.
    y_edges : ndarray, shape (rows + 1,)
        ``y_edges[r]`` is the top edge of row ``r`` (row 0 is drawn on top).
    xlabel, ylabel : str
    point_mass : bool
        Whether the axes are the point mass's ``x`` and ``y`` (else columns and rows).
    """

    grid_shape: tuple
    x_edges: np.ndarray
    y_edges: np.ndarray
    xlabel: str
    ylabel: str
    point_mass: bool

    @property
    def extent(self) -> tuple:
        """``imshow``'s ``extent`` (left, right, bottom, top), to be drawn with ``origin="upper"``."""
        return (self.x_edges[0], self.x_edges[-1], self.y_edges[-1], self.y_edges[0])

    def centres(self, states) -> tuple[np.ndarray, np.ndarray]:
        """``(x, y)`` of the cell centres of the row-major ``states``."""
        rows, cols = np.divmod(np.asarray(states, dtype=np.int64), self.grid_shape[1])
        return (self.x_edges[cols] + self.x_edges[cols + 1]) / 2, (self.y_edges[rows] + self.y_edges[rows + 1]) / 2

    def cell_size(self) -> float:
        """The smaller side of a cell, in data units."""
        return float(min(abs(self.x_edges[1] - self.x_edges[0]), abs(self.y_edges[0] - self.y_edges[1])))


def _grid_shape(tree):
    constraints = tree["posterior"][CONSTRAINTS_SITE]
    if constraints.dims[2:] == ("row", "col"):
        return int(constraints.sizes["row"]), int(constraints.sizes["col"])
    return None


def _positions(tree, grid_shape):
    """The point mass's ``x`` and ``y`` of each state, each of shape (rows, cols), or None."""
    size = grid_shape[0] * grid_shape[1]
    x, y = per_state(tree, "constant_data", "x", size), per_state(tree, "constant_data", "y", size)
    if x is None or y is None:  # a file without constant_data: the posterior's coordinates
        coords = tree["posterior"][CONSTRAINTS_SITE].coords
        if "x" not in coords or "y" not in coords or coords["x"].size != size or coords["y"].size != size:
            return None
        x, y = coords["x"].values, coords["y"].values
    return np.asarray(x, dtype=float).reshape(grid_shape), np.asarray(y, dtype=float).reshape(grid_shape)


def map_layout(tree) -> MapLayout | None:
    """The :class:`MapLayout` of a grid posterior; None for a tabular one (dims ``state``).

    A point mass (``x`` and ``y`` per state, evenly spaced, ``x`` growing along columns and
    ``y`` upwards along rows, as :mod:`bicrl.model.pointmass` lays them out) is drawn on
    its ``x`` and ``y``, each cell centred on its state's position; any other grid on
    columns and rows, row 0 on top.
    """
    grid_shape = _grid_shape(tree)
    if grid_shape is None:
        return None
    rows, cols = grid_shape
    by_index = MapLayout(grid_shape, np.arange(cols + 1) - 0.5, np.arange(rows + 1) - 0.5, "col", "row", False)
    positions = _positions(tree, grid_shape)
    if positions is None or rows < 2 or cols < 2:
        return by_index
    x, y = positions
    x_line, y_line = x[0], y[:, 0]
    dx, dy = np.diff(x_line), -np.diff(y_line)
    regular = (
        np.all(np.isfinite(x))
        and np.all(np.isfinite(y))
        and np.allclose(x, x_line[None, :])
        and np.allclose(y, y_line[:, None])
        and np.all(dx > 0)
        and np.all(dy > 0)
        and np.allclose(dx, dx[0])
        and np.allclose(dy, dy[0])
    )
    if not regular:
        return by_index
    x_edges = np.append(x_line - dx[0] / 2, x_line[-1] + dx[0] / 2)
    y_edges = np.append(y_line + dy[0] / 2, y_line[-1] - dy[0] / 2)
    return MapLayout(grid_shape, x_edges, y_edges, "x", "y", True)


def outline_cells(ax, mask, layout: MapLayout, color: str, linewidth: float = 2.5) -> None:
    """Draw the boundary of the set of cells ``mask`` (S,): every side between a cell in it and one outside.

    A region of many cells (a point mass's constraint disc) gets one outline, not a square
    around each cell.
    """
    rows, cols = layout.grid_shape
    mask = np.asarray(mask, dtype=bool).reshape(rows, cols)
    inside = np.pad(mask, 1)
    x, y = layout.x_edges, layout.y_edges
    segments = []
    for row, col in zip(*np.nonzero(mask), strict=True):
        if not inside[row, col + 1]:  # the cell above
            segments.append([(x[col], y[row]), (x[col + 1], y[row])])
        if not inside[row + 2, col + 1]:  # below
            segments.append([(x[col], y[row + 1]), (x[col + 1], y[row + 1])])
        if not inside[row + 1, col]:  # left
            segments.append([(x[col], y[row]), (x[col], y[row + 1])])
        if not inside[row + 1, col + 2]:  # right
            segments.append([(x[col + 1], y[row]), (x[col + 1], y[row + 1])])
    ax.add_collection(LineCollection(segments, colors=color, linewidths=linewidth, capstyle="projecting", zorder=4))


def _hatch_cells(ax, mask, layout: MapLayout) -> None:
    rows, cols = layout.grid_shape
    x, y = layout.x_edges, layout.y_edges
    cells = [
        Rectangle((x[col], y[row + 1]), x[col + 1] - x[col], y[row] - y[row + 1])
        for row, col in zip(*np.nonzero(np.asarray(mask).reshape(rows, cols)), strict=True)
    ]
    ax.add_collection(
        PatchCollection(
            cells, facecolor="none", edgecolor=UNAPPROACHED_COLOR, hatch=UNAPPROACHED_HATCH, linewidth=0, zorder=2
        )
    )


def _trajectory_lines(ax, states, trajectory, layout: MapLayout) -> int:
    """Each trajectory as a line through its states' centres; the number of trajectories drawn.

    Each trajectory's line is shifted by its own fraction of up to a quarter cell, so that
    paths through the same cells stay apart and how many took a route shows.
    """
    ids, index = np.unique(trajectory, return_inverse=True)
    x, y = layout.centres(states)
    shifts = np.linspace(-0.25, 0.25, ids.size) * layout.cell_size() if ids.size > 1 else np.zeros(1)
    lines = [np.column_stack([x[index == k] + shifts[k], y[index == k] + shifts[k]]) for k in range(ids.size)]
    alpha = float(np.clip(8.0 / ids.size, 0.25, 0.9))
    ax.add_collection(LineCollection(lines, colors=DEMONSTRATION_COLOR, linewidths=1.0, alpha=alpha, zorder=3))
    return int(ids.size)


def _visit_circles(ax, states, layout: MapLayout, size: int) -> int:
    """A circle on every demonstrated state, its area proportional to the state's visits; their number."""
    counts = np.bincount(states, minlength=size)
    visited = np.flatnonzero(counts)
    x, y = layout.centres(visited)
    # Diameter of the most visited state's circle: 80% of a cell, in points (the axes are about 75% of the width).
    cell_points = 0.8 * 0.75 * 72 * ax.figure.get_size_inches()[0] / layout.grid_shape[1]
    areas = cell_points**2 * counts[visited] / counts.max()
    ax.scatter(x, y, s=areas, facecolors="none", edgecolors=DEMONSTRATION_COLOR, linewidths=1.2, zorder=3)
    return int(visited.size)


def _map_axes(ax, layout: MapLayout) -> None:
    rows, cols = layout.grid_shape
    ax.set_xlabel(layout.xlabel)
    ax.set_ylabel(layout.ylabel)
    ax.set_xlim(layout.x_edges[0], layout.x_edges[-1])
    ax.set_ylim(layout.y_edges[-1], layout.y_edges[0])  # row 0 on top: y falls with the row
    if not layout.point_mass:  # every cell numbered on small grids, matplotlib's integer ticks beyond
        if cols <= 20:
            ax.set_xticks(range(cols))
        if rows <= 20:
            ax.set_yticks(range(rows))
    ax.set_aspect("equal")


class _Marks(NamedTuple):
    """What the file says beside the draws, per state (each None where the file does not say)."""

    truth: np.ndarray | None
    unapproached: np.ndarray | None
    goals: np.ndarray | None
    starts: np.ndarray | None
    pairs: tuple | None


def _marks(tree, size: int) -> _Marks:
    terminal = per_state(tree, "constant_data", "terminal", size)
    starts = variable(tree, "constant_data", "start_states")
    return _Marks(
        truth=true_constraints(tree, size),
        unapproached=never_approached_states(tree),
        goals=None if terminal is None else terminal.astype(bool),
        starts=None if starts is None else np.unique(checked_states(starts, "constant_data/start_states", size)),
        pairs=observed_pairs(tree, size),
    )


def _unapproached_handle(count: int) -> Patch:
    return Patch(
        facecolor="white",
        edgecolor=UNAPPROACHED_COLOR,
        hatch=UNAPPROACHED_HATCH,
        label=f"never approached ({count} states): no demonstrated state steps into it, so its value is the prior's",
    )


def _start_handle() -> Line2D:
    return Line2D(
        [], [], linestyle="none", marker="*", markersize=13, color=START_COLOR, markeredgecolor="black", label="start"
    )


def constraint_map_figure(tree, overlay: str = "auto") -> Figure:
    """The posterior mean of every constraint bit as a map, with what the data saw.

    Drawn: ``P(constraint | D)`` of each state (grey scale, with a colour bar); the true
    constraints outlined in red and the goals in green where ``constant_data`` stores them,
    the starts as stars; the states the demonstrations never approach
    (:func:`~bicrl.analysis.figure_data.never_approached_states`) hatched; and the
    demonstrations (``observed_data``) overlaid. A point mass is drawn on its ``x`` and
    ``y`` axes, any other grid on columns and rows (:func:`map_layout`), a tabular
    posterior as a bar per state. The title names the run and its convergence verdict; the
    legend below the map explains each mark drawn.

    Parameters
    ----------
    tree : xarray.DataTree
        A posterior, as :func:`bicrl.io.read_posterior` returns it.
    overlay : {"auto", "trajectories", "visits", "none"}
        The demonstrations as one line per trajectory through its states' cells, as a
        circle per demonstrated state of area proportional to its visits, or not at all;
        ``"auto"``: trajectories for a point mass (recorded paths), visits for any other
        grid (its trajectories' lines along cell centres, many on top of each other, would
        hide the map).

    Returns
    -------
    matplotlib.figure.Figure
        Made without pyplot; ``figure.savefig(path)`` writes it.

    Raises
    ------
    ValueError
        If ``overlay`` is not one of :data:`OVERLAYS`, or a stored group does not match
        the posterior's states (naming the group and the variable).
    """
    if overlay not in OVERLAYS:
        raise ValueError(f"overlay must be one of {', '.join(OVERLAYS)}, got {overlay!r}")
    from bicrl.analysis.summary import posterior_mean_constraints, state_vector

    size = n_states(tree)
    mean = state_vector(posterior_mean_constraints(tree))
    marks = _marks(tree, size)
    layout = map_layout(tree)
    if layout is None:
        return _bar_map(tree, mean, marks)

    if overlay == "auto":
        overlay = "trajectories" if layout.point_mass else "visits"
    rows, cols = layout.grid_shape
    width = 8.0
    figure = Figure(figsize=(width, min(max(0.7 * width * rows / cols + 2.4, 5.0), 12.0)), layout="constrained")
    ax = figure.add_subplot()
    image = ax.imshow(
        mean.reshape(rows, cols), cmap="Greys", vmin=0.0, vmax=1.0, extent=layout.extent, origin="upper", zorder=1
    )
    figure.colorbar(image, ax=ax, fraction=0.046, pad=0.02, label="P(constraint | D), posterior mean")
    handles = []
    if marks.truth is not None:
        outline_cells(ax, marks.truth, layout, TRUTH_COLOR)
        handles.append(Patch(facecolor="none", edgecolor=TRUTH_COLOR, linewidth=2.5, label="true constraint"))
    if marks.goals is not None and np.any(marks.goals):
        outline_cells(ax, marks.goals, layout, GOAL_COLOR)
        handles.append(Patch(facecolor="none", edgecolor=GOAL_COLOR, linewidth=2.5, label="goal"))
    if marks.starts is not None and marks.starts.size:
        x, y = layout.centres(marks.starts)
        ax.scatter(x, y, marker="*", s=260, color=START_COLOR, edgecolors="black", linewidths=0.8, zorder=5)
        handles.append(_start_handle())
    if marks.pairs is not None and overlay != "none" and marks.pairs[0].size:
        if overlay == "trajectories":
            count = _trajectory_lines(ax, *marks.pairs, layout)
            handles.append(Line2D([], [], color=DEMONSTRATION_COLOR, label=f"demonstrations ({count} trajectories)"))
        else:
            count = _visit_circles(ax, marks.pairs[0], layout, size)
            handles.append(
                Line2D(
                    [],
                    [],
                    linestyle="none",
                    marker="o",
                    markerfacecolor="none",
                    markeredgecolor=DEMONSTRATION_COLOR,
                    label=f"demonstrated states ({count}; circle area ~ visits)",
                )
            )
    if marks.unapproached is not None and np.any(marks.unapproached):
        _hatch_cells(ax, marks.unapproached, layout)
        handles.append(_unapproached_handle(int(marks.unapproached.sum())))
    _map_axes(ax, layout)
    kind = "point mass" if layout.point_mass else "grid"
    ax.set_title(f"Posterior mean of the constraints ({rows} x {cols} {kind})")
    set_title(figure, tree, f"Constraint map: {run_label(tree)}")
    if handles:
        figure.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 2), fontsize=9)
    return figure


def _bar_map(tree, mean, marks: _Marks) -> Figure:
    """A tabular posterior's constraint probabilities: one bar per state."""
    size = mean.size
    figure = Figure(figsize=(min(max(6.0, 0.25 * size + 2.0), 16.0), 5.0), layout="constrained")
    ax = figure.add_subplot()
    states = np.arange(size)
    ax.bar(states, mean, color="0.4", width=0.8, zorder=2)
    handles = [Patch(facecolor="0.4", label="P(constraint | D), posterior mean")]
    if marks.truth is not None:
        for state in np.flatnonzero(marks.truth):
            ax.add_patch(Rectangle((state - 0.4, 0), 0.8, 1, fill=False, edgecolor=TRUTH_COLOR, linewidth=2, zorder=3))
        handles.append(Patch(facecolor="none", edgecolor=TRUTH_COLOR, linewidth=2, label="true constraint"))
    if marks.unapproached is not None and np.any(marks.unapproached):
        cells = [Rectangle((state - 0.5, 0), 1, 1) for state in np.flatnonzero(marks.unapproached)]
        ax.add_collection(
            PatchCollection(
                cells, facecolor="none", edgecolor=UNAPPROACHED_COLOR, hatch=UNAPPROACHED_HATCH, linewidth=0, zorder=1
            )
        )
        handles.append(_unapproached_handle(int(marks.unapproached.sum())))
    if marks.goals is not None and np.any(marks.goals):
        goals = np.flatnonzero(marks.goals)
        ax.scatter(goals, np.full(goals.size, 1.07), marker="v", s=60, color=GOAL_COLOR, zorder=5)
        handles.append(Line2D([], [], linestyle="none", marker="v", color=GOAL_COLOR, label="goal (terminal)"))
    if marks.starts is not None and marks.starts.size:
        ax.scatter(marks.starts, np.full(marks.starts.size, 1.07), marker="*", s=140, color=START_COLOR,
                   edgecolors="black", zorder=5)  # fmt: skip
        handles.append(_start_handle())
    ax.set_xlim(-0.6, size - 0.4)
    ax.set_ylim(0, 1.14)
    ax.set_xlabel("state")
    ax.set_ylabel("P(constraint | D)")
    if size <= 40:
        ax.set_xticks(states)
    ax.set_title(f"Posterior mean of the constraints ({size} states)")
    set_title(figure, tree, f"Constraint map: {run_label(tree)}")
    figure.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 2), fontsize=9)
    return figure
