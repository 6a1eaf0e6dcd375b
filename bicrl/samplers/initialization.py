"""Starting points shared by every kernel, so that one seed gives one start.

Strategies
----------
``"all_off"`` (default)
    Every constraint bit off, ``penalty`` (and ``constraint_probability``) drawn from
    the prior. The paper's random start traps single-site samplers on a ridge where the
    penalty sits near the nominal reward and dozens of bits are on (a flip then changes
    nothing), and costs accuracy (``benchmarks/README.md``).
``"prior"``
    All latent sites drawn from their priors (the paper's initialisation, up to the prior).
"""

from __future__ import annotations

import jax.numpy as jnp
from numpyro import handlers

from bicrl.model.bicrl_model import CONSTRAINTS_SITE

__all__ = ["INIT_STRATEGIES", "initial_latent_values", "validate_init_strategy"]

INIT_STRATEGIES = ("all_off", "prior")


def initial_latent_values(rng_key, model, model_args, model_kwargs, strategy: str = "all_off") -> dict:
    """Draw one chain's starting values of all latent sites.

    Parameters
    ----------
    rng_key : jax.random key
    model : callable
        The BICRL model (or one with the same sites).
    model_args, model_kwargs
        Its arguments.
    strategy : {"all_off", "prior"}

    Returns
    -------
    dict
        Site name -> value (constrained space; ``constraints`` int32 of shape (S,)).
    """
    validate_init_strategy(strategy)
    trace = handlers.trace(handlers.seed(model, rng_key)).get_trace(*model_args, **model_kwargs)
    values = {
        name: site["value"] for name, site in trace.items() if site["type"] == "sample" and not site["is_observed"]
    }
    values[CONSTRAINTS_SITE] = jnp.asarray(values[CONSTRAINTS_SITE], jnp.int32)
    if strategy == "all_off":
        values[CONSTRAINTS_SITE] = jnp.zeros_like(values[CONSTRAINTS_SITE])
    return values


def validate_init_strategy(init) -> str:
    """Check a kernel's ``init`` setting; return it.

    Raises
    ------
    ValueError
        Unless it is one of :data:`INIT_STRATEGIES`.
    """
    if init not in INIT_STRATEGIES:
        raise ValueError(f"init must be one of {INIT_STRATEGIES}, got {init!r}")
    return init
