"""Checkpoint files: a resumed run is the uninterrupted run, bit for bit; bad files are refused."""

import jax
import numpy as np
import pytest

from bicrl.checkpoint import checkpoint_path, identity_differences, read_checkpoint, write_checkpoint
from bicrl.model import simulate_boltzmann_demonstrations
from bicrl.samplers import GridWalk
from bicrl.samplers.chunked import ChunkedMCMC

from .conftest import true_constraint_vector


@pytest.fixture
def problem(small_grid):
    demonstrations = simulate_boltzmann_demonstrations(
        jax.random.key(1),
        small_grid.mdp,
        true_constraint_vector(small_grid),
        small_grid.true_penalty,
        1.0,
        8,
        small_grid.start_states,
    )
    return small_grid.mdp, demonstrations


def _mcmc(**settings):
    return ChunkedMCMC(GridWalk(flip_ratio=3.0), num_warmup=4, num_samples=30, progress_bar=False, **settings)


# One chain in the slow run (CI runs both): two chains take the batched path.
@pytest.mark.parametrize("num_chains", [pytest.param(1, marks=pytest.mark.slow), 2])
def test_resume_from_file_is_bitwise_the_uninterrupted_run(problem, tmp_path, num_chains):
    uninterrupted = _mcmc(num_chains=num_chains, chunk_size=8)
    uninterrupted.run(jax.random.key(7), *problem, extra_fields=("potential_energy", "accept_prob"))

    path = tmp_path / "posterior.nc.checkpoint.npz"
    written = []

    def checkpoint(progress):
        write_checkpoint(path, progress, {"seed": 7})
        written.append(progress.steps_done)
        if progress.steps_done == 16:
            raise KeyboardInterrupt  # stands for the process being killed after this checkpoint

    interrupted = _mcmc(num_chains=num_chains, chunk_size=8)
    interrupted.chunk_callback = checkpoint
    with pytest.raises(KeyboardInterrupt):
        interrupted.run(jax.random.key(7), *problem, extra_fields=("potential_energy", "accept_prob"))
    assert written == [8, 16]

    identity, progress, _ = read_checkpoint(path)
    assert identity == {"seed": 7}
    assert (progress.steps_done, progress.total_steps, progress.first_kept_step) == (16, 34, 4)
    resumed = _mcmc(num_chains=num_chains, chunk_size=5)  # the draws do not depend on the chunking
    resumed.resume_from(progress)
    resumed.run(jax.random.key(0), *problem, extra_fields=("potential_energy", "accept_prob"))
    for name, value in uninterrupted.get_samples(group_by_chain=True).items():
        np.testing.assert_array_equal(resumed.get_samples(group_by_chain=True)[name], value)
    for name, value in uninterrupted.get_extra_fields(group_by_chain=True).items():
        np.testing.assert_array_equal(resumed.get_extra_fields(group_by_chain=True)[name], value)
    np.testing.assert_array_equal(
        jax.random.key_data(resumed.last_state.rng_key), jax.random.key_data(uninterrupted.last_state.rng_key)
    )


def test_progress_of_a_finished_run_round_trips(problem, tmp_path):
    mcmc = _mcmc()
    mcmc.run(jax.random.key(2), *problem)
    path = write_checkpoint(tmp_path / "c.npz", mcmc.progress(), {"a": [1, 2]})
    identity, progress, _ = read_checkpoint(path)
    assert identity == {"a": [1, 2]}
    np.testing.assert_array_equal(progress.draws["z"]["penalty"], np.asarray(mcmc.get_samples(True)["penalty"]))
    assert len(progress.state) == len(jax.tree.leaves(mcmc.last_state))


def test_checkpoint_path_sits_next_to_the_output(tmp_path):
    assert checkpoint_path(tmp_path / "run" / "posterior.nc") == tmp_path / "run" / "posterior.nc.checkpoint.npz"


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (b"", "not a readable bicrl checkpoint"),
        (b"PK\x03\x04 truncated zip", "not a readable bicrl checkpoint"),
        (b"\xff\xfe not a zip at all", "not a readable bicrl checkpoint"),
    ],
)
def test_damaged_files_are_refused(tmp_path, content, match):
    path = tmp_path / "bad.npz"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=match):
        read_checkpoint(path)


def test_a_foreign_npz_is_refused(tmp_path):
    path = tmp_path / "other.npz"
    np.savez(path, x=np.arange(3))
    with pytest.raises(ValueError, match="not a bicrl checkpoint"):
        read_checkpoint(path)


def test_identity_differences_name_each_setting():
    saved = {"steps": 400, "seed": 1, "sampler": "gridwalk"}
    now = {"steps": 500, "seed": 1, "chains": 2, "sampler": "gridwalk"}
    assert identity_differences(saved, now) == [
        "chains: None in the checkpoint, 2 now",
        "steps: 400 in the checkpoint, 500 now",
    ]
    assert identity_differences(saved, dict(saved)) == []
