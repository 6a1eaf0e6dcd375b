"""ChunkedMCMC: the same Markov chain as numpyro.infer.MCMC, whatever the chunking, resumable."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpyro.infer import MCMC, NUTS, DiscreteHMCGibbs

from bicrl.model import bicrl_model, make_problem, simulate_boltzmann_demonstrations
from bicrl.samplers import GridWalk
from bicrl.samplers.chain_dispatch import StatePacking, aligned_empty
from bicrl.samplers.chunked import ChunkedMCMC
from bicrl.samplers.hooks import RunHooks
from bicrl.samplers.run import run_kernel
from bicrl.samplers.run_settings import make_run_settings

from ..conftest import true_constraint_vector


@pytest.fixture
def problem(small_grid):
    demonstrations = simulate_boltzmann_demonstrations(
        jax.random.key(0),
        small_grid.mdp,
        true_constraint_vector(small_grid),
        small_grid.true_penalty,
        1.0,
        10,
        small_grid.start_states,
    )
    return small_grid.mdp, demonstrations


def _draws(mcmc):
    samples = {name: np.asarray(value) for name, value in mcmc.get_samples(group_by_chain=True).items()}
    samples.update({name: np.asarray(value) for name, value in mcmc.get_extra_fields(group_by_chain=True).items()})
    return samples


def _assert_same(first, second):
    assert first.keys() == second.keys()
    for name in first:
        np.testing.assert_array_equal(first[name], second[name], err_msg=name)


# One chain, and the extreme chunk sizes, in the slow run (CI runs them): three chains take the batched
# path, and a chunk of 6 steps of 47 cuts the run at uneven boundaries. Each chunk size is a program.
@pytest.mark.parametrize(
    ("num_chains", "chunk_sizes"),
    [
        pytest.param(1, (None, 1, 6, 1000), marks=pytest.mark.slow, id="1-chain"),
        pytest.param(3, (None, 6), id="3-chains"),
        pytest.param(3, (1, 1000), marks=pytest.mark.slow, id="3-chains-extreme-chunks"),
    ],
)
def test_same_draws_as_numpyro_mcmc_for_any_chunk_size(problem, num_chains, chunk_sizes):
    reference = MCMC(
        GridWalk(flip_ratio=2.0),
        num_warmup=7,
        num_samples=40,
        num_chains=num_chains,
        chain_method="vectorized",
        progress_bar=False,
    )
    reference.run(jax.random.key(5), *problem, extra_fields=("potential_energy", "accept_prob"))
    expected = _draws(reference)
    assert expected["constraints"].shape == (num_chains, 40, 9)
    for chunk_size in chunk_sizes:
        chunked = ChunkedMCMC(
            GridWalk(flip_ratio=2.0),
            num_warmup=7,
            num_samples=40,
            num_chains=num_chains,
            progress_bar=False,
            chunk_size=chunk_size,
        )
        chunked.run(jax.random.key(5), *problem, extra_fields=("potential_energy", "accept_prob"))
        _assert_same(expected, _draws(chunked))


def test_compiles_once_for_all_chunks_and_continuations(problem):
    mcmc = ChunkedMCMC(GridWalk(), num_warmup=0, num_samples=30, progress_bar=False, chunk_size=4)
    mcmc.run(jax.random.key(0), *problem)
    assert len(mcmc._compiled) == 1
    ((_, _, function),) = mcmc._compiled.values()
    traces_before = function._cache_size()
    mcmc.post_warmup_state = mcmc.last_state
    mcmc.run(mcmc.post_warmup_state.rng_key, *problem)
    assert function._cache_size() == traces_before == 1


def test_continuation_through_post_warmup_state_is_the_long_run(problem):
    long_run = ChunkedMCMC(GridWalk(), num_warmup=0, num_samples=60, progress_bar=False)
    long_run.run(jax.random.key(2), *problem)
    halves = ChunkedMCMC(GridWalk(), num_warmup=0, num_samples=30, progress_bar=False)
    halves.run(jax.random.key(2), *problem)
    first = _draws(halves)
    halves.post_warmup_state = halves.last_state
    halves.run(halves.post_warmup_state.rng_key, *problem)
    second = _draws(halves)
    combined = {name: np.concatenate([first[name], second[name]], axis=1) for name in first}
    _assert_same(_draws(long_run), combined)


def test_resume_from_a_chunk_reproduces_the_uninterrupted_run(problem):
    uninterrupted = ChunkedMCMC(
        GridWalk(), num_warmup=5, num_samples=40, num_chains=2, progress_bar=False, chunk_size=9
    )
    uninterrupted.run(jax.random.key(4), *problem, extra_fields=("potential_energy",))
    progress = []
    first = ChunkedMCMC(GridWalk(), num_warmup=5, num_samples=40, num_chains=2, progress_bar=False, chunk_size=9)
    first.chunk_callback = progress.append
    first.run(jax.random.key(4), *problem, extra_fields=("potential_energy",))
    assert [p.steps_done for p in progress] == [9, 18, 27, 36, 45]
    assert [p.draws["z"]["penalty"].shape[1] for p in progress] == [4, 13, 22, 31, 40]
    middle = progress[2]
    resumed = ChunkedMCMC(GridWalk(), num_warmup=5, num_samples=40, num_chains=2, progress_bar=False, chunk_size=9)
    resumed.resume_from(middle)
    resumed.run(jax.random.key(999), *problem, extra_fields=("potential_energy",))
    _assert_same(_draws(uninterrupted), _draws(resumed))


def test_thinned_run_resumed_from_a_chunk_reproduces_the_uninterrupted_run(problem):
    """Thinning keeps draws by their absolute step: a checkpoint holds the thinned draws so far."""
    settings = dict(num_warmup=4, num_samples=14, thinning=3, progress_bar=False, chunk_size=5)
    uninterrupted = ChunkedMCMC(GridWalk(), **settings)
    uninterrupted.run(jax.random.key(4), *problem)
    progress = []
    first = ChunkedMCMC(GridWalk(), **settings)
    first.chunk_callback = progress.append
    first.run(jax.random.key(4), *problem)
    # 14 // 3 = 4 draws, the last step's among them: steps 8, 11, 14, 17 (of 0..17).
    assert [p.draws["z"]["penalty"].shape[1] for p in progress] == [0, 1, 3, 4]
    resumed = ChunkedMCMC(GridWalk(), **settings)
    resumed.resume_from(progress[1])
    resumed.run(jax.random.key(999), *problem)
    _assert_same(_draws(uninterrupted), _draws(resumed))


def test_ctrl_c_keeps_the_draws_made_so_far(problem):
    mcmc = ChunkedMCMC(GridWalk(), num_warmup=0, num_samples=50, progress_bar=False, chunk_size=10)

    def interrupt(progress):
        if progress.steps_done == 20:
            raise KeyboardInterrupt

    mcmc.chunk_callback = interrupt
    with pytest.raises(KeyboardInterrupt):
        mcmc.run(jax.random.key(1), *problem)
    assert mcmc.interrupted
    assert mcmc.get_samples(group_by_chain=True)["penalty"].shape == (1, 20)
    assert int(mcmc.last_state.i) == 20


def test_run_hooks_passed_to_run_kernel_checkpoint_resume_and_hand_back_the_mcmc(problem):
    bicrl_problem = make_problem(*problem)
    run_settings = make_run_settings(num_samples=40, num_warmup=5, num_chains=2, seed=4)
    arguments = (GridWalk(), bicrl_problem, run_settings)
    fields = ("potential_energy",)
    uninterrupted = run_kernel(*arguments, extra_fields=fields)
    progress = []
    hooks = RunHooks(chunk_size=9, chunk_callback=progress.append, progress_bar=False)
    first = run_kernel(*arguments, extra_fields=fields, hooks=hooks)
    assert hooks.mcmc is first and first.chunk_size == 9
    assert [p.steps_done for p in progress] == [9, 18, 27, 36, 45]
    resume = RunHooks(chunk_size=9, resume=progress[2])
    resumed = run_kernel(GridWalk(), bicrl_problem, run_settings._replace(seed=999), extra_fields=fields, hooks=resume)
    assert resume.resume is None  # taken by the run
    _assert_same(_draws(uninterrupted), _draws(resumed))

    def interrupt(progress):
        if progress.steps_done == 18:
            raise KeyboardInterrupt

    stopped = RunHooks(chunk_size=9, chunk_callback=interrupt)
    with pytest.raises(KeyboardInterrupt):
        run_kernel(*arguments, extra_fields=fields, hooks=stopped)
    assert stopped.mcmc.interrupted and stopped.mcmc.progress().steps_done == 18


@pytest.mark.slow
def test_gibbs_type_kernel_mapped_over_chains_matches_numpyro(problem, float64):
    kernel_settings = {"num_warmup": 20, "num_samples": 15, "num_chains": 2, "chain_method": jax.vmap}
    reference = MCMC(DiscreteHMCGibbs(NUTS(bicrl_model)), progress_bar=False, **kernel_settings)
    reference.run(jax.random.key(3), *problem)
    chunked = ChunkedMCMC(DiscreteHMCGibbs(NUTS(bicrl_model)), progress_bar=False, chunk_size=8, **kernel_settings)
    chunked.run(jax.random.key(3), *problem)
    for name, value in reference.get_samples(group_by_chain=True).items():
        np.testing.assert_allclose(chunked.get_samples(group_by_chain=True)[name], value, rtol=1e-10, err_msg=name)


def test_sequential_and_parallel_chains_match_vectorized_chains(problem):
    runs = {}
    for method in ("vectorized", "sequential", "parallel"):
        mcmc = ChunkedMCMC(GridWalk(), num_warmup=0, num_samples=12, num_chains=2, chain_method=method)
        mcmc.progress_bar = False
        mcmc.run(jax.random.key(8), *problem)
        runs[method] = _draws(mcmc)
    _assert_same(runs["vectorized"], runs["sequential"])
    _assert_same(runs["vectorized"], runs["parallel"])


@pytest.mark.parametrize("method", ["sequential", "parallel"])
def test_draws_without_the_chain_axis_are_the_chains_one_after_another(problem, method):
    mcmc = ChunkedMCMC(GridWalk(), num_warmup=0, num_samples=12, num_chains=3, chain_method=method, chunk_size=5)
    mcmc.progress_bar = False
    mcmc.run(jax.random.key(2), *problem, extra_fields=("accept_prob",))
    grouped = {**mcmc.get_samples(group_by_chain=True), **mcmc.get_extra_fields(group_by_chain=True)}
    flat = {**mcmc.get_samples(), **mcmc.get_extra_fields()}
    assert grouped.keys() == flat.keys()
    for name, value in grouped.items():
        value = np.asarray(value)
        assert value.shape[:2] == (3, 12)
        np.testing.assert_array_equal(flat[name], value.reshape((36,) + value.shape[2:]), err_msg=name)


class _NestedState(NamedTuple):
    counts: jax.Array
    scale: jax.Array
    flags: jax.Array
    extra: dict
    key: jax.Array


def test_state_packing_round_trip_is_exact_for_every_dtype():
    chains = 3
    keys = jax.random.split(jax.random.key(4), chains)
    state = _NestedState(
        counts=jnp.arange(chains * 5, dtype=jnp.int32).reshape(chains, 5) - 7,
        scale=jnp.asarray([0.1, -2.5e-8, 3.0e7], jnp.float32),
        flags=jnp.asarray(np.random.default_rng(0).random((chains, 2, 3)) < 0.5),
        extra={"small": jnp.asarray([1, 200, 255], jnp.uint8), "rate": jnp.full((chains, 0), 1.0, jnp.float32)},
        key=keys,
    )
    packing = StatePacking.of(jax.tree.map(lambda leaf: leaf[0], state), chains)
    parts = packing.pack_chains(state)
    assert len(parts) == chains
    # One buffer per dtype: int32, float32, bool, uint8 and the keys' uint32 data.
    assert all(len(part) == 5 for part in parts)

    def assert_same(first, second):
        first_leaves, first_tree = jax.tree.flatten(first)
        second_leaves, second_tree = jax.tree.flatten(second)
        assert first_tree == second_tree
        for a, b in zip(first_leaves, second_leaves, strict=True):
            if jax.dtypes.issubdtype(a.dtype, jax.dtypes.prng_key):
                a, b = jax.random.key_data(a), jax.random.key_data(b)
            assert a.dtype == b.dtype and a.shape == b.shape
            np.testing.assert_array_equal(a, b)

    assert_same(packing.unpack_chains(parts), state)
    assert_same(jax.jit(packing.unpack)(parts[1]), jax.tree.map(lambda leaf: leaf[1], state))
    assert_same(jax.jit(lambda part: packing.pack(packing.unpack(part)))(parts[2]), parts[2])


@pytest.mark.parametrize("shape", [(3, 4000, 80), (1, 7), (2, 0, 5), (5, 3)])
@pytest.mark.parametrize("dtype", [np.int32, np.float64, np.bool_, np.uint8])
def test_aligned_empty(shape, dtype):
    array = aligned_empty(shape, dtype)
    assert array.shape == shape and array.dtype == dtype
    assert array.size == 0 or array.ctypes.data % 64 == 0
    assert array.flags.c_contiguous and array.flags.writeable


_SPREAD_OVER_DEVICES = """
import jax, numpy as np
from bicrl.model import gridworld, simulate_boltzmann_demonstrations
from bicrl.samplers import GridWalk
from bicrl.samplers.chunked import ChunkedMCMC
assert jax.local_device_count() == 2
environment = gridworld(2, 3, goal=[(0, 0)], start=[(1, 2)], true_constraints=[(1, 1)], true_penalty=-8.0)
demos = simulate_boltzmann_demonstrations(
    jax.random.key(0), environment.mdp, environment.true_constraints.astype(int), -8.0, 1.0, 5, environment.start_states
)

def run(method, chains):
    mcmc = ChunkedMCMC(GridWalk(), num_warmup=0, num_samples=25, num_chains=chains, chain_method=method, chunk_size=10)
    mcmc.progress_bar = False
    mcmc.run(jax.random.key(3), environment.mdp, demos)
    return mcmc.get_samples(group_by_chain=True), mcmc.last_state

for chains in (6, 3):
    expected, expected_state = run("sequential", chains)
    # On CPU each chain is its own call on device chain % 2; the accelerators' layout (the
    # chain axis sharded over the devices, vectorised on each) is forced to test it here too.
    per_chain = run("parallel", chains)
    per_chain_on_cpu = ChunkedMCMC._dispatches_per_chain
    ChunkedMCMC._dispatches_per_chain = lambda self: False
    sharded = run("parallel", chains)
    ChunkedMCMC._dispatches_per_chain = per_chain_on_cpu
    for draws, state in (per_chain, sharded):
        for name in expected:
            np.testing.assert_array_equal(draws[name], expected[name])
        np.testing.assert_array_equal(state.z["penalty"], expected_state.z["penalty"])
        np.testing.assert_array_equal(jax.random.key_data(state.rng_key), jax.random.key_data(expected_state.rng_key))
"""


# A fresh process compiles every chain method's programs cold (about a minute on 2 cores, the
# slowest test of the suite), so it runs with the slow tests in CI; the one-device paths are
# checked here by test_sequential_and_parallel_chains_match_vectorized_chains.
@pytest.mark.slow
def test_parallel_chains_spread_over_two_host_devices():
    import os
    import subprocess
    import sys

    environment = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    result = subprocess.run(
        [sys.executable, "-c", _SPREAD_OVER_DEVICES], env=environment, capture_output=True, text=True, timeout=600
    )
    assert result.returncode == 0, result.stderr[-2000:]


def test_warmup_then_run_and_arviz(problem):
    import arviz as az

    mcmc = ChunkedMCMC(GridWalk(), num_warmup=10, num_samples=20, num_chains=2, progress_bar=False)
    mcmc.warmup(jax.random.key(0), *problem)
    assert int(np.asarray(mcmc.post_warmup_state.i)[0]) == 10
    mcmc.run(jax.random.key(1), *problem, extra_fields=("potential_energy",))
    assert mcmc.get_samples()["penalty"].shape == (40,)
    tree = az.from_numpyro(mcmc)
    assert tree["posterior"]["penalty"].shape == (2, 20)
    assert np.all(np.isfinite(np.asarray(tree["sample_stats"]["lp"])))


def test_progress_bar_runs(problem, capsys):
    mcmc = ChunkedMCMC(GridWalk(), num_warmup=0, num_samples=20, progress_bar=True, chunk_size=5)
    mcmc.progress_bar = True  # MCMC turns it off under CI; the chunked bar is plain tqdm.
    mcmc.run(jax.random.key(0), *problem)
    assert mcmc.get_samples()["penalty"].shape == (20,)


@pytest.mark.parametrize("chunk_size", [0, -3, 2.5, True])
def test_bad_chunk_size(chunk_size):
    with pytest.raises(ValueError, match="chunk_size must be an integer >= 1"):
        ChunkedMCMC(GridWalk(), num_warmup=0, num_samples=5, chunk_size=chunk_size)


def test_restored_state_must_match(problem):
    from bicrl.samplers.chunked import ChunkProgress

    mcmc = ChunkedMCMC(GridWalk(), num_warmup=0, num_samples=10, progress_bar=False)
    mcmc.run(jax.random.key(0), *problem)
    state = mcmc.last_state
    wrong = state._replace(value_function=jnp.zeros(4))
    other = ChunkedMCMC(GridWalk(), num_warmup=0, num_samples=10, progress_bar=False)
    other.resume_from(ChunkProgress(5, 10, 0, wrong, {}))
    with pytest.raises(ValueError, match="checkpoint: state leaf"):
        other.run(jax.random.key(0), *problem)
