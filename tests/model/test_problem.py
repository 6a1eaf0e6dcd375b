"""A Problem is validated once, by make_problem, and trusted by every run that receives it."""

import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest

import bicrl.model.demonstrations as demonstrations_module
from bicrl.model import Demonstrations, Problem, gridworld, make_demonstrations, make_problem, model_keyword_arguments
from bicrl.model.likelihood import pair_counts
from bicrl.samplers import registry
from bicrl.samplers.run_settings import make_run_settings
from tests.hostile_helpers import StubKernel, StubReachedError


@pytest.fixture
def tiny():
    environment = gridworld(2, 2, goal=[(0, 0)], start=[(1, 1)], slip=0.1, gamma=0.9)
    demonstrations = make_demonstrations([3, 2, 3, 1], [0, 0, 2, 0], None, n_states=4, n_actions=4)
    return environment.mdp, demonstrations


def test_make_problem_returns_the_validated_problem(tiny):
    mdp, demonstrations = tiny
    raw = Demonstrations(np.array([3, 2, 3, 1]), np.array([0, 0, 2, 0]), np.zeros(4, np.int64))
    prior = dist.Uniform(-10.0, 0.0)
    problem = make_problem(mdp, raw, beta=2, penalty_prior=prior)
    assert isinstance(problem, Problem) and problem.mdp is mdp
    assert problem.demonstrations.state.dtype == jnp.int32 and problem.demonstrations.n_pairs == 4
    assert problem.beta == 2.0 and isinstance(problem.beta, float)
    assert problem.penalty_prior is prior and problem.constraint_prior is None
    # A prior left None stays out of the model's arguments: the model's own default applies.
    assert problem.model_kwargs() == {"beta": 2.0, "penalty_prior": prior}
    model_mdp, counts = problem.model_args()
    assert model_mdp is mdp
    np.testing.assert_array_equal(counts.counts, pair_counts(demonstrations, 4, 4, mdp.rewards.dtype).counts)
    assert counts.counts.dtype == mdp.rewards.dtype


def test_model_keyword_arguments_are_those_of_a_problem(tiny):
    prior = dist.Beta(1.0, 9.0)
    assert (
        model_keyword_arguments(0.5, None, prior)
        == make_problem(*tiny, beta=0.5, constraint_prior=prior).model_kwargs()
    )
    assert model_keyword_arguments() == {"beta": 1.0}


BAD_PROBLEMS = [
    ({"mdp": "a grid"}, "mdp must be a TabularMDP, got str"),
    ({"demonstrations": ([3], [0])}, "demonstrations must be a Demonstrations tuple, got tuple"),
    ({"demonstrations": Demonstrations(np.array([4]), np.array([0]), np.array([0]))}, r"state id 4 \(pair 0\)"),
    ({"demonstrations": Demonstrations(np.array([1]), np.array([7]), np.array([0]))}, r"action id 7 \(pair 0\)"),
    ({"beta": -1.0}, r"beta must be finite and >= 0"),
    ({"beta": "1"}, "beta must be a number >= 0"),
    ({"beta": 1e39}, "beta must be finite"),
    ({"penalty_prior": dist.Normal(0.0, 1.0)}, "penalty_prior must have support bounded above by 0"),
    ({"penalty_prior": dist.Uniform(-1.0, 2.0)}, "penalty_prior allows a positive penalty"),
    ({"penalty_prior": "Uniform(-30, 0)"}, "penalty_prior must be a numpyro distribution, got str"),
    ({"constraint_prior": dist.Poisson(1.0)}, r"constraint_prior must be Bernoulli\(p\) or Beta\(a, b\)"),
    ({"constraint_prior": dist.Bernoulli(1.5, validate_args=False)}, "Bernoulli probability must lie in"),
]


@pytest.mark.parametrize(("change", "message"), BAD_PROBLEMS)
def test_bad_problems_are_value_errors_naming_the_argument(tiny, change, message, float32):
    mdp, demonstrations = tiny
    arguments = {"mdp": mdp, "demonstrations": demonstrations, **change}
    with pytest.raises(ValueError, match=message):
        make_problem(arguments.pop("mdp"), arguments.pop("demonstrations"), **arguments)


@pytest.fixture
def validations(monkeypatch):
    """Count the validations of demonstrations (every one goes through make_demonstrations)."""
    calls = []
    make = demonstrations_module.make_demonstrations

    def counted(*arguments, **keywords):
        calls.append(1)
        return make(*arguments, **keywords)

    monkeypatch.setattr(demonstrations_module, "make_demonstrations", counted)
    return calls


def test_a_problem_is_validated_once_and_run_sampler_trusts_it(tiny, validations, monkeypatch):
    problem = make_problem(*tiny)
    assert len(validations) == 1
    # The kernel's init stops the run: everything before it ran on the host.
    monkeypatch.setattr(registry, "build_kernel", lambda name, model=None, **settings: StubKernel())
    for chains in (1, 3):
        with pytest.raises(StubReachedError):
            registry.run_sampler("gibbs", problem, make_run_settings(num_samples=5, num_chains=chains))
    assert len(validations) == 1


# A full run of bicrl compare (about 30 s of compilation): in the slow run, which CI runs too; run_sampler's
# own trust is the case above.
@pytest.mark.slow
def test_measure_kernel_trusts_its_problem(tiny, validations):
    """The run and the timed loop of bicrl compare use the problem as it is: no validation per kernel."""
    from bicrl.compare import compare_kernels

    problem = make_problem(*tiny)
    rows = compare_kernels(
        problem, make_run_settings(num_samples=10, num_chains=2, seed=1), samplers=["gridwalk"], timing_iterations=2
    )
    assert [(row.sampler, row.chains, row.draws, row.warmup) for row in rows] == [("gridwalk", 2, 10, 0)]
    assert len(validations) == 1
