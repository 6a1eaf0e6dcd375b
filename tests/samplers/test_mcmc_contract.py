"""ChunkedMCMC keeps numpyro.infer.MCMC's contract (issue 21): each behaviour run on both classes.

Every case is parametrised over the stock class and ours, on small models (a two-site
Normal model with NUTS or SA, a 3 x 3 BICRL problem with Grid Walk), so that the module
stays fast. A behaviour ChunkedMCMC does not support yet is marked
``xfail(strict=True)`` for ChunkedMCMC only, naming issue 21: the module passes and shows
what is left; a strict xfail that starts passing fails, so that its mark goes. The stock
class's cases run in the slow run (``-m slow``, which CI runs too).
"""

import contextlib
import pickle

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
import pytest
from numpyro.infer import AIES, MCMC, NUTS, SA, BarkerMH, DiscreteHMCGibbs

from bicrl.model import simulate_boltzmann_demonstrations
from bicrl.samplers import GridWalk
from bicrl.samplers.chunked import ChunkedMCMC

from ..conftest import true_constraint_vector

Y = jnp.array([0.3, -0.5, 1.2, 0.8, 0.1])


def normal_model(y):
    loc = numpyro.sample("loc", dist.Normal(0.0, 1.0))
    scale = numpyro.sample("scale", dist.LogNormal(0.0, 1.0))
    numpyro.sample("obs", dist.Normal(loc, scale), obs=y)


def _todo(reason):
    """ChunkedMCMC only: a known gap of issue 21 (strict, so that a fix removes the mark)."""
    mark = pytest.mark.xfail(strict=True, reason=f"issue 21: {reason}")
    return pytest.param(ChunkedMCMC, id="ChunkedMCMC", marks=mark)


# The stock class's cases show that each expectation is NumPyro's own behaviour; they do not
# change with bicrl's code, so they run in the slow run (CI runs it after the default suite),
# and the default suite checks ChunkedMCMC against the same expectations.
_STOCK = pytest.param(MCMC, id="MCMC", marks=pytest.mark.slow)
BOTH = [_STOCK, pytest.param(ChunkedMCMC, id="ChunkedMCMC")]


def _both_but(reason):
    return [_STOCK, _todo(reason)]


def _mcmc(cls, kernel, **settings):
    settings.setdefault("progress_bar", False)
    # NumPyro's default chain_method is "parallel", ours "vectorized": name it, so that both
    # classes run the same chain method (and, without a device per chain, NumPyro warns).
    if settings.get("num_chains", 1) > 1:
        settings.setdefault("chain_method", "sequential")
    return cls(kernel, **settings)


def _host(tree):
    return jax.tree.map(np.asarray, tree)


def _assert_same(first, second):
    first, second = _host(first), _host(second)
    assert jax.tree.structure(first) == jax.tree.structure(second)
    for a, b in zip(jax.tree.leaves(first), jax.tree.leaves(second), strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.fixture(scope="module")
def grid_problem():
    from bicrl.model import gridworld

    grid = gridworld(
        3, 3, goal=[(0, 0)], start=[(2, 2)], slip=0.1, gamma=0.9, true_constraints=[(1, 1)], true_penalty=-8.0
    )
    demonstrations = simulate_boltzmann_demonstrations(
        jax.random.key(0), grid.mdp, true_constraint_vector(grid), grid.true_penalty, 1.0, 10, grid.start_states
    )
    return grid.mdp, demonstrations


# ---------------------------------------------------------------- same seeds, same draws


# One chain in the slow run (CI runs both): two chains take the batched path, the one users run.
@pytest.mark.parametrize("num_chains", [pytest.param(1, marks=pytest.mark.slow), 2])
def test_same_seed_gives_the_same_grid_walk_draws_as_numpyro(grid_problem, num_chains):
    runs = []
    for cls in (MCMC, ChunkedMCMC):
        mcmc = _mcmc(cls, GridWalk(), num_warmup=5, num_samples=20, num_chains=num_chains, chain_method="vectorized")
        mcmc.run(jax.random.key(3), *grid_problem, extra_fields=("potential_energy",))
        runs.append((mcmc.get_samples(group_by_chain=True), mcmc.get_extra_fields(group_by_chain=True)))
    _assert_same(runs[0], runs[1])


def test_same_seed_gives_the_same_nuts_draws_as_numpyro_with_one_chain():
    runs = []
    for cls in (MCMC, ChunkedMCMC):
        mcmc = _mcmc(cls, NUTS(normal_model), num_warmup=20, num_samples=20)
        mcmc.run(jax.random.key(1), Y)
        runs.append(mcmc.get_samples())
    _assert_same(runs[0], runs[1])


# ---------------------------------------------------------------- constructor arguments


@pytest.mark.parametrize("cls", BOTH)
def test_thinning_keeps_every_kth_draw_aligned_on_the_last(cls):
    full = _mcmc(cls, SA(normal_model), num_warmup=10, num_samples=10)
    full.run(jax.random.key(0), Y)
    thinned = _mcmc(cls, SA(normal_model), num_warmup=10, num_samples=10, thinning=3)
    thinned.run(jax.random.key(0), Y)
    # NumPyro keeps num_samples // thinning draws, the last one always among them.
    _assert_same(thinned.get_samples(), jax.tree.map(lambda x: x[3::3], full.get_samples()))


@pytest.mark.parametrize("cls", BOTH)
def test_bad_thinning_is_a_value_error(cls):
    with pytest.raises(ValueError, match="thinning"):
        _mcmc(cls, SA(normal_model), num_warmup=10, num_samples=10, thinning=0)


@pytest.mark.parametrize("cls", BOTH)
def test_postprocess_fn_replaces_the_kernels(cls):
    plain = _mcmc(cls, SA(normal_model), num_warmup=5, num_samples=6)
    plain.run(jax.random.key(0), Y)
    mcmc = _mcmc(cls, SA(normal_model), num_warmup=5, num_samples=6, postprocess_fn=lambda z: {"twice": 2 * z["loc"]})
    mcmc.run(jax.random.key(0), Y)
    samples = mcmc.get_samples()
    assert set(samples) == {"twice"}
    # The same chain; loc's support is the real line, so its unconstrained value is itself.
    np.testing.assert_allclose(samples["twice"], 2 * plain.get_samples()["loc"], rtol=1e-6)


@pytest.mark.parametrize("cls", BOTH)
def test_progress_bar_and_progress_rate_are_accepted(cls):
    mcmc = _mcmc(cls, SA(normal_model), num_warmup=5, num_samples=8, progress_bar=True, progress_rate=2)
    mcmc.run(jax.random.key(0), Y)
    assert mcmc.get_samples()["loc"].shape == (8,)


@pytest.mark.parametrize("cls", BOTH)
def test_jit_model_args_with_changing_arguments(cls):
    mcmc = _mcmc(cls, SA(normal_model), num_warmup=5, num_samples=8, jit_model_args=True)
    means = []
    for shift in (0.0, 10.0):
        mcmc.run(jax.random.key(0), Y + shift)
        assert mcmc.get_samples()["loc"].shape == (8,)
        means.append(float(mcmc.get_samples()["loc"].mean()))
    assert means[0] != means[1]


# ---------------------------------------------------------------- run / warmup sequences


@pytest.mark.parametrize("cls", BOTH)
def test_run_twice_with_a_different_num_samples(cls):
    mcmc = _mcmc(cls, SA(normal_model), num_warmup=5, num_samples=8)
    mcmc.run(jax.random.key(0), Y)
    assert mcmc.get_samples()["loc"].shape == (8,)
    # From a post-warm-up state, run() collects the num_samples set now. (Without one, NumPyro
    # keeps the range its previous run computed: a quirk not pinned here.)
    mcmc.post_warmup_state = mcmc.last_state
    mcmc.num_samples = 12
    mcmc.run(mcmc.post_warmup_state.rng_key, Y)
    assert mcmc.get_samples()["loc"].shape == (12,)


@pytest.mark.parametrize("cls", BOTH)
def test_warmup_then_run_then_run_again(cls):
    mcmc = _mcmc(cls, SA(normal_model), num_warmup=5, num_samples=8)
    mcmc.warmup(jax.random.key(0), Y, collect_warmup=True)
    assert mcmc.get_samples()["loc"].shape == (5,)
    assert mcmc.post_warmup_state is not None
    mcmc.run(jax.random.key(1), Y)
    assert mcmc.get_samples()["loc"].shape == (8,)
    mcmc.num_samples = 4
    mcmc.run(jax.random.key(2), Y)
    assert mcmc.get_samples()["loc"].shape == (4,)


@pytest.mark.parametrize("cls", BOTH)
def test_last_state_continuation_is_the_long_run(cls):
    long = _mcmc(cls, SA(normal_model), num_warmup=5, num_samples=12)
    long.run(jax.random.key(0), Y)
    short = _mcmc(cls, SA(normal_model), num_warmup=5, num_samples=6)
    short.run(jax.random.key(0), Y)
    first = short.get_samples()
    short.post_warmup_state = short.last_state
    short.run(short.post_warmup_state.rng_key, Y)
    second = short.get_samples()
    joined = jax.tree.map(lambda a, b: np.concatenate([a, b]), _host(first), _host(second))
    # Continuing from the last state with its own key is the same chain as one long run.
    _assert_same(joined, long.get_samples())


# ---------------------------------------------------------------- getters and summary


@pytest.mark.parametrize("cls", BOTH)
@pytest.mark.parametrize("chain_method", ["vectorized", "sequential"])
def test_get_samples_and_extra_fields_grouped_by_chain(cls, grid_problem, chain_method):
    mcmc = _mcmc(cls, GridWalk(), num_warmup=3, num_samples=6, num_chains=2, chain_method=chain_method)
    mcmc.run(jax.random.key(0), *grid_problem, extra_fields=("potential_energy", "accept_prob"))
    grouped = mcmc.get_samples(group_by_chain=True)
    flat = mcmc.get_samples()
    assert grouped["penalty"].shape == (2, 6) and flat["penalty"].shape == (12,)
    np.testing.assert_array_equal(np.reshape(grouped["penalty"], -1), flat["penalty"])
    extra = mcmc.get_extra_fields(group_by_chain=True)
    assert set(extra) == {"potential_energy", "accept_prob"}
    assert all(np.shape(value) == (2, 6) for value in extra.values())
    assert mcmc.get_extra_fields()["potential_energy"].shape == (12,)


@pytest.mark.parametrize("cls", BOTH)
def test_nested_and_unconstrained_extra_fields(cls):
    mcmc = _mcmc(cls, NUTS(normal_model), num_warmup=5, num_samples=6)
    mcmc.run(jax.random.key(0), Y, extra_fields=("adapt_state.step_size", "z.scale"))
    extra = mcmc.get_extra_fields()
    assert set(extra) == {"diverging", "adapt_state.step_size", "z.scale"}
    # z.scale is the unconstrained (log) value of the site.
    np.testing.assert_allclose(np.exp(extra["z.scale"]), mcmc.get_samples()["scale"], rtol=1e-5)


@pytest.mark.parametrize("cls", BOTH)
def test_excluded_sites_are_not_collected(cls):
    mcmc = _mcmc(cls, SA(normal_model), num_warmup=5, num_samples=6)
    mcmc.run(jax.random.key(0), Y, extra_fields=("~z.scale",))
    assert set(mcmc.get_samples()) == {"loc"}


@pytest.mark.parametrize("cls", BOTH)
def test_print_summary(cls, capsys):
    mcmc = _mcmc(cls, SA(normal_model), num_warmup=10, num_samples=10)
    mcmc.run(jax.random.key(0), Y)
    mcmc.print_summary()
    out = capsys.readouterr().out
    assert "loc" in out and "scale" in out and "r_hat" in out


# ---------------------------------------------------------------- pickling


@pytest.mark.parametrize("cls", BOTH)
def test_pickle_after_a_run_keeps_the_draws_and_runs_again(cls):
    mcmc = _mcmc(cls, SA(normal_model), num_warmup=5, num_samples=6)
    mcmc.run(jax.random.key(0), Y)
    restored = pickle.loads(pickle.dumps(mcmc))
    _assert_same(restored.get_samples(), mcmc.get_samples())
    restored.run(jax.random.key(0), Y)
    _assert_same(restored.get_samples(), mcmc.get_samples())


@pytest.mark.parametrize("cls", BOTH)
def test_an_unpickled_nuts_run_continues_from_its_last_state(cls):
    # NUTS drops its compiled step when pickled: the continuation must set the kernel up again.
    mcmc = _mcmc(cls, NUTS(normal_model), num_warmup=5, num_samples=4)
    mcmc.run(jax.random.key(0), Y)
    restored = pickle.loads(pickle.dumps(mcmc))
    for continued in (mcmc, restored):
        continued.post_warmup_state = continued.last_state
        continued.run(jax.random.key(1), Y)
    _assert_same(restored.get_samples(), mcmc.get_samples())


# ---------------------------------------------------------------- documented differences


def test_default_chain_method_differs():
    """A documented difference: NumPyro's default chain_method is "parallel", ours "vectorized"..."""
    kernel = NUTS(normal_model)
    assert ChunkedMCMC(kernel, num_warmup=1, num_samples=1, progress_bar=False).chain_method == "vectorized"
    # ... or "sequential" for a kernel whose init does not take a batch of keys.
    assert ChunkedMCMC(SA(normal_model), num_warmup=1, num_samples=1, progress_bar=False).chain_method == "sequential"


def _default_chain_method(cls, kernel, **settings):
    """``cls`` with its own default chain_method (MCMC's "parallel" falls back, warning, on one device)."""
    with pytest.warns(UserWarning, match="not enough devices") if cls is MCMC else contextlib.nullcontext():
        return cls(kernel, progress_bar=False, **settings)


@pytest.mark.parametrize("cls", BOTH)
def test_sa_with_several_chains_by_default(cls):
    mcmc = _default_chain_method(cls, SA(normal_model), num_warmup=5, num_samples=6, num_chains=2)
    mcmc.run(jax.random.key(0), Y)
    assert mcmc.get_samples(group_by_chain=True)["loc"].shape == (2, 6)


@pytest.mark.parametrize("cls", BOTH)
def test_sa_with_several_sequential_chains(cls):
    # (SA's init does not vectorise: "vectorized" fails in both classes.)
    mcmc = _mcmc(cls, SA(normal_model), num_warmup=5, num_samples=6, num_chains=2)
    mcmc.run(jax.random.key(0), Y)
    assert mcmc.get_samples(group_by_chain=True)["loc"].shape == (2, 6)


@pytest.mark.parametrize("cls", BOTH)
@pytest.mark.parametrize("num_chains", [1, 2])
def test_a_run_inside_a_users_jit_is_the_eager_run(cls, num_chains):
    settings = dict(num_warmup=5, num_samples=6, num_chains=num_chains)

    @jax.jit
    def draws(rng_key, y):
        mcmc = _mcmc(cls, SA(normal_model), **settings)
        mcmc.run(rng_key, y)
        return mcmc.get_samples(group_by_chain=True)

    eager = _mcmc(MCMC, SA(normal_model), **settings)
    eager.run(jax.random.key(0), Y)
    # The same chain: compiled as one program, the arithmetic may round differently.
    jax.tree.map(
        lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5),
        _host(draws(jax.random.key(0), Y)),
        _host(eager.get_samples(group_by_chain=True)),
    )


# ---------------------------------------------------------------- known gaps (issue 21)


def _same_draws_for_both(kernel_of, seed=1, **settings):
    runs = []
    for cls in (MCMC, ChunkedMCMC):
        mcmc = _mcmc(cls, kernel_of(), **settings)
        mcmc.run(jax.random.key(seed), Y)
        runs.append(mcmc.get_samples(group_by_chain=True))
    _assert_same(runs[0], runs[1])


def test_same_seed_gives_the_same_barker_draws_as_numpyro():
    _same_draws_for_both(lambda: BarkerMH(normal_model), num_warmup=10, num_samples=10)


def test_same_seed_gives_the_same_sequential_nuts_chains_as_numpyro():
    _same_draws_for_both(lambda: NUTS(normal_model), num_warmup=10, num_samples=10, num_chains=2)


@pytest.mark.parametrize("cls", BOTH)
def test_warmup_then_run_with_vectorized_chains(cls, grid_problem):
    mcmc = _mcmc(cls, GridWalk(), num_warmup=3, num_samples=5, num_chains=2, chain_method="vectorized")
    mcmc.warmup(jax.random.key(0), *grid_problem)
    mcmc.run(jax.random.key(1), *grid_problem)
    assert mcmc.get_samples(group_by_chain=True)["penalty"].shape == (2, 5)


@pytest.mark.parametrize("cls", BOTH)
def test_vectorized_nuts_warmup_after_a_run_is_a_fresh_warmup(cls):
    # NUTS's init wraps its step in one more vmap at every batched init: a second init must still work.
    settings = dict(num_warmup=4, num_samples=3, num_chains=2, chain_method="vectorized")
    reused = _mcmc(cls, NUTS(normal_model), **settings)
    reused.run(jax.random.key(0), Y)
    fresh = _mcmc(cls, NUTS(normal_model), **settings)
    for mcmc in (reused, fresh):
        mcmc.warmup(jax.random.key(1), Y)
        mcmc.run(jax.random.key(2), Y)
    _assert_same(reused.get_samples(group_by_chain=True), fresh.get_samples(group_by_chain=True))


@pytest.mark.parametrize("cls", BOTH)
def test_ensemble_kernel_warmup_then_run(cls):
    mcmc = _mcmc(cls, AIES(normal_model), num_warmup=5, num_samples=4, num_chains=4, chain_method="vectorized")
    mcmc.warmup(jax.random.key(0), Y)
    mcmc.run(jax.random.key(1), Y)
    assert mcmc.get_samples(group_by_chain=True)["loc"].shape == (4, 4)


def _two_path_model(y, use_scale):
    loc = numpyro.sample("loc", dist.Normal(0.0, 1.0))
    scale = numpyro.sample("scale", dist.LogNormal(0.0, 1.0)) if use_scale else 1.0
    numpyro.sample("obs", dist.Normal(loc, scale), obs=y)


@pytest.mark.parametrize("cls", BOTH)
def test_model_with_several_execution_paths(cls):
    mcmc = _mcmc(cls, SA(_two_path_model), num_warmup=5, num_samples=4)
    for use_scale, sites in ((True, {"loc", "scale"}), (False, {"loc"})):
        mcmc.run(jax.random.key(0), Y, use_scale)
        assert set(mcmc.get_samples()) == sites


def _coin_model(y):
    heads = numpyro.sample("heads", dist.Bernoulli(0.5))
    numpyro.sample("obs", dist.Normal(heads, 1.0), obs=y)


@pytest.mark.parametrize("cls", BOTH)
def test_discrete_hmc_gibbs_with_several_chains_by_default(cls):
    mcmc = _default_chain_method(cls, DiscreteHMCGibbs(NUTS(_coin_model)), num_warmup=2, num_samples=3, num_chains=2)
    mcmc.run(jax.random.key(0), Y)
    assert mcmc.get_samples(group_by_chain=True)["heads"].shape == (2, 3)


# A chunk of one step in the slow run (CI runs both): 4 steps a chunk with thinning 3 already cuts
# the kept draws across chunk boundaries.
@pytest.mark.parametrize("chunk_size", [pytest.param(1, marks=pytest.mark.slow), 4])
def test_thinned_draws_are_numpyros_for_any_chunk_size(grid_problem, chunk_size):
    settings = dict(num_warmup=3, num_samples=11, num_chains=2, chain_method="vectorized", thinning=3)
    runs = []
    for mcmc in (
        _mcmc(MCMC, GridWalk(), **settings),
        _mcmc(ChunkedMCMC, GridWalk(), chunk_size=chunk_size, **settings),
    ):
        mcmc.run(jax.random.key(2), *grid_problem, extra_fields=("potential_energy",))
        runs.append((mcmc.get_samples(group_by_chain=True), mcmc.get_extra_fields(group_by_chain=True)))
    assert runs[0][0]["penalty"].shape == (2, 3)
    _assert_same(runs[0], runs[1])


@pytest.mark.parametrize("cls", BOTH)
# (A callable chain_method: NumPyro's own run warns of unusable donated buffers, an error here.)
# Sequential chains in the slow run (CI runs both): a program per chain, the longest case.
@pytest.mark.parametrize("chain_method", ["vectorized", pytest.param("sequential", marks=pytest.mark.slow)])
def test_jit_model_args_with_every_chain_method(cls, grid_problem, chain_method):
    mdp, demonstrations = grid_problem
    mcmc = _mcmc(
        cls, GridWalk(), num_warmup=2, num_samples=3, num_chains=2, chain_method=chain_method, jit_model_args=True
    )
    for beta in (1.0, 2.0):
        mcmc.run(jax.random.key(0), mdp, demonstrations, beta=jnp.asarray(beta))
        assert mcmc.get_samples(group_by_chain=True)["penalty"].shape == (2, 3)


def _with_an_empty_site(y):
    numpyro.sample("nothing", dist.Normal(0.0, 1.0).expand([0]).to_event(1))
    loc = numpyro.sample("loc", dist.Normal(0.0, 1.0))
    numpyro.sample("obs", dist.Normal(loc, 1.0), obs=y)


def _without_latent_sites(y):
    numpyro.sample("obs", dist.Normal(0.0, 1.0), obs=y)


@pytest.mark.parametrize("cls", BOTH)
@pytest.mark.parametrize("model", [_with_an_empty_site, _without_latent_sites], ids=["empty-site", "no-latent"])
def test_vectorized_chains_of_a_model_with_nothing_to_sample(cls, model):
    mcmc = _mcmc(cls, NUTS(model), num_warmup=2, num_samples=3, num_chains=2, chain_method="vectorized")
    mcmc.run(jax.random.key(0), Y)
    samples = mcmc.get_samples(group_by_chain=True)
    assert all(np.shape(value)[:2] == (2, 3) for value in samples.values())
