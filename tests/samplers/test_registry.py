"""The kernel registry: names, settings validation, chain methods, shared starting points."""

import doctest
import inspect
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from numpyro.infer import DiscreteHMCGibbs, MixedHMC
from numpyro.infer.util import log_density

from bicrl.model import bicrl_model, gridworld, make_demonstrations, make_problem
from bicrl.samplers import GridWalk
from bicrl.samplers.hmc_kernels import HMCAdapter
from bicrl.samplers.informed import InformedFlip
from bicrl.samplers.multiflip import InformedMultiFlip
from bicrl.samplers.registry import (
    KERNEL_NAMES,
    KERNELS,
    build_kernel,
    chain_method,
    extra_fields,
    kernel_settings,
    log_likelihood_evaluations,
    recorded_settings,
    run_sampler,
)
from bicrl.samplers.run_settings import make_run_settings
from bicrl.samplers.source_signatures import keyword_defaults, module_constant
from bicrl.samplers.tempered import ReplicaExchange

# The kernels the README documents, in the order of --sampler's choices. A kernel added later
# comes after them: adding one touches its module and its registry entry, not this test.
DOCUMENTED_KERNELS = ("gibbs", "gridwalk", "dhmcgibbs", "mixedhmc", "informed", "tempered", "multiflip")


def test_the_kernels_are_registered():
    assert KERNEL_NAMES[: len(DOCUMENTED_KERNELS)] == DOCUMENTED_KERNELS
    # gibbs starts overdispersed (prior draws) so that its chains' disagreement can show; the others all off.
    assert {name: KERNELS[name].defaults["init"] for name in DOCUMENTED_KERNELS} == {
        name: "prior" if name == "gibbs" else "all_off" for name in DOCUMENTED_KERNELS
    }


def test_settings_are_the_constructors_keyword_parameters():
    for spec in KERNELS.values():
        parameters = inspect.signature(spec.build).parameters
        assert list(parameters)[0] == "model"
        assert spec.defaults == {key: parameters[key].default for key in spec.defaults}
        assert set(spec.defaults) == set(parameters) - {"model"} and list(spec.defaults)[-1] == "init"


def test_the_settings_read_from_source_are_the_constructors():
    # --help lists kernels and defaults from the source (no JAX); they must be what the kernels get.
    for name, spec in KERNELS.items():
        assert spec.declared_defaults == spec.defaults, name


def test_source_signatures_read_literals_and_module_constants_and_refuse_code(tmp_path, monkeypatch):
    (tmp_path / "toy_kernel_source.py").write_text(
        "LADDER = (1.0, 0.5)\n"
        "class Toy:\n"
        "    def __init__(self, model=object(), ladder=LADDER, step: float = 2.0, *, init: str = 'all_off', k):\n"
        "        pass\n"
        "def build(model=None, n: int | None = None, scale=-1e-3):\n"
        "    pass\n"
        "def computed(model=None, size=len('abc')):\n"
        "    pass\n"
        "class Inherits(Toy):\n"
        "    pass\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    toy = keyword_defaults("toy_kernel_source:Toy", exclude=("model",))
    assert toy == {"ladder": (1.0, 0.5), "step": 2.0, "init": "all_off"}
    assert keyword_defaults("toy_kernel_source:build") == {"model": None, "n": None, "scale": -1e-3}
    assert module_constant("toy_kernel_source", "LADDER") == (1.0, 0.5)
    with pytest.raises(ValueError, match="len\\('abc'\\).* is neither a literal nor a module constant"):
        keyword_defaults("toy_kernel_source:computed", exclude=("model",))
    with pytest.raises(ValueError, match="defines no __init__ of its own"):
        keyword_defaults("toy_kernel_source:Inherits")
    with pytest.raises(ValueError, match="no function or class 'Missing'"):
        keyword_defaults("toy_kernel_source:Missing")


def test_importing_the_registry_imports_no_jax():
    code = "import sys, bicrl.samplers.registry, bicrl.cli; print('jax' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "False"


def test_the_how_to_add_a_kernel_example_runs():
    import bicrl.samplers

    assert doctest.testmod(bicrl.samplers).failed == 0


def test_builders_give_the_right_kernels():
    assert isinstance(build_kernel("gridwalk"), GridWalk)
    assert isinstance(build_kernel("informed", flip_ratio=2.0), InformedFlip)
    multiflip = build_kernel("multiflip", flip_scale=0.25)
    assert isinstance(multiflip, InformedMultiFlip) and multiflip.flip_scale == 0.25
    tempered = build_kernel("tempered", temperatures=(1.0, 0.5, 0.0))
    assert isinstance(tempered, ReplicaExchange) and tempered.temperatures == (1.0, 0.5, 0.0)
    gibbs = build_kernel("dhmcgibbs", modified=True)
    assert isinstance(gibbs, HMCAdapter) and isinstance(gibbs.inner, DiscreteHMCGibbs) and gibbs.inner._modified
    assert isinstance(build_kernel("mixedhmc").inner, MixedHMC)


def test_chain_methods_are_the_fastest_that_work():
    # On CPU (the tests' backend) the self-batching kernels dispatch their chains one by one.
    assert [chain_method(name) for name in ("gibbs", "gridwalk", "informed", "tempered", "multiflip")] == [
        "parallel"
    ] * 5
    assert chain_method("dhmcgibbs") is jax.vmap and chain_method("mixedhmc") is jax.vmap
    assert extra_fields("gridwalk") == ("potential_energy", "accept_prob")
    assert extra_fields("dhmcgibbs") == ("potential_energy", "accept_prob", "num_steps")


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: kernel_settings("nuts"), "sampler must be one of gibbs, gridwalk"),
        (lambda: kernel_settings("gridwalk", modified=True), "gridwalk has no setting 'modified'"),
        (lambda: kernel_settings("dhmcgibbs", temperatures=(1, 0)), "dhmcgibbs has no setting 'temperatures'"),
        (lambda: build_kernel("dhmcgibbs", modified="yes"), "modified must be True or False"),
        (lambda: build_kernel("tempered", temperatures=(1.0, 2.0)), "temperatures"),
        (lambda: build_kernel("informed", step_size=0.0), "step_size"),
        (lambda: build_kernel("mixedhmc", num_discrete_updates=0), "num_discrete_updates"),
        (lambda: build_kernel("gridwalk", init="everything_on"), "init"),
        (lambda: build_kernel("multiflip", flip_scale=1.5), "flip_scale"),
        (lambda: build_kernel("multiflip", flip_scale=0.0), "flip_scale"),
    ],
)
def test_bad_names_and_settings_are_refused(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_recorded_settings_are_netcdf_attributes():
    assert recorded_settings("tempered", {"temperatures": (1.0, 0.25, 0.0)}) == {
        "temperatures": "1,0.25,0",
        "flip_ratio": 20.0,
        "step_size": 1.0,
        "penalty_jump": 0.0,
        "init": "all_off",
    }
    assert recorded_settings("mixedhmc", {}) == {"init": "all_off"}
    assert recorded_settings("dhmcgibbs", {"modified": True, "init": "prior"}) == {"modified": True, "init": "prior"}


def test_log_likelihood_evaluations_per_step():
    assert log_likelihood_evaluations("gridwalk", 80, {}) == 1
    assert log_likelihood_evaluations("gridwalk", 80, {}, beta_prior=True) == 2
    assert log_likelihood_evaluations("informed", 80, {}) == 81
    assert log_likelihood_evaluations("multiflip", 80, {}) == 81
    assert log_likelihood_evaluations("tempered", 80, {"temperatures": (1.0, 0.5, 0.0)}) == 3
    assert log_likelihood_evaluations("dhmcgibbs", 80, {}, mean_num_steps=7.0) == 89
    assert log_likelihood_evaluations("mixedhmc", 80, {}, mean_num_steps=12.0) == 92
    assert log_likelihood_evaluations("mixedhmc", 80, {"num_discrete_updates": 20}, mean_num_steps=12.0) == 32
    # 80 bits, 80 pairs, 16 grid points, 4 penalty draws (joint moves off); 17 solves per joint move; Beta: one more.
    assert log_likelihood_evaluations("gibbs", 80, {}) == 80 + 80 + 16 + 4
    assert log_likelihood_evaluations("gibbs", 80, {"joint_moves": 4}) == 80 + 80 + 16 + 4 + 4 * 17
    assert log_likelihood_evaluations("gibbs", 80, {"pair_moves": 0, "joint_moves": 0}, beta_prior=True) == 101


@pytest.fixture
def tiny_problem():
    environment = gridworld(2, 2, goal=[(0, 0)], start=[(1, 1)], slip=0.1, gamma=0.9)
    demonstrations = make_demonstrations([3, 2, 3, 1], [0, 0, 2, 0], None, n_states=4, n_actions=4)
    return environment.mdp, demonstrations


def _starts(names, args, kwargs, key):
    starts = {}
    for name in names:
        kernel = build_kernel(name, init="prior")
        state = kernel.init(key, 0, None, args, kwargs)
        z = kernel.postprocess_fn(args, kwargs)(state.z)
        starts[name] = {site: np.asarray(value) for site, value in z.items()}
        if name in ("dhmcgibbs", "mixedhmc"):
            # The HMC kernels report the model's log joint at the constrained point.
            log_joint = float(log_density(bicrl_model, args, kwargs, {s: jnp.asarray(v) for s, v in z.items()})[0])
            np.testing.assert_allclose(float(state.potential_energy), -log_joint, rtol=1e-5)
    return starts


@pytest.mark.parametrize(
    "names",
    [
        pytest.param(("gridwalk", "multiflip"), id="self-batched"),
        # Each kernel compiles its own init: the other self-batched kernels in the slow run, which CI runs too.
        pytest.param(("gridwalk", "informed", "tempered"), marks=pytest.mark.slow, id="self-batched-more"),
        pytest.param(("gridwalk", "dhmcgibbs", "mixedhmc"), marks=pytest.mark.slow, id="hmc"),
    ],
)
def test_every_kernel_starts_from_the_same_prior_draws(tiny_problem, names):
    kwargs = {"beta": 1.0, "penalty_prior": dist.Uniform(-10.0, 0.0)}
    starts = _starts(names, tiny_problem, kwargs, jax.random.key(11))
    reference = starts["gridwalk"]
    assert reference["constraints"].any()  # a prior draw, not all off
    for name, start in starts.items():
        np.testing.assert_array_equal(start["constraints"], reference["constraints"], err_msg=name)
        np.testing.assert_allclose(start["penalty"], reference["penalty"], rtol=1e-5, err_msg=name)


@pytest.mark.slow
def test_run_sampler_runs_hmc_kernels_with_several_chains(tiny_problem):
    mdp, demonstrations = tiny_problem
    problem = make_problem(mdp, demonstrations)
    mcmc = run_sampler("mixedhmc", problem, make_run_settings(num_samples=5, num_warmup=5, num_chains=2, seed=3))
    samples = mcmc.get_samples(group_by_chain=True)
    assert samples["constraints"].shape == (2, 5, 4) and samples["penalty"].shape == (2, 5)
    fields = mcmc.get_extra_fields(group_by_chain=True)
    assert set(fields) >= {"potential_energy", "accept_prob", "num_steps"}
    assert np.all(np.isfinite(np.asarray(fields["potential_energy"])))
    assert np.all(np.asarray(samples["penalty"]) <= 0)
    with pytest.raises(ValueError, match="num_samples"):
        run_sampler("informed", problem, make_run_settings(num_samples=0))
