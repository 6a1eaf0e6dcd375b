"""A jitted function over many points in blocks of one fixed size, so that it compiles once."""

from __future__ import annotations

import jax
import numpy as np

__all__ = ["map_in_blocks"]


def map_in_blocks(function, *arrays, block: int):
    """``function`` over the leading axis of ``arrays`` in blocks of ``block`` points, results joined on the host.

    The last block is padded with copies of the last point and their results dropped, so
    that ``function`` (jitted) sees one shape whatever the number of points: a new run
    length or data set does not compile it again.

    Parameters
    ----------
    function : callable
        ``function(*blocks) -> pytree`` of arrays with a leading axis of ``block``.
    *arrays : numpy.ndarray
        With one leading axis of the same length ``n >= 1``.
    block : int

    Returns
    -------
    pytree of numpy.ndarray
        With a leading axis of ``n``.
    """
    n = arrays[0].shape[0]
    parts = []
    for start in range(0, n, block):
        chunk = [array[start : start + block] for array in arrays]
        short = block - chunk[0].shape[0]
        if short:
            chunk = [np.concatenate([part, np.repeat(part[-1:], short, axis=0)]) for part in chunk]
        parts.append(jax.tree.map(lambda x, keep=block - short: np.asarray(x)[:keep], function(*chunk)))
    return jax.tree.map(lambda *xs: np.concatenate(xs), *parts)
