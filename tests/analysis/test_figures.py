"""The figures of a posterior DataTree: what each draws, labels and explains, from the groups a file holds.

The trees are built from arrays (no sampling): draws, and the groups of
:mod:`bicrl.analysis.model_groups` from a small environment and hand-written pairs.
"""

import matplotlib
import numpy as np
import pytest
import xarray as xr
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.figure import Figure

from bicrl.analysis.constraint_map import map_layout
from bicrl.analysis.convert import environment_state_coords, samples_to_datatree
from bicrl.analysis.figures import (
    FIGURES,
    constraint_map_figure,
    never_approached_states,
    penalty_figure,
    ppc_figure,
    verdict_text,
)
from bicrl.analysis.model_groups import constant_data_group, observed_data_group
from bicrl.model import gridworld, pointmass
from bicrl.model.demonstrations import Demonstrations
from bicrl.model.environment import Environment

# Row-major states of a 3 x 4 grid: two trajectories, (2,3) -> (1,3) -> (0,3) and (2,3) -> (2,2).
PAIRS = {"state": [11, 7, 3, 11, 10], "action": [0, 0, 2, 2, 2], "trajectory": [0, 0, 0, 1, 1]}


def _environment(truth=True):
    truth_kwargs = {"true_constraints": [(1, 1)], "true_penalty": -8.0} if truth else {}
    return gridworld(3, 4, goal=[(0, 0)], start=[(2, 3)], slip=0.1, **truth_kwargs)


def _demonstrations(pairs=PAIRS):
    return Demonstrations(*(np.asarray(pairs[name], dtype=np.int32) for name in ("state", "action", "trajectory")))


def _tree(environment, demonstrations, n_chains=2, n_draws=60, seed=0, predictive=True, attrs=None):
    """A posterior over ``environment`` with the model's groups (fake predictive visits), as a file holds it."""
    rng = np.random.default_rng(seed)
    n_states = environment.mdp.n_states
    samples = {
        "constraints": (rng.random((n_chains, n_draws, n_states)) < 0.3).astype(np.int32),
        "penalty": rng.uniform(-15.0, -0.5, (n_chains, n_draws)).astype(np.float32),
    }
    tree = samples_to_datatree(
        samples,
        {"lp": rng.normal(size=(n_chains, n_draws))},
        grid_shape=environment.grid_shape,
        attrs={"sampler": "gridwalk", **(attrs or {})},
        state_coords=environment_state_coords(environment),
    )
    tree["observed_data"] = observed_data_group(demonstrations, n_states, environment.grid_shape)
    tree["constant_data"] = constant_data_group(environment)
    if predictive:
        dims = list(tree["observed_data"]["visits"].dims)
        shape = tree["observed_data"]["visits"].shape
        visits = rng.poisson(2.0, (n_chains, 20, *shape))
        visits[0, 3] = -1  # a draw whose value iteration failed: no rollout
        tree["posterior_predictive"] = xr.Dataset(
            {"visits": (["chain", "draw", *dims], visits)}, coords={"chain": np.arange(n_chains), "draw": np.arange(20)}
        )
    return tree


def _legend_texts(figure: Figure) -> list[str]:
    return [text.get_text() for legend in figure.legends for text in legend.get_texts()]


def _axes_by_title(figure: Figure) -> dict:
    return {ax.get_title(): ax for ax in figure.axes if ax.get_title()}


def test_never_approached_states_are_neither_visited_nor_one_step_from_a_visited_state():
    tree = _tree(_environment(), _demonstrations())
    # Visited: (2,3), (1,3), (0,3), (2,2); one step from them (any action, slip included): (1,2), (0,2), (2,1).
    approached = {(2, 3), (1, 3), (0, 3), (2, 2), (1, 2), (0, 2), (2, 1)}
    expected = np.array([(row, col) not in approached for row in range(3) for col in range(4)])
    np.testing.assert_array_equal(never_approached_states(tree), expected)
    assert never_approached_states(tree.drop_nodes("observed_data")) is None


def test_the_constraint_map_of_a_grid_labels_rows_and_columns_and_explains_every_mark():
    tree = _tree(_environment(), _demonstrations())
    figure = constraint_map_figure(tree)
    assert isinstance(figure, Figure)
    ax = _axes_by_title(figure)["Posterior mean of the constraints (3 x 4 grid)"]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("col", "row")
    assert ax.get_ylim() == (2.5, -0.5)  # row 0 on top
    assert [int(tick) for tick in ax.get_xticks()] == [0, 1, 2, 3]
    (image,) = ax.get_images()
    np.testing.assert_allclose(image.get_array(), tree["posterior"]["constraints"].mean(("chain", "draw")).values)
    colorbar = [other for other in figure.axes if other is not ax]
    assert len(colorbar) == 1 and colorbar[0].get_ylabel() == "P(constraint | D), posterior mean"
    texts = _legend_texts(figure)
    assert texts[:3] == ["true constraint", "goal", "start"]
    assert "demonstrated states (4; circle area ~ visits)" in texts  # auto: circles on a grid
    (hatched,) = [text for text in texts if text.startswith("never approached")]
    assert hatched.startswith("never approached (5 states)")
    assert any(isinstance(item, PatchCollection) for item in ax.collections)  # the hatching
    assert "Constraint map: gridwalk, 2 chain(s) x 60 draws" in figure.get_suptitle()
    assert "NOT converged" in figure.get_suptitle() or "Converged" in figure.get_suptitle()


def test_trajectories_are_drawn_one_line_each_and_none_draws_no_demonstrations():
    tree = _tree(_environment(), _demonstrations())
    figure = constraint_map_figure(tree, overlay="trajectories")
    assert "demonstrations (2 trajectories)" in _legend_texts(figure)
    (ax, _) = figure.axes
    lines = [item for item in ax.collections if isinstance(item, LineCollection) and len(item.get_segments()) == 2]
    assert [len(segment) for segment in lines[-1].get_segments()] == [3, 2]
    texts = _legend_texts(constraint_map_figure(tree, overlay="none"))
    assert not any(text.startswith("demonstrat") for text in texts)
    with pytest.raises(ValueError, match="overlay must be one of auto, trajectories, visits, none, got 'lines'"):
        constraint_map_figure(tree, overlay="lines")


def test_a_point_mass_is_drawn_on_x_and_y_with_its_trajectories():
    environment = pointmass(n_grid=6, speeds=(0.2, 0.4), constraint_center=(0.5, 0.5), constraint_radius=0.15)
    # Up the middle column (x = 0.4) from the start (0.4, 0) to the goal.
    pairs = {"state": [32, 26, 20, 14, 8], "action": [4, 4, 4, 4, 4], "trajectory": [0] * 5}
    tree = _tree(environment, _demonstrations(pairs))
    layout = map_layout(tree)
    assert layout.point_mass
    np.testing.assert_allclose(layout.x_edges, np.linspace(-0.1, 1.1, 7))
    np.testing.assert_allclose(layout.centres([0, 35]), [[0.0, 1.0], [1.0, 0.0]])  # state 0 top left
    figure = constraint_map_figure(tree)
    ax = _axes_by_title(figure)["Posterior mean of the constraints (6 x 6 point mass)"]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x", "y")
    np.testing.assert_allclose(ax.get_xlim(), (-0.1, 1.1))
    np.testing.assert_allclose(ax.get_ylim(), (-0.1, 1.1))  # y upwards
    texts = _legend_texts(figure)
    assert "true constraint" in texts and "goal" in texts and "demonstrations (1 trajectories)" in texts
    # Without constant_data, the positions stored as the posterior's coordinates still give x and y.
    assert map_layout(tree.drop_nodes("constant_data")).point_mass


def test_without_a_truth_or_the_model_groups_the_map_leaves_their_marks_out():
    tree = _tree(_environment(truth=False), _demonstrations())
    texts = _legend_texts(constraint_map_figure(tree))
    assert "true constraint" not in texts and "goal" in texts
    bare = tree.drop_nodes(["constant_data", "observed_data", "posterior_predictive"])
    figure = constraint_map_figure(bare)
    assert _legend_texts(figure) == []
    assert figure.axes[0].get_xlabel() == "col"


def test_a_tabular_posterior_gets_one_bar_per_state():
    environment = _environment()
    tabular = Environment(environment.mdp, environment.start_states, None, environment.true_constraints, -8.0)
    figure = constraint_map_figure(_tree(tabular, _demonstrations()))
    ax = _axes_by_title(figure)["Posterior mean of the constraints (12 states)"]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("state", "P(constraint | D)")
    assert len(ax.patches) >= 12
    assert {"true constraint", "start", "goal (terminal)"} <= set(_legend_texts(figure))
    # The pairs' states are a coordinate there (they share the name of the visits' dim): found all the same.
    assert "never approached (5 states): no demonstrated state steps into it, so its value is the prior's" in (
        _legend_texts(figure)
    )


def test_the_penalty_figure_has_arviz_trace_rank_and_per_chain_panels():
    tree = _tree(_environment(), _demonstrations(), n_chains=3)
    figure = penalty_figure(tree)
    titles = _axes_by_title(figure)
    trace = titles["Trace: the penalty at every kept draw, one line per chain"]
    assert (trace.get_xlabel(), trace.get_ylabel()) == ("draw (after warm-up)", "penalty")
    assert len([line for line in trace.get_lines() if len(line.get_xdata()) == 60]) == 3  # one per chain
    (rank,) = [ax for title, ax in titles.items() if title.startswith("Rank plot")]
    assert rank.get_xlabel() == "fractional rank of the draw among all chains' draws"
    dist = titles["The penalty's posterior, per chain"]
    assert (dist.get_xlabel(), dist.get_ylabel()) == ("penalty", "density")
    means = tree["posterior"]["penalty"].mean("draw").values
    texts = _legend_texts(figure)
    assert texts == [*(f"chain {k}: mean {means[k]:.2f}" for k in range(3)), "true penalty -8"]
    assert figure.get_suptitle().startswith("Penalty: gridwalk, 3 chain(s) x 60 draws")


def test_one_chain_gets_a_note_instead_of_a_rank_plot_and_no_truth_no_true_line():
    tree = _tree(_environment(truth=False), _demonstrations(), n_chains=1)
    figure = penalty_figure(tree)
    rank = _axes_by_title(figure)["Rank plot"]
    assert "One chain: a rank plot compares chains." in rank.texts[0].get_text()
    assert _legend_texts(figure) == [f"chain 0: mean {float(tree['posterior']['penalty'].mean()):.2f}"]


def test_the_ppc_figure_compares_observed_and_predicted_visits():
    tree = _tree(_environment(), _demonstrations())
    figure = ppc_figure(tree)
    titles = _axes_by_title(figure)
    assert titles["Observed visits (2 trajectories)"].get_xlabel() == "col"
    # 2 chains x 20 draws, one of which did not roll out.
    predicted = titles["Predicted visits: mean of 39 draws"]
    (image,) = predicted.get_images()
    visits = tree["posterior_predictive"]["visits"].values.reshape(40, -1)
    np.testing.assert_allclose(image.get_array().reshape(-1), visits[visits.min(axis=1) >= 0].mean(axis=0))
    intervals = titles["Per state: observed against predicted"]
    assert intervals.get_xlabel() == "observed visits of a state"
    assert intervals.get_ylabel() == "predicted visits (mean, 90% interval)"
    labels = [text.get_text() for text in intervals.get_legend().get_texts()]
    assert labels[0] == "predicted = observed" and labels[1].startswith("inside its 90% interval")
    ecdf = titles["Visit counts over states (ArviZ plot_ppc_dist)"]
    assert [text.get_text() for text in ecdf.get_legend().get_texts()] == ["predictive draws (39)", "observed"]
    assert len(ecdf.get_lines()) > 39  # ArviZ's predictive ECDFs and the observed one
    assert _legend_texts(figure) == ["true constraint"]


def test_the_ppc_figure_of_a_file_without_predictions_says_so():
    tree = _tree(_environment(), _demonstrations(), predictive=False)
    figure = ppc_figure(tree)
    (ax,) = figure.axes
    assert ax.texts[0].get_text().startswith("No posterior predictive check: this file has no posterior predictive")


def test_the_verdict_is_the_stored_one_or_judged_when_absent():
    stored = {
        "convergence": "converged",
        "convergence_max_rhat": 1.004,
        "convergence_min_ess_bulk": 812.0,
        "convergence_min_ess_tail": 640.4,
        "convergence_cause": "",
        "convergence_remedy": "",
    }
    tree = _tree(_environment(), _demonstrations(), attrs=stored)
    assert (
        verdict_text(tree) == "Converged: worst R-hat 1.004, smallest bulk/tail ESS 812/640 over 2 chain(s) x 60 draws"
    )
    figure = penalty_figure(tree)
    assert figure.get_suptitle().splitlines()[1] == verdict_text(tree)
    judged = _tree(_environment(), _demonstrations(), n_chains=1)
    assert verdict_text(judged) == (
        "NOT converged: one chain cannot show whether chains started apart agree (split R-hat needs several). "
        "Remedy: run 4 chains (--chains 4)"
    )


@pytest.mark.parametrize(
    ("group", "name", "value", "fragment"),
    [
        ("observed_data", "state", 12, "observed_data/state: holds 12, outside the 12 states [0, 12)"),
        ("constant_data", "start_states", -1, "constant_data/start_states: holds -1"),
        ("constant_data", "next_state", 99, "constant_data/next_state: holds 99"),
    ],
)
def test_stored_groups_that_do_not_match_the_states_are_errors_naming_them(group, name, value, fragment):
    tree = _tree(_environment(), _demonstrations())
    dataset = tree[group].to_dataset()
    values = dataset[name].values.copy()
    values.flat[0] = value
    tree[group] = dataset.assign({name: (dataset[name].dims, values)})
    with pytest.raises(ValueError, match=fragment.replace("[", r"\[").replace("(", r"\(").replace(")", r"\)")):
        constraint_map_figure(tree)


def test_the_figures_are_made_without_pyplot():
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    before = plt.get_fignums()
    tree = _tree(_environment(), _demonstrations())
    figures = [draw(tree) for draw in FIGURES.values()]
    assert all(isinstance(figure, Figure) for figure in figures)
    assert plt.get_fignums() == before


def test_predicted_visits_of_another_shape_are_an_error_naming_them():
    tree = _tree(_environment(), _demonstrations())
    visits = tree["posterior_predictive"]["visits"]
    tree["posterior_predictive"] = xr.Dataset({"visits": (visits.dims, visits.values[..., :3])})
    with pytest.raises(ValueError, match="posterior_predictive/visits: dims"):
        ppc_figure(tree)
