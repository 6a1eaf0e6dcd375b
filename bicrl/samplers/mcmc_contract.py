"""How :class:`~bicrl.samplers.chunked.ChunkedMCMC` keeps :class:`numpyro.infer.MCMC`'s contract.

- :func:`default_chain_method`: ``"vectorized"`` unless the kernel cannot vectorise;
- :func:`check_settings`: the constructor arguments ChunkedMCMC adds, checked on the host;
- :func:`thinned_steps`: which steps of a chunk a ``thinning`` keeps, as NumPyro does;
- :func:`same_leaves`: whether a ``run``'s model arguments are the cached compilation's;
- :func:`collected_fields`: the state fields a run collects (``extra_fields``);
- :func:`vmap_over_chains`: a per-chain postprocessing over vectorised chains;
- :func:`is_traced`: whether a ``run`` is inside a user's ``jax.jit`` (NumPyro's loop runs it then).

What ChunkedMCMC does not support, and the behaviours checked against the stock class,
are in ``tests/samplers/test_mcmc_contract.py`` (issue 21).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from bicrl.samplers.restore import is_key

__all__ = [
    "CHAIN_METHODS",
    "check_settings",
    "collected_fields",
    "default_chain_method",
    "is_traced",
    "same_leaves",
    "thinned_steps",
    "vmap_over_chains",
]

CHAIN_METHODS = ("vectorized", "sequential", "parallel")


def default_chain_method(sampler) -> str:
    """``"vectorized"``, or ``"sequential"`` for the NumPyro kernels that refuse a batch of keys.

    NumPyro's Gibbs-type kernels (``Gibbs`` and its subclasses ``HMCGibbs`` and
    ``DiscreteHMCGibbs``, and ``MixedHMC``) raise on ``"vectorized"``, and ``SA``'s ``init``
    does not vectorise; NumPyro's own default, ``"parallel"``, runs them sequentially on one
    device.
    """
    from numpyro.infer import SA, MixedHMC
    from numpyro.infer.gibbs import Gibbs

    return "sequential" if isinstance(sampler, (Gibbs, MixedHMC, SA)) else "vectorized"


def check_settings(chunk_size, progress_rate, chain_method) -> None:
    """Validate ``chunk_size``, ``progress_rate`` and ``chain_method`` before NumPyro's constructor sees them.

    Raises
    ------
    ValueError
        ``chunk_size`` or ``progress_rate`` not None nor an integer >= 1, or ``chain_method``
        neither one of :data:`CHAIN_METHODS` nor a callable.
    """
    for name, value in (("chunk_size", chunk_size), ("progress_rate", progress_rate)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1):
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    if not callable(chain_method) and chain_method not in CHAIN_METHODS:
        raise ValueError(
            f"chain_method must be 'vectorized', 'sequential', 'parallel' or a callable, got {chain_method!r}"
        )


def thinned_steps(first: int, stop: int, lower: int, upper: int, thinning: int) -> np.ndarray:
    """Offsets in a chunk of steps ``[first, stop)`` of the draws that ``thinning`` keeps.

    NumPyro's ``fori_collect`` keeps ``(upper - lower) // thinning`` draws of the steps
    ``[lower, upper)``, the last one always among them: step ``i`` is kept when
    ``i >= lower + (upper - lower) % thinning`` and ``(upper - 1 - i) % thinning == 0``.
    Deciding by the absolute step makes the choice independent of the chunking (and of a
    resumption).

    Returns
    -------
    numpy.ndarray of int, shape (kept,)
        Offsets from ``first``.
    """
    start = max(first, lower + (upper - lower) % thinning)
    steps = np.arange(start, stop)
    return steps[(upper - 1 - steps) % thinning == 0] - first


def is_traced(*arguments) -> bool:
    """Whether a ``run`` is under a JAX transformation (a user's ``jax.jit``, ``vmap``, ``grad``): a tracer argument.

    ChunkedMCMC fetches each chunk's draws to the host between chunks, which a traced run
    cannot do; such a run is NumPyro's own loop instead.
    """
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(arguments))


def collected_fields(sample_field: str, default_fields, extra_fields) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The state fields a run collects, and the sample sites it drops (``"~z.site"``), as NumPyro reads them.

    Raises
    ------
    TypeError
        ``extra_fields`` is not a tuple or list (NumPyro asserts it).
    """
    if not isinstance(extra_fields, (tuple, list)):
        raise TypeError(f"extra_fields must be a tuple or list of field names, got {extra_fields!r}")
    collect, remove = {}, {}
    for name in (sample_field,) + tuple(default_fields) + tuple(extra_fields):
        if name.startswith(f"~{sample_field}."):
            remove[name[len(sample_field) + 2 :]] = None
        else:
            collect[name] = None
    return tuple(collect), tuple(remove)


def vmap_over_chains(postprocess, num_chains: int):
    """``postprocess`` mapped over a leading chain axis, as NumPyro's ``MCMC`` maps it.

    A model with no latent site has an empty ``z``, which ``jax.vmap`` refuses: its
    (constant) output is broadcast to the chains instead.
    """
    mapped = jax.vmap(postprocess)

    def over_chains(z):
        if jax.tree.leaves(z):
            return mapped(z)
        return jax.tree.map(lambda x: jnp.broadcast_to(x, (num_chains,) + jnp.shape(x)), postprocess(z))

    return over_chains


def same_leaves(first, second) -> bool:
    """Whether two argument pytrees have the same structure and leaves (identical or equal in value)."""
    first_leaves, first_tree = jax.tree.flatten(first)
    second_leaves, second_tree = jax.tree.flatten(second)
    if first_tree != second_tree:
        return False
    return all(_same_value(a, b) for a, b in zip(first_leaves, second_leaves, strict=True))


def _same_value(first, second) -> bool:
    """Identical, or equal in value: a validated copy of the same data must reuse the compilation."""
    if first is second:
        return True
    if hasattr(first, "shape") or hasattr(second, "shape"):
        if jnp.shape(first) != jnp.shape(second) or jnp.result_type(first) != jnp.result_type(second):
            return False
        if is_key(first) or is_key(second):
            return False
        return bool(np.array_equal(np.asarray(first), np.asarray(second)))
    try:
        return bool(first == second)
    except (TypeError, ValueError):
        return False
