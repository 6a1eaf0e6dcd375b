"""POSTERIOR.nc: the ArviZ DataTree of a run, written atomically and read back with checks.

Its root attributes record how it was made (:func:`posterior_attributes`); reading it
checks its size before loading and its layout after (:mod:`bicrl.io.posterior_checks`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from bicrl.io.atomic_writes import atomic_write
from bicrl.io.bounded_reads import check_declared_bytes, open_input

__all__ = [
    "grid_shape_of_posterior",
    "posterior_attributes",
    "posterior_writer",
    "read_posterior",
    "write_posterior",
]


def posterior_attributes(
    *,
    sampler: str,
    settings: dict,
    seed: int,
    grid_shape=None,
    n_states: int | None = None,
    extra: dict | None = None,
) -> dict:
    """Root attributes of POSTERIOR.nc: how the posterior was made.

    Parameters
    ----------
    sampler : str
        Name of the sampler (``"gridwalk"``).
    settings : dict
        Sampler and model settings (numbers or strings; priors as their strings).
    seed : int
    grid_shape : (rows, cols), optional
        Recorded as ``grid_rows`` and ``grid_cols`` so that a reader can reshape.
    n_states : int, optional
    extra : dict, optional
        Further string or number attributes (input file names, ...).

    Raises
    ------
    ValueError
        If a value is not a string, bool, int or float (netCDF attributes cannot hold it).
    """
    from bicrl import __version__

    attrs: dict[str, Any] = {"sampler": sampler, **settings, "seed": seed, "bicrl_version": __version__}
    if grid_shape is not None:
        attrs["grid_rows"], attrs["grid_cols"] = (int(x) for x in grid_shape)
    if n_states is not None:
        attrs["n_states"] = int(n_states)
    attrs.update(extra or {})
    for key, value in attrs.items():
        if isinstance(value, bool):
            attrs[key] = int(value)  # netCDF has no boolean attributes
        elif not isinstance(value, (str, int, float, np.integer, np.floating)):
            raise ValueError(f"attribute {key!r} must be a string or a number, got {type(value).__name__}")
    return attrs


def posterior_writer(tree) -> Callable[[Path], None]:
    """The write function of POSTERIOR.nc for ``tree``, for :func:`atomic_write` or ``atomic_write_all``."""

    def write(temporary: Path) -> None:
        tree.to_netcdf(temporary)

    return write


def write_posterior(path, tree) -> Path:
    """Write an ArviZ DataTree to ``path`` (netCDF), atomically."""
    return atomic_write(path, posterior_writer(tree))


def read_posterior(path):
    """Read POSTERIOR.nc into memory as an ArviZ DataTree (the file is closed afterwards).

    The file must be a regular file whose variables declare no more bytes than this
    machine's memory (checked on the lazily opened file, before any data is read), and
    its content must pass :func:`bicrl.io.posterior_checks.validate_posterior_tree`.

    Raises
    ------
    ValueError
        Naming the file (and the group and variable), if it is missing, not a regular
        file, not netCDF, too large, or not laid out as bicrl writes it (dims, dtypes, bits
        other than 0/1, NaN, a penalty above 0, no draws).
    """
    # numpyro before arviz (see the project's API notes): not alphabetical on purpose.
    import numpyro  # noqa: F401, I001
    import arviz as az

    from bicrl.io.posterior_checks import validate_posterior_tree

    path = Path(path)
    if not path.exists():
        raise ValueError(f"{path}: no such file")
    open_input(path, allow_pipe=False).close()  # a regular file (a FIFO or device is refused, not read)
    try:
        tree = az.from_netcdf(path)
    except (OSError, ValueError, KeyError, TypeError, RuntimeError) as error:
        raise ValueError(f"{path}: not a readable netCDF posterior ({type(error).__name__}: {error})") from error
    # xarray caches open files by path: close on every exit, so that a later write of the same path is read afresh.
    try:
        # Sizes of the lazily opened variables: their shapes and dtypes, no data read yet.
        sizes = {
            f"{node.path.strip('/')}/{name}": int(var.nbytes)
            for node in tree.subtree
            for name, var in node.variables.items()
        }
        if sizes:
            largest = max(sizes, key=sizes.get)
            check_declared_bytes(path, f"{largest} (of {sum(sizes.values())} bytes in all)", sum(sizes.values()))
        tree.load()
    except (OSError, KeyError, TypeError, RuntimeError, MemoryError) as error:
        raise ValueError(f"{path}: not a readable netCDF posterior ({type(error).__name__}: {error})") from error
    finally:
        tree.close()
    validate_posterior_tree(tree, path)
    return tree


def grid_shape_of_posterior(tree) -> tuple[int, int] | None:
    """The ``(rows, cols)`` recorded in a posterior's attributes (or its dims), None for tabular."""
    attrs = tree.attrs
    if "grid_rows" in attrs and "grid_cols" in attrs:
        return int(attrs["grid_rows"]), int(attrs["grid_cols"])
    dims = tree["posterior"]["constraints"].dims
    if "row" in dims and "col" in dims:
        sizes = tree["posterior"]["constraints"].sizes
        return int(sizes["row"]), int(sizes["col"])
    return None
