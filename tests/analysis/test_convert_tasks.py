"""Per-task penalties in the ArviZ conversion: ``penalty`` (chain, draw, task), named by the tasks."""

import numpy as np
import pytest

from bicrl.analysis.convert import samples_to_datatree


def _samples(n_tasks=3):
    rng = np.random.default_rng(0)
    return {
        "constraints": rng.integers(0, 2, (2, 5, 6)).astype(np.int32),
        "penalty": -rng.random((2, 5, n_tasks)),
        "penalty_location": -rng.random((2, 5)),
        "penalty_spread": rng.random((2, 5)) + 0.1,
    }


def test_per_task_penalties_get_a_task_dim_named_by_the_tasks():
    samples = _samples()
    map_estimate = {"lp": np.zeros(2), "constraints": samples["constraints"][:, 0], "penalty": samples["penalty"][:, 0]}
    tree = samples_to_datatree(samples, map_estimate=map_estimate, grid_shape=(2, 3), task_names=["a", "b", "c"])
    penalty = tree["posterior"]["penalty"]
    assert penalty.dims == ("chain", "draw", "task")
    assert penalty.coords["task"].values.tolist() == ["a", "b", "c"]
    assert tree["posterior"]["penalty_location"].dims == ("chain", "draw")
    assert tree["map_estimate"]["penalty"].dims == ("chain", "task")
    np.testing.assert_array_equal(penalty.sel(task="b").values, samples["penalty"][:, :, 1])


def test_per_task_penalties_are_numbered_without_names_and_checked_with_them():
    tree = samples_to_datatree(_samples(2))
    assert tree["posterior"]["penalty"].coords["task"].values.tolist() == [0, 1]
    with pytest.raises(ValueError, match="task_names must name each of penalty's 2 tasks"):
        samples_to_datatree(_samples(2), task_names=["only one"])


def test_a_shared_penalty_keeps_its_dims():
    samples = {**_samples(), "penalty": -np.ones((2, 5))}
    del samples["penalty_location"], samples["penalty_spread"]
    assert samples_to_datatree(samples)["posterior"]["penalty"].dims == ("chain", "draw")
