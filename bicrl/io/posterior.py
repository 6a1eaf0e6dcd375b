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
    "environment_of_posterior",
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
    """The ``(rows, cols)`` recorded in a posterior's attributes (or its dims), None for tabular.

    None too for feature constraints (``constraints`` over a ``feature`` dim): the bits are
    not laid out on the grid.
    """
    attrs = tree.attrs
    if "feature" in tree["posterior"]["constraints"].dims:
        return None
    if "grid_rows" in attrs and "grid_cols" in attrs:
        return int(attrs["grid_rows"]), int(attrs["grid_cols"])
    dims = tree["posterior"]["constraints"].dims
    if "row" in dims and "col" in dims:
        sizes = tree["posterior"]["constraints"].sizes
        return int(sizes["row"]), int(sizes["col"])
    return None


# constant_data variables that rebuild the MDP, and the names mdp_from_successors gives them in its messages.
_MDP_VARIABLES = {
    "next_state": "next_state",
    "prob": "transition_probability",
    "rewards": "rewards",
    "terminal": "terminal",
    "gamma": "gamma",
}


def environment_of_posterior(tree, source):
    """The environment a posterior was inferred on, rebuilt from its ``constant_data`` group.

    The inverse of :func:`bicrl.analysis.model_groups.constant_data_group`: the MDP
    (``rewards``, ``terminal``, ``next_state``, ``transition_probability``, ``gamma``,
    validated as :func:`~bicrl.model.mdp.mdp_from_successors` validates any MDP), the
    ``start_states``, the grid shape of the posterior, and ``true_constraints`` and
    ``true_penalty`` when the file has them.

    Parameters
    ----------
    tree : xarray.DataTree
        Read with :func:`read_posterior` (so its ``posterior`` group is valid).
    source : str or Path
        The file, for messages.

    Returns
    -------
    Environment

    Raises
    ------
    ValueError
        ``"<source>: constant_data[/<variable>]: <what is wrong>"``: no such group or
        variable, a shape that does not fit the posterior's states, or an invalid MDP.
    """
    from bicrl.model.environment import Environment
    from bicrl.model.mdp import mdp_from_successors

    if "constant_data" not in tree.children:
        raise ValueError(f"{source}: constant_data: no such group (the environment is not stored: give --env ENV.json)")
    data = tree["constant_data"]
    for name in (*_MDP_VARIABLES.values(), "start_states"):
        if name not in data.data_vars:
            raise ValueError(f"{source}: constant_data/{name}: no such variable (give --env ENV.json)")
    n_states = int(np.prod(tree["posterior"]["constraints"].shape[2:]))
    rewards = np.asarray(data["rewards"].values)
    if rewards.shape != (n_states,):
        raise ValueError(
            f"{source}: constant_data/rewards: shape {rewards.shape}, but the posterior is over {n_states} states"
        )
    terminal = np.asarray(data["terminal"].values)
    if terminal.shape != (n_states,) or terminal.dtype.kind not in "bui" or np.any((terminal != 0) & (terminal != 1)):
        raise ValueError(f"{source}: constant_data/terminal: must be {n_states} booleans (one per state)")
    gamma = np.asarray(data["gamma"].values)
    try:
        mdp = mdp_from_successors(
            data["next_state"].values,
            data["transition_probability"].values,
            rewards,
            terminal.astype(bool),
            gamma.item() if gamma.size == 1 else gamma,
        )
    except ValueError as error:
        message = str(error)
        name = next((stored for given, stored in _MDP_VARIABLES.items() if message.startswith(given)), None)
        where = f"constant_data/{name}" if name else "constant_data"
        raise ValueError(f"{source}: {where}: {message}") from error
    starts = np.asarray(data["start_states"].values)
    if (
        starts.ndim != 1
        or starts.size == 0
        or not np.issubdtype(starts.dtype, np.integer)
        or np.any((starts < 0) | (starts >= n_states))
    ):
        raise ValueError(f"{source}: constant_data/start_states: must be 1 or more state ids in [0, {n_states})")
    truth = None
    if "true_constraints" in data.data_vars:  # dims and 0/1 bits checked on reading
        truth = np.asarray(data["true_constraints"].values).reshape(-1).astype(bool)
    true_penalty = None
    if "true_penalty" in data.data_vars:
        value = np.asarray(data["true_penalty"].values, dtype=np.float64)
        if value.size != 1 or not np.isfinite(value).all() or value.item() > 0:
            raise ValueError(f"{source}: constant_data/true_penalty: must be one finite number <= 0")
        true_penalty = value.item()
    return Environment(mdp, starts.astype(np.int64), grid_shape_of_posterior(tree), truth, true_penalty)
