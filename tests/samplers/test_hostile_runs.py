"""Hostile arguments of a run: validated on the host before anything compiles (a stub kernel stops it).

Like every property of the hostile-input suite (:mod:`tests.hostile_helpers`), each one
feeds a reader or constructor arbitrary and adversarial input and checks that the outcome
is a ``ValueError`` naming the field (the file and key or line, or the argument), or a
valid object; anything else (another exception, a warning, a hang) fails it.
"""

from __future__ import annotations

import numpy as np
import numpyro.distributions as dist
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bicrl.model import make_demonstrations, make_problem
from bicrl.samplers.run import run_kernel
from bicrl.samplers.run_settings import make_run_settings
from tests.hostile_helpers import FAST, StubKernel, StubReachedError, first_word, python_values

# The float32 limits (numbers above 3.4e38, a gamma that rounds to 1) are part of what is tested.
pytestmark = pytest.mark.usefixtures("float32")


@pytest.fixture(scope="module")
def run_data(grid_environment):
    demonstrations = make_demonstrations([8, 5, 4], [0, 0, 2], None, n_states=9, n_actions=4)
    return grid_environment.mdp, demonstrations


# beta is validated by make_problem (validate_beta): see test_run_kernel_validation_gaps.
PROBLEM_ARGUMENTS = ("penalty_prior", "constraint_prior", "beta")
RUN_ARGUMENTS = (
    "seed",
    "num_samples",
    "num_warmup",
    "num_chains",
    "penalty_prior",
    "constraint_prior",
    "demonstrations",
)
run_values = st.one_of(
    python_values,
    st.sampled_from(
        [
            dist.Normal(0.0, 1.0),
            dist.Uniform(-10.0, 5.0),
            dist.Poisson(1.0),
            dist.Bernoulli(1.5, validate_args=False),
            dist.Beta(1.0, 2.0),
            dist.Uniform(-10.0, 0.0),
            "Uniform(-30, 0)",
            1e39,
            2**32,
            -1,
        ]
    ),
)


@FAST
@given(name=st.sampled_from(RUN_ARGUMENTS), value=run_values)
def test_run_validation_comes_before_any_compilation(run_data, name, value):
    mdp, demonstrations = run_data
    arguments = {"demonstrations": demonstrations, "seed": 0, "num_samples": 10}
    arguments[name] = value
    demonstrations = arguments.pop("demonstrations")
    try:
        _run(mdp, demonstrations, arguments)
    except StubReachedError:
        pass  # valid input: the run got as far as the kernel's init
    except ValueError as error:
        message = str(error)
        # "run_settings": num_samples=None, the registry's default, which run_kernel refuses.
        fields = {*RUN_ARGUMENTS, "run_settings", "state", "action", "trajectory"}
        assert first_word(error) in fields, message


@pytest.mark.parametrize(
    ("name", "value"),
    [("beta", b""), ("beta", np.ones(2)), ("beta", 1e39), ("seed", 2**63), ("seed", 10**400)],
    ids=["beta-bytes", "beta-array", "beta-1e39", "seed-2**63", "seed-10**400"],
)
def test_run_kernel_validation_gaps(run_data, name, value):
    mdp, demonstrations = run_data
    with pytest.raises(ValueError, match=f"^{name} must be"):
        _run(mdp, demonstrations, {"seed": 0, "num_samples": 10, name: value})


def _run(mdp, demonstrations, arguments):
    """``run_kernel`` of the stub on the problem and run settings that ``arguments`` make (validated there)."""
    problem_arguments = {key: value for key, value in arguments.items() if key in PROBLEM_ARGUMENTS}
    run_arguments = {key: value for key, value in arguments.items() if key not in PROBLEM_ARGUMENTS}
    problem = make_problem(mdp, demonstrations, **problem_arguments)
    run_kernel(StubKernel(), problem, make_run_settings(**run_arguments))
