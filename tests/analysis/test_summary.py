"""Per-state summaries are DataArrays with the posterior's state dims, and agree with the flat arrays."""

import numpy as np
import pytest
import xarray as xr

from bicrl.analysis.convert import samples_to_datatree
from bicrl.analysis.summary import (
    classification_metrics,
    map_constraints,
    posterior_mean_constraints,
    state_vector,
    top_m_constraints,
)

# 2 chains x 3 draws of a 2 x 3 grid: the flat bits (state order) that every test reads back.
BITS = np.array(
    [
        [[1, 0, 0, 0, 1, 0], [1, 0, 0, 0, 0, 0], [1, 1, 0, 0, 1, 0]],
        [[1, 0, 0, 0, 1, 1], [0, 0, 0, 0, 1, 0], [1, 0, 0, 0, 1, 0]],
    ],
    dtype=np.int32,
)
PENALTY = -np.arange(1.0, 7.0).reshape(2, 3)
LP = np.array([[-5.0, -4.0, -6.0], [-3.0, -7.0, -8.0]])  # highest at chain 1, draw 0


def _tree(grid_shape, state_coords=None):
    return samples_to_datatree(
        {"constraints": BITS, "penalty": PENALTY},
        sample_stats={"lp": LP},
        grid_shape=grid_shape,
        state_coords=state_coords,
    )


def test_posterior_mean_has_the_grid_dims_and_the_flat_values():
    mean = posterior_mean_constraints(_tree((2, 3)))
    assert isinstance(mean, xr.DataArray) and mean.dims == ("row", "col")
    np.testing.assert_array_equal(mean.coords["row"], [0, 1])
    np.testing.assert_array_equal(mean.sel(row=1, col=1), BITS[..., 4].mean())
    np.testing.assert_array_equal(state_vector(mean), BITS.mean(axis=(0, 1)))


def test_posterior_mean_of_a_flat_layout_keeps_the_state_coordinates():
    x = np.linspace(0.0, 1.0, 6)
    mean = posterior_mean_constraints(_tree(None, {"x": x, "y": 1.0 - x}))
    assert mean.dims == ("state",)
    np.testing.assert_array_equal(mean.coords["x"], x)
    np.testing.assert_array_equal(state_vector(mean), BITS.mean(axis=(0, 1)))


def test_map_constraints_is_the_highest_lp_draw_over_the_state_dims():
    mask, penalty = map_constraints(_tree((2, 3)))
    assert mask.dims == ("row", "col") and mask.dtype == bool
    assert "chain" not in mask.coords and "draw" not in mask.coords
    np.testing.assert_array_equal(state_vector(mask), BITS[1, 0].astype(bool))
    assert penalty == PENALTY[1, 0]


def test_top_m_of_a_dataarray_is_the_top_m_of_its_state_vector():
    mean = posterior_mean_constraints(_tree((2, 3)))
    top = top_m_constraints(mean, 2)
    assert top.dims == ("row", "col")
    # Ties (states 0 and 4 at 5/6) are broken by the lower state id, as for a flat array.
    np.testing.assert_array_equal(state_vector(top), top_m_constraints(state_vector(mean), 2))
    np.testing.assert_array_equal(state_vector(top), [True, False, False, False, True, False])


def test_state_vector_reads_transposed_grids_in_state_order():
    mean = posterior_mean_constraints(_tree((2, 3)))
    np.testing.assert_array_equal(state_vector(mean.transpose("col", "row")), state_vector(mean))


def test_classification_metrics_compares_a_grid_dataarray_with_a_flat_truth():
    mask, _ = map_constraints(_tree((2, 3)))
    truth = np.array([True, False, False, False, False, True])
    assert classification_metrics(mask, truth) == classification_metrics(state_vector(mask), truth)
    # The MAP (states 0, 4, 5) against the truth (0, 5): both found, one of four free states taken.
    assert classification_metrics(mask, truth)["tpr"] == 1.0 and classification_metrics(mask, truth)["fpr"] == 0.25
    with pytest.raises(ValueError, match="shape"):
        classification_metrics(state_vector(mask), truth[:5])
