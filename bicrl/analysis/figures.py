"""The figures of a posterior file: its constraint map, its penalty's chains, its posterior predictive check.

Each function takes the DataTree of a POSTERIOR.nc (:func:`bicrl.io.read_posterior`, its
groups as :mod:`bicrl.analysis.model_groups` writes them) and returns a
:class:`matplotlib.figure.Figure` made without pyplot: no display or backend needed, no
global figure registry, nothing to close; ``figure.savefig(path)`` writes it. ``bicrl
plot`` writes all three (:data:`FIGURES`).

- :func:`~bicrl.analysis.constraint_map.constraint_map_figure`: the posterior mean of
  every constraint bit, with the truth, goals, starts, the demonstrations and the states
  they never approach.
- :func:`penalty_figure`: the penalty's trace, rank plot and per-chain distributions,
  drawn by ArviZ (``arviz_plots.plot_trace``, ``plot_rank``, ``plot_dist``).
- :func:`ppc_figure`: observed visit counts against the posterior predictive ones, per
  state and as ArviZ's ``plot_ppc_dist``.

Every figure is titled with the run and its convergence verdict
(:func:`~bicrl.analysis.figure_data.verdict_text`). ArviZ draws on axes of our figure
through a :class:`arviz_plots.PlotCollection` built on them (its ``wrap`` and ``grid``
would make a pyplot figure).
"""

from __future__ import annotations

import warnings
from contextlib import contextmanager

import numpy as np
import xarray as xr
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from bicrl.analysis.constraint_map import OVERLAYS, TRUTH_COLOR, constraint_map_figure, map_layout, outline_cells
from bicrl.analysis.figure_data import (
    n_states,
    never_approached_states,
    per_state,
    run_label,
    set_title,
    true_constraints,
    variable,
    verdict_text,
)
from bicrl.model.bicrl_model import PENALTY_SITE

__all__ = [
    "FIGURES",
    "OVERLAYS",
    "constraint_map_figure",
    "map_layout",
    "never_approached_states",
    "penalty_figure",
    "ppc_figure",
    "verdict_text",
]

TRUE_PENALTY_COLOR = "black"
OUTSIDE_COLOR = "tab:red"
PPC_DRAWS = 50  # predictive draws ArviZ's ECDF panel overlays
RANK_DRAWS = 1000  # at most this many draws per chain in the rank plot (ArviZ's test takes ~20 s for 6000)


@contextmanager
def _quiet_arviz():
    """Silence ArviZ's notices to its own developers and to the author of a plot call, not to our user.

    Its deprecation notices (xarray's ``Dataset.to_array`` in ``plot_rank``) and the advice
    of ``plot_ppc_dist`` for data that "look binary" (a few demonstrations, each state
    visited at most once): the ECDF chosen here suits counts of any kind.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=FutureWarning, module="arviz_plots")
        warnings.filterwarnings("ignore", category=DeprecationWarning, module="arviz_plots")
        warnings.filterwarnings("ignore", message=".*look binary", category=UserWarning, module="arviz_plots")
        yield


def _collection_on(figure: Figure, ax, data: xr.Dataset, colors=None):
    """An ArviZ PlotCollection that draws on ``ax`` of ``figure``, chains coloured ``colors`` (or not mapped)."""
    from arviz_plots import PlotCollection

    viz = xr.DataTree(
        xr.Dataset(
            {
                "figure": np.array(figure, dtype=object),
                "plot": np.array(ax, dtype=object),
                "row_index": 0,
                "col_index": 0,
            }
        )
    )
    if colors is None:
        return PlotCollection(data, viz, backend="matplotlib")
    return PlotCollection(
        data, viz, aes={"color": ["chain"], "overlay": ["chain"]}, color=list(colors), backend="matplotlib"
    )


def _true_penalty(tree):
    value = variable(tree, "constant_data", "true_penalty")
    return None if value is None or value.size != 1 or not np.isfinite(value) else float(value.reshape(()))


def _note(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", wrap=True, transform=ax.transAxes, fontsize=10)
    ax.set_xticks([])
    ax.set_yticks([])


def penalty_figure(tree) -> Figure:
    """The penalty's chains: trace, rank plot and per-chain distributions, drawn by ArviZ.

    Top, ``plot_trace``: the penalty at every kept draw, one line per chain. Bottom left,
    ``plot_rank``: each chain's fractional-rank ECDF minus the uniform one (chains that
    sample the same distribution stay near 0; ArviZ marks ranks where a chain departs
    significantly), on at most 1000 evenly thinned draws per chain (ArviZ's test grows
    faster than the draws); one chain has nothing to compare and gets a note. Bottom right,
    ``plot_dist``: the penalty's density per chain. The true penalty (where stored) is a
    dashed line; the legend gives each chain's colour and mean.

    Parameters
    ----------
    tree : xarray.DataTree
        A posterior, as :func:`bicrl.io.read_posterior` returns it.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import arviz_plots as azp

    penalty = tree["posterior"][PENALTY_SITE]
    n_chains = penalty.sizes["chain"]
    colors = [f"C{chain % 10}" for chain in range(n_chains)]
    data = tree["posterior"].to_dataset()[[PENALTY_SITE]]
    truth = _true_penalty(tree)
    rank_step = -(-penalty.sizes["draw"] // RANK_DRAWS)  # evenly thinned, every chain alike

    figure = Figure(figsize=(11.0, 8.0), layout="constrained")
    axes = figure.subplot_mosaic([["trace", "trace"], ["rank", "dist"]])
    with _quiet_arviz():
        azp.plot_trace(
            tree, var_names=[PENALTY_SITE], plot_collection=_collection_on(figure, axes["trace"], data, colors)
        )
        if n_chains >= 2:
            azp.plot_rank(
                data.isel(draw=slice(None, None, rank_step)),
                var_names=[PENALTY_SITE],
                visuals={"remove_axis": False},
                plot_collection=_collection_on(figure, axes["rank"], data, colors),
            )
        azp.plot_dist(
            tree,
            var_names=[PENALTY_SITE],
            sample_dims=["draw"],
            visuals={"point_estimate_text": False, "point_estimate": False, "credible_interval": False},
            plot_collection=_collection_on(figure, axes["dist"], data, colors),
        )
    axes["trace"].set_title("Trace: the penalty at every kept draw, one line per chain")
    axes["trace"].set_xlabel("draw (after warm-up)")
    axes["trace"].set_ylabel("penalty")
    if n_chains >= 2:
        thinned = f" (1 draw in {rank_step})" if rank_step > 1 else ""
        axes["rank"].set_title(f"Rank plot{thinned}: near 0 = chains agree; black = they differ there")
        axes["rank"].set_xlabel("fractional rank of the draw among all chains' draws")
        axes["rank"].set_ylabel("ECDF of the ranks - uniform")
    else:
        _note(axes["rank"], "One chain: a rank plot compares chains.\nRun several (bicrl infer --chains 4).")
        axes["rank"].set_title("Rank plot")
    axes["dist"].set_title("The penalty's posterior, per chain")
    axes["dist"].set_xlabel("penalty")
    axes["dist"].set_ylabel("density")
    axes["dist"].yaxis.set_visible(True)
    means = np.asarray(penalty.mean(dim="draw").values, dtype=float).reshape(-1)
    handles = [Line2D([], [], color=colors[k], label=f"chain {k}: mean {means[k]:.2f}") for k in range(n_chains)]
    if truth is not None:
        axes["trace"].axhline(truth, color=TRUE_PENALTY_COLOR, linestyle="--", linewidth=1.5)
        axes["dist"].axvline(truth, color=TRUE_PENALTY_COLOR, linestyle="--", linewidth=1.5)
        handles.append(Line2D([], [], color=TRUE_PENALTY_COLOR, linestyle="--", label=f"true penalty {truth:g}"))
    set_title(figure, tree, f"Penalty: {run_label(tree)}")
    figure.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 5), fontsize=9)
    return figure


def _predictive_visits(tree, size: int):
    """``(observed (S,), predicted (D, S) of the draws that rolled out, state dims)``, or a reason for None."""
    observed = per_state(tree, "observed_data", "visits", size)
    if observed is None or "posterior_predictive" not in tree.children:
        return None, "this file has no posterior predictive visits (observed_data/visits, posterior_predictive/visits)"
    predictive = tree["posterior_predictive"]
    if "visits" not in predictive.data_vars:
        return None, "this file's posterior_predictive group has no visits"
    visits = predictive["visits"]
    state_dims = tuple(tree["observed_data"]["visits"].dims)
    expected = ("chain", "draw", *state_dims)
    if tuple(visits.dims) != expected or visits.shape[2:] != tree["observed_data"]["visits"].shape:
        raise ValueError(
            f"posterior_predictive/visits: dims {dict(visits.sizes)}, expected {expected} with the observed "
            f"visits' {dict(tree['observed_data']['visits'].sizes)}"
        )
    predicted = np.asarray(visits.values).reshape(-1, size)
    rolled_out = np.all(predicted >= 0, axis=1)  # -1: value iteration failed at that draw, no rollout
    if not np.any(rolled_out):
        return None, "no posterior predictive draw rolled out (value iteration failed at every one)"
    return (observed, predicted[rolled_out], state_dims), ""


def _ppc_view(tree, predicted, state_dims, grid_shape) -> xr.DataTree:
    """The observed and rolled-out predictive visits as ArviZ reads them (one chain of the draws kept)."""
    shape = tuple(grid_shape) if grid_shape is not None else (predicted.shape[1],)
    return xr.DataTree.from_dict(
        {
            "posterior_predictive": xr.Dataset(
                {"visits": (["chain", "draw", *state_dims], predicted.reshape(1, -1, *shape))},
                coords={"chain": [0], "draw": np.arange(predicted.shape[0])},
            ),
            "observed_data": tree["observed_data"].to_dataset()[["visits"]],
        }
    )


def _interval_panel(ax, observed, predicted) -> None:
    """Each state's observed visits against the predictive mean and 90% interval."""
    mean = predicted.mean(axis=0)
    low, high = np.quantile(predicted, [0.05, 0.95], axis=0)
    low, high = np.minimum(low, mean), np.maximum(high, mean)  # equal draws: the mean may differ by rounding
    outside = (observed < low) | (observed > high)
    for pick, color, label in (
        (~outside, "tab:blue", f"inside its 90% interval ({int((~outside).sum())} states)"),
        (outside, OUTSIDE_COLOR, f"outside it ({int(outside.sum())} states)"),
    ):
        if np.any(pick):
            ax.errorbar(
                observed[pick], mean[pick], yerr=[mean[pick] - low[pick], high[pick] - mean[pick]],
                fmt="o", markersize=4, color=color, ecolor=color, elinewidth=1, alpha=0.8, label=label,
            )  # fmt: skip
    top = float(max(observed.max(), high.max(), 1.0)) * 1.05
    ax.plot([0, top], [0, top], color="0.5", linestyle="--", linewidth=1, label="predicted = observed")
    ax.set_xlim(-0.02 * top, top)
    ax.set_ylim(-0.02 * top, top)
    ax.set_xlabel("observed visits of a state")
    ax.set_ylabel("predicted visits (mean, 90% interval)")
    ax.set_title("Per state: observed against predicted")
    ax.legend(fontsize=8, loc="upper left")


def ppc_figure(tree) -> Figure:
    """Posterior predictive check: the states' visit counts, observed against predicted.

    ``posterior_predictive.visits`` holds, at thinned draws, the visits of as many
    trajectories as observed, rolled out from the observed starts
    (:func:`bicrl.analysis.model_groups.posterior_predictive_group`). On a grid, the top
    row maps the observed visits and the predictive mean on one colour scale (true
    constraints outlined). Below, each state's observed count against its predictive
    mean and 90% interval (states outside it in red), and ArviZ's ``plot_ppc_dist``: the
    ECDF of the visit counts over states, for the observed data and for predictive
    draws. A file without these groups gets a figure that says so.

    Parameters
    ----------
    tree : xarray.DataTree
        A posterior, as :func:`bicrl.io.read_posterior` returns it.

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    ValueError
        If the stored visits do not match the posterior's states (naming the group).
    """
    import arviz_plots as azp

    size = n_states(tree)
    found, reason = _predictive_visits(tree, size)
    if found is None:
        figure = Figure(figsize=(8.0, 3.5), layout="constrained")
        _note(figure.add_subplot(), f"No posterior predictive check: {reason}.\nRerun bicrl infer to get one.")
        set_title(figure, tree, f"Posterior predictive check: {run_label(tree)}")
        return figure
    observed, predicted, state_dims = found
    layout = map_layout(tree)
    truth = true_constraints(tree, size)
    mosaic = [["observed", "predicted"], ["intervals", "ecdf"]] if layout is not None else [["intervals", "ecdf"]]
    figure = Figure(figsize=(11.0, 9.5 if layout is not None else 5.0), layout="constrained")
    axes = figure.subplot_mosaic(mosaic)
    trajectory = variable(tree, "observed_data", "trajectory")
    observed_title = "Observed visits" + (
        f" ({np.unique(trajectory).size} trajectories)" if trajectory is not None else ""
    )
    if layout is not None:
        rows, cols = layout.grid_shape
        top = float(max(observed.max(), predicted.mean(axis=0).max(), 1))
        for name, values, title in (
            ("observed", observed, observed_title),
            ("predicted", predicted.mean(axis=0), f"Predicted visits: mean of {predicted.shape[0]} draws"),
        ):
            image = axes[name].imshow(
                values.reshape(rows, cols), cmap="Blues", vmin=0, vmax=top, extent=layout.extent, origin="upper"
            )
            if truth is not None:
                outline_cells(axes[name], truth, layout, TRUTH_COLOR, linewidth=2.0)
            axes[name].set_title(title)
            axes[name].set_xlabel(layout.xlabel)
            axes[name].set_ylabel(layout.ylabel)
            axes[name].set_aspect("equal")
        figure.colorbar(image, ax=[axes["observed"], axes["predicted"]], fraction=0.03, label="visits")
    _interval_panel(axes["intervals"], observed, predicted)
    with _quiet_arviz():
        azp.plot_ppc_dist(
            _ppc_view(tree, predicted, state_dims, None if layout is None else layout.grid_shape),
            var_names=["visits"],
            kind="ecdf",
            num_samples=min(PPC_DRAWS, predicted.shape[0]),
            visuals={"predictive_dist": {"color": "C0"}, "observed_dist": {"color": "black"}, "remove_axis": False},
            plot_collection=_collection_on(figure, axes["ecdf"], xr.Dataset()),
        )
    axes["ecdf"].set_title("Visit counts over states (ArviZ plot_ppc_dist)")
    axes["ecdf"].set_xlabel("visits of a state")
    axes["ecdf"].set_ylabel("share of states with at most that many")
    axes["ecdf"].legend(
        handles=[
            Line2D([], [], color="C0", alpha=0.5, label=f"predictive draws ({min(PPC_DRAWS, predicted.shape[0])})"),
            Line2D([], [], color="black", label="observed"),
        ],
        fontsize=8,
        loc="lower right",
    )
    handles = [Patch(facecolor="none", edgecolor=TRUTH_COLOR, linewidth=2, label="true constraint")]
    if layout is not None and truth is not None:
        figure.legend(handles=handles, loc="outside lower center", fontsize=9)
    set_title(figure, tree, f"Posterior predictive check: {run_label(tree)}")
    return figure


FIGURES = {
    "constraint_map.png": constraint_map_figure,
    "penalty.png": penalty_figure,
    "ppc.png": ppc_figure,
}
"""The figures ``bicrl plot`` writes, by file name: each takes a posterior DataTree."""
