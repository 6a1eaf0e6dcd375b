"""The Beta prior of the shared constraint probability, as a smaller compiled program.

NumPyro's :meth:`numpyro.distributions.Beta.log_prob` evaluates the density twice: in its
Dirichlet form, and once more at the boundary (``p`` = 0 or 1) with ``betaln``, keeping the
second only there, so that gradients at the boundary stay finite. JAX's ``betaln`` is about
1,450 XLA operations, and every compiled program that evaluates the model's log joint (the
kernels' init, every sweep's proposal, the penalty grid) carries a copy of it. With the
default ``Beta(1, 9)`` it took a third of the compilation of a Gibbs run
(``benchmarks/README.md``, "Compilation of the Beta prior").

:class:`LeanBeta` is the same distribution whose ``log_prob`` is the Dirichlet form alone.
Inside (0, 1) that is the value NumPyro's ``log_prob`` returns (its ``where`` selects it);
at the boundary it is also exact (``xlogy`` gives ``0 log 0 = 0``). Only the gradient at
the boundary itself differs, and no kernel evaluates one there: the HMC kernels move
``constraint_probability`` in the unconstrained (logit) space, whose image is the open
interval. Sampling, the mean, ``cdf`` and ``icdf`` are NumPyro's.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpyro.distributions as dist
from numpyro.distributions.util import validate_sample

__all__ = ["LeanBeta", "lean_beta"]


class LeanBeta(dist.Beta):
    """:class:`numpyro.distributions.Beta` with the Dirichlet-form ``log_prob`` only (module docstring)."""

    @validate_sample
    def log_prob(self, value):
        """Log density at ``value`` in [0, 1], shape ``batch_shape`` broadcast with ``value``'s."""
        return self._dirichlet.log_prob(jnp.stack([value, 1.0 - value], axis=-1))


def lean_beta(prior: dist.Beta) -> LeanBeta:
    """``prior`` as a :class:`LeanBeta` with the same concentrations and ``validate_args``."""
    if isinstance(prior, LeanBeta):
        return prior
    return LeanBeta(prior.concentration1, prior.concentration0, validate_args=prior._validate_args)
