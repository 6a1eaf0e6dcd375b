"""A saved sampler state checked against a fresh one, leaf by leaf, before a run resumes it.

A checkpoint (:mod:`bicrl.checkpoint`) stores a kernel state as its leaves, PRNG keys as
their raw key data. Loading needs no code object: the structure, the shapes, the dtypes
and the key implementation come from a fresh ``init`` of the same kernel, the prototype.

This lives in ``samplers``, not in :mod:`bicrl.checkpoint`, because
:class:`~bicrl.samplers.chunked.ChunkedMCMC` restores the state inside ``run``, and
``bicrl.checkpoint`` sits above the samplers (it imports the chunked driver and the file
writers): the driver importing it would be a cycle and an upward import.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["is_key", "restored_state"]


def is_key(leaf) -> bool:
    """Whether ``leaf`` is a typed PRNG key array (``jax.random.key``, not raw ``uint32`` key data)."""
    return hasattr(leaf, "dtype") and jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key)


def restored_state(saved, prototype):
    """``saved`` (a state, or its leaves in ``jax.tree.flatten`` order) checked against ``prototype``.

    Parameters
    ----------
    saved : pytree or list of Array
        The state to restore; raw key data (a trailing key-size axis, ``uint32``) where
        ``prototype`` holds a typed key.
    prototype : pytree
        A fresh state of the same kernel, chains and model arguments.

    Returns
    -------
    pytree
        ``saved`` in the structure of ``prototype``, each leaf in its dtype, keys wrapped
        with its key implementation.

    Raises
    ------
    ValueError
        When the structure, the number of leaves, a leaf's shape or a leaf's dtype kind
        differs (naming the leaf's index).
    """
    prototype_leaves, tree = jax.tree.flatten(prototype)
    saved_leaves = saved if isinstance(saved, (list, tuple)) and not hasattr(saved, "_fields") else None
    if saved_leaves is None:
        saved_leaves, saved_tree = jax.tree.flatten(saved)
        if saved_tree != tree:
            raise ValueError("checkpoint: the saved sampler state does not match this sampler's state")
    if len(saved_leaves) != len(prototype_leaves):
        raise ValueError("checkpoint: the saved sampler state does not match this sampler's state")
    restored = []
    for index, (leaf, fresh) in enumerate(zip(saved_leaves, prototype_leaves, strict=True)):
        saved_shape = jnp.shape(leaf)
        if is_key(fresh) and not is_key(leaf):
            saved_shape = saved_shape[:-1]  # raw key data has a trailing key-size axis
        if saved_shape != jnp.shape(fresh):
            raise ValueError(
                f"checkpoint: state leaf {index} has shape {saved_shape}, this sampler's has {jnp.shape(fresh)}"
            )
        if is_key(fresh):
            if not is_key(leaf):
                # Saved as raw key data (see bicrl.checkpoint): wrap it with the fresh key's implementation.
                leaf = jax.random.wrap_key_data(jnp.asarray(leaf), impl=jax.random.key_impl(fresh))
            restored.append(leaf)
        else:
            # A float where the sampler keeps integers (or the reverse) is not a cast away from right.
            if jnp.result_type(leaf).kind != jnp.result_type(fresh).kind:
                raise ValueError(
                    f"checkpoint: state leaf {index} has dtype {jnp.result_type(leaf)}, "
                    f"this sampler's has {jnp.result_type(fresh)}"
                )
            restored.append(jnp.asarray(leaf, dtype=fresh.dtype))
    return jax.tree.unflatten(tree, restored)
