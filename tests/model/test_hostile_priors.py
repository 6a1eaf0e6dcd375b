"""Hostile prior strings: whatever is typed after --penalty-prior or --constraint-prior.

Like every property of the hostile-input suite (:mod:`tests.hostile_helpers`), each one
feeds a reader or constructor arbitrary and adversarial input and checks that the outcome
is a ``ValueError`` naming the field (the file and key or line, or the argument), or a
valid object; anything else (another exception, a warning, a hang) fails it.
"""

from __future__ import annotations

import jax
import numpy as np
import numpyro.distributions as dist
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bicrl.model.priors import parse_distribution, validate_constraint_prior, validate_penalty_prior
from tests.hostile_helpers import FAST, FEW

# The float32 limits (numbers above 3.4e38, a gamma that rounds to 1) are part of what is tested.
pytestmark = pytest.mark.usefixtures("float32")


DISTRIBUTION_NAMES = [
    "Uniform",
    "TruncatedNormal",
    "Normal",
    "Beta",
    "Bernoulli",
    "Exponential",
    "HalfNormal",
    "Delta",
    "Foo",
    "constraints",
    "__import__",
    "print",
]
prior_arguments = st.one_of(
    st.integers(-40, 5).map(str),
    st.sampled_from(
        [
            "1e39",
            "-1e39",
            "1e-45",
            "-1e308",
            "1e400",
            "nan",
            "0",
            "-0.0",
            "high=0",
            "high=1",
            "low=-5",
            "low=-5",
            "loc=-10",
            "scale=1e-45",
            "probs=0.3",
            "logits=1e39",
            "x",
            "'a'",
            "*[1]",
            "**{}",
            "validate_args=False",
            "(",
            "9" * 5000,
        ]
    ),
)
prior_texts = st.one_of(
    st.builds(
        lambda name, args: f"{name}({', '.join(args)})",
        st.sampled_from(DISTRIBUTION_NAMES),
        st.lists(prior_arguments, max_size=3),
    ),
    st.text(max_size=12),
    st.sampled_from(["(" * 300 + ")" * 300, "Uniform(-30, 0); 1", "Uniform(-30, 0)\x00", "lambda: 0", ""]),
)


@FAST
@given(text=prior_texts)
def test_penalty_prior_strings_end_in_a_named_error_or_a_usable_prior(text):
    try:
        prior = validate_penalty_prior(parse_distribution(text, "--penalty-prior"), "--penalty-prior")
    except ValueError as error:
        assert str(error).startswith("--penalty-prior"), str(error)
    else:
        draws = prior.sample(jax.random.key(1), (64,))
        assert np.all(np.asarray(draws) <= 0)
        assert np.all(np.isfinite(np.asarray(prior.log_prob(draws))))


@FEW
@given(text=prior_texts)
def test_constraint_prior_strings_end_in_a_named_error_or_a_bernoulli_or_beta(text):
    try:
        prior = validate_constraint_prior(parse_distribution(text, "--constraint-prior"), "--constraint-prior")
    except ValueError as error:
        assert str(error).startswith("--constraint-prior"), str(error)
    else:
        assert isinstance(prior, (dist.BernoulliProbs, dist.Beta))
