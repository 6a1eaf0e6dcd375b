import numpyro.distributions as dist
import pytest

from bicrl.model import parse_distribution, validate_constraint_prior, validate_penalty_prior


@pytest.mark.parametrize(
    ("text", "kind"),
    [
        ("Uniform(-20, 0)", dist.Uniform),
        ("TruncatedNormal(-10, 5, high=0)", dist.Distribution),
        ("Bernoulli(0.2)", dist.BernoulliProbs),
        ("Beta(1, 9)", dist.Beta),
        ("  Uniform(low=-3.5, high=-1e-3) ", dist.Uniform),
    ],
)
def test_parse_valid_priors(text, kind):
    assert isinstance(parse_distribution(text), kind)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("Uniform(-20, 0", "cannot parse"),
        ("__import__('os')", "expected 'Name\\(arguments\\)'|is not a numpyro distribution"),
        ("Foo(1)", "'Foo' is not a numpyro distribution"),
        ("Uniform(a, 0)", "must be numbers"),
        ("Uniform(-1e999, 0)", "finite"),
        ("Beta(-1, 2)", "invalid arguments"),
        ("constraints(1)", "is not a numpyro distribution"),
        ("", "expected a string"),
    ],
)
def test_parse_rejects_bad_strings(text, match):
    with pytest.raises(ValueError, match=match):
        parse_distribution(text, "--penalty-prior")


@pytest.mark.parametrize(
    ("prior", "match"),
    [
        (dist.Uniform(-10.0, 1.0), "allows a positive penalty"),
        (dist.Normal(-10.0, 1.0), "bounded above by 0"),
        (dist.HalfNormal(1.0), "bounded above by 0"),
        (dist.Poisson(1.0), "continuous"),
        (dist.Uniform(-10.0 * dist.Uniform(0, 1).sample(__import__("jax").random.key(0), (2,)), 0.0), "scalar"),
        ("Uniform(-1, 0)", "numpyro distribution"),
        (dist.Uniform(0.0, -20.0), "empty support"),
    ],
)
def test_penalty_prior_support_must_be_non_positive(prior, match):
    with pytest.raises(ValueError, match=match):
        validate_penalty_prior(prior)


def test_constraint_prior_kinds():
    validate_constraint_prior(dist.Bernoulli(0.3))
    validate_constraint_prior(dist.Beta(1.0, 4.0))
    with pytest.raises(ValueError, match="Bernoulli\\(p\\) or Beta\\(a, b\\)"):
        validate_constraint_prior(dist.Normal(0.0, 1.0))


def test_the_python_default_priors_are_the_command_lines():
    """One source of truth: a model built without priors is the one ``bicrl infer`` samples by default."""
    import subprocess
    import sys

    import jax
    from numpyro import handlers

    from bicrl.model import (
        CONSTRAINT_PROBABILITY_SITE,
        DEFAULT_CONSTRAINT_PRIOR,
        DEFAULT_PENALTY_PRIOR,
        bicrl_prior,
        paper_constraint_prior,
        paper_gridworld,
    )

    # The command line's defaults, read (without importing JAX) from the same strings.
    code = (
        "import sys; from bicrl.cli.options import DEFAULT_CONSTRAINT_PRIOR as c, DEFAULT_PENALTY_PRIOR as p; "
        "print(c); print(p); print('jax' in sys.modules)"
    )
    lines = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split("\n")
    assert lines[:3] == [DEFAULT_CONSTRAINT_PRIOR, DEFAULT_PENALTY_PRIOR, "False"]
    # The model without priors: Beta(1, 9) on the shared probability, Uniform(-30, 0) on the penalty.
    with handlers.trace() as trace, handlers.seed(rng_seed=0):
        bicrl_prior(paper_gridworld().mdp)
    probability = trace[CONSTRAINT_PROBABILITY_SITE]["fn"]
    assert isinstance(probability, dist.Beta)
    assert (float(probability.concentration1), float(probability.concentration0)) == (1.0, 9.0)
    penalty = trace["penalty"]["fn"]
    assert isinstance(penalty, dist.Uniform) and (float(penalty.low), float(penalty.high)) == (-30.0, 0.0)
    assert parse_distribution(DEFAULT_CONSTRAINT_PRIOR).concentration0 == probability.concentration0
    paper = paper_constraint_prior()
    assert isinstance(paper, dist.BernoulliProbs) and float(jax.numpy.asarray(paper.probs)) == 0.5
