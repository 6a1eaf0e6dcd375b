"""The Beta prior of the shared constraint probability, as a smaller compiled program.

NumPyro's :meth:`numpyro.distributions.Beta.log_prob` evaluates the density in its
Dirichlet form, and again with ``betaln`` for the boundary (``p`` = 0 or 1), where it keeps
the second (the first is NaN there), through ``where``s that keep gradients finite. JAX's
``betaln`` is about 1,450 XLA operations, and every compiled program that evaluates the
model's log joint (the kernels' init, every sweep's proposal, the penalty grid) carries a
copy of it (``benchmarks/README.md``, "Compilation of the Beta prior").

:class:`LeanBeta` is the same distribution, and its ``log_prob`` the same computation with
the boundary's normaliser ``log B(a, b)`` taken as ``gammaln(a) + gammaln(b) - gammaln(a +
b)``: about ten operations. Inside (0, 1) the value is NumPyro's, bit for bit (the ``where``
selects the Dirichlet form, which is unchanged); at the boundary it agrees to float
rounding. Sampling, the mean, ``cdf`` and ``icdf`` are NumPyro's.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpyro.distributions as dist
from jax.scipy.special import gammaln, xlogy
from numpyro.distributions.util import validate_sample

__all__ = ["LeanBeta", "lean_beta"]


class LeanBeta(dist.Beta):
    """:class:`numpyro.distributions.Beta` with the Dirichlet-form ``log_prob`` only (module docstring)."""

    @validate_sample
    def log_prob(self, value):
        """Log density at ``value`` in [0, 1], shape ``batch_shape`` broadcast with ``value``'s."""
        a, b = self.concentration1, self.concentration0
        is_boundary = (value == 0.0) | (value == 1.0)
        safe_value = jnp.where(is_boundary, 0.5, value)
        safe_complement = jnp.where(is_boundary, 0.5, 1.0 - value)
        interior = self._dirichlet.log_prob(jnp.stack([safe_value, safe_complement], axis=-1))
        log_beta_function = gammaln(a) + gammaln(b) - gammaln(a + b)
        boundary = xlogy(a - 1.0, value) + xlogy(b - 1.0, 1.0 - value) - log_beta_function
        return jnp.where(is_boundary, jax.lax.stop_gradient(boundary), interior)


def lean_beta(prior: dist.Beta) -> LeanBeta:
    """``prior`` as a :class:`LeanBeta` with the same concentrations and ``validate_args``."""
    if isinstance(prior, LeanBeta):
        return prior
    return LeanBeta(prior.concentration1, prior.concentration0, validate_args=prior._validate_args)
