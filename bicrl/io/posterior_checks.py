"""Validation of a POSTERIOR.nc read back from disk, as strict as that of ENV.json.

A posterior file is input like any other: ``summarize`` must not print a traceback for a
file without a ``chain`` dimension, nor "P(constraint) = 7.00" for a bit of 7. Every
check names the file, the group and the variable (or attribute), in one line, before any
summary is computed. The layout checked is the one :mod:`bicrl.analysis.convert` writes.
"""

from __future__ import annotations

import numpy as np

__all__ = ["validate_posterior_tree"]

_SAMPLE_DIMS = ("chain", "draw")
# One bit per state (flat or on a grid), one per feature (feature constraints), or one per
# (state, action) pair (state-action constraints).
_STATE_DIMS = (("state",), ("row", "col"), ("feature",), ("state", "action"), ("row", "col", "action"))
# The penalty's own dims: none (one shared penalty), or one per task (per-task penalties).
_PENALTY_DIMS = ((), ("task",))


def _fail(source, where: str, detail: str):
    raise ValueError(f"{source}: {where}: {detail}")


def _check_dims(source, where: str, variable, leading: tuple[str, ...], state_dims) -> None:
    dims = tuple(variable.dims)
    expected = leading + tuple(state_dims)
    if dims != expected:
        _fail(source, where, f"dims {dims}, expected {expected}")


def _check_bits(source, where: str, variable) -> None:
    values = variable.values
    if not (np.issubdtype(values.dtype, np.integer) or values.dtype == np.bool_):
        _fail(source, where, f"dtype {values.dtype}, expected integer 0/1 bits")
    bad = (values != 0) & (values != 1)
    if np.any(bad):
        _fail(source, where, f"holds {values[bad].flat[0].item()!r}: every bit must be 0 or 1")


def _check_real(source, where: str, variable, *, at_most=None, within=None) -> None:
    values = variable.values
    if not np.issubdtype(values.dtype, np.floating) and not np.issubdtype(values.dtype, np.integer):
        _fail(source, where, f"dtype {values.dtype}, expected real numbers")
    values = values.astype(np.float64)
    if not np.all(np.isfinite(values)):
        _fail(source, where, "holds NaN or inf")
    if at_most is not None and np.any(values > at_most):
        _fail(source, where, f"holds {values.max().item()!r}, above {at_most} (outside the prior's support)")
    if within is not None and np.any((values < within[0]) | (values > within[1])):
        _fail(source, where, f"values must lie in [{within[0]}, {within[1]}]")


def _state_dims(source, posterior) -> tuple[str, ...]:
    dims = tuple(posterior["constraints"].dims)
    for state_dims in _STATE_DIMS:
        if dims == _SAMPLE_DIMS + state_dims:
            return state_dims
    _fail(
        source,
        "posterior/constraints",
        f"dims {dims}, expected (chain, draw, state), (chain, draw, row, col), (chain, draw, feature), "
        "(chain, draw, state, action) or (chain, draw, row, col, action)",
    )


def _check_attributes(source, attrs, sizes: dict) -> None:
    """``grid_rows``, ``grid_cols`` and ``n_states``: integers that agree with the constraints' dims."""
    for key in ("grid_rows", "grid_cols", "n_states"):
        value = attrs.get(key)
        if value is not None and (
            isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < 1
        ):
            _fail(source, f"attribute {key}", f"must be an integer >= 1, got {value!r:.40}")
    if "feature" in sizes:
        # The bits are features: n_states and the grid describe the layout, not the bits.
        expected = {}
    elif "row" in sizes:
        expected = {"grid_rows": sizes["row"], "grid_cols": sizes["col"], "n_states": sizes["row"] * sizes["col"]}
    else:
        expected = {"n_states": sizes["state"]}
        if "grid_rows" in attrs or "grid_cols" in attrs:
            # Read as the grid's shape (bicrl.io.grid_shape_of_posterior): both, and as many cells as states.
            rows, cols = attrs.get("grid_rows"), attrs.get("grid_cols")
            if rows is None or cols is None or int(rows) * int(cols) != sizes["state"]:
                _fail(source, "attribute grid_rows", f"grid {rows} x {cols} does not hold the {sizes['state']} states")
    for key, size in expected.items():
        if key in attrs and int(attrs[key]) != size:
            _fail(source, f"attribute {key}", f"is {int(attrs[key])}, but the constraints have {size}")


def validate_posterior_tree(tree, source) -> None:
    """Refuse a posterior DataTree whose layout or values are not those bicrl writes.

    Checked: a ``posterior`` group with ``constraints`` of dims ``(chain, draw, state)``,
    ``(chain, draw, row, col)``, ``(chain, draw, feature)`` (feature constraints),
    ``(chain, draw, state, action)`` or ``(chain, draw, row, col, action)`` (state-action constraints), integer
    bits all 0 or 1, and ``penalty`` of dims
    ``(chain, draw)``, finite and <= 0 (the penalty prior's support); at least one chain
    and one draw; ``constraint_probability`` in [0, 1] where present; ``sample_stats``
    variables with the posterior's chain and draw sizes and ``lp`` finite; a
    ``map_estimate`` group of the same sites per chain where present; ``constant_data``'s
    ``true_constraints`` 0/1 bits of the constraints' dims where present; one of
    ``sample_stats.lp`` and ``map_estimate`` (the MAP estimate needs it); and integer
    ``grid_rows``, ``grid_cols``, ``n_states`` attributes that agree with the dims.

    Parameters
    ----------
    tree : xarray.DataTree
        Loaded (see :func:`bicrl.io.read_posterior`).
    source : str or Path
        The file, for messages.

    Raises
    ------
    ValueError
        ``"<source>: <group>/<variable>: <what is wrong>"``.
    """
    if "posterior" not in tree.children:
        _fail(source, "posterior", "no such group (not written by bicrl infer?)")
    posterior = tree["posterior"]
    for name in ("constraints", "penalty"):
        if name not in posterior.data_vars:
            _fail(source, f"posterior/{name}", "no such variable")
    state_dims = _state_dims(source, posterior)
    sizes = {dim: int(posterior.sizes[dim]) for dim in _SAMPLE_DIMS + state_dims}
    for dim in _SAMPLE_DIMS:
        if sizes[dim] < 1:
            _fail(source, f"posterior/{dim}", f"has {sizes[dim]} entries: there is nothing to summarise")
    _check_bits(source, "posterior/constraints", posterior["constraints"])
    penalty_dims = tuple(posterior["penalty"].dims[2:])
    if penalty_dims not in _PENALTY_DIMS:
        penalty_dims = ()  # the error below names the dims expected of one shared penalty
    _check_dims(source, "posterior/penalty", posterior["penalty"], _SAMPLE_DIMS, penalty_dims)
    _check_real(source, "posterior/penalty", posterior["penalty"], at_most=0.0)
    if "constraint_probability" in posterior.data_vars:
        variable = posterior["constraint_probability"]
        _check_dims(source, "posterior/constraint_probability", variable, _SAMPLE_DIMS, ())
        _check_real(source, "posterior/constraint_probability", variable, within=(0.0, 1.0))

    has_lp = False
    if "sample_stats" in tree.children:
        stats = tree["sample_stats"]
        for name, variable in stats.data_vars.items():
            where = f"sample_stats/{name}"
            if tuple(variable.dims[:2]) != _SAMPLE_DIMS:
                _fail(source, where, f"dims {tuple(variable.dims)}, expected (chain, draw, ...)")
            if variable.shape[:2] != (sizes["chain"], sizes["draw"]):
                _fail(
                    source, where, f"shape {variable.shape}, but the posterior has {sizes['chain']} x {sizes['draw']}"
                )
            # Booleans too: NumPyro's ``diverging`` flags.
            if not (np.issubdtype(variable.dtype, np.number) or variable.dtype == np.bool_):
                _fail(source, where, f"dtype {variable.dtype}, expected numbers")
        if "lp" in stats.data_vars:
            _check_real(source, "sample_stats/lp", stats["lp"])
            has_lp = True
    if "map_estimate" in tree.children:
        group = tree["map_estimate"]
        for name in ("lp", "constraints", "penalty"):
            if name not in group.data_vars:
                _fail(source, f"map_estimate/{name}", "no such variable")
        _check_dims(source, "map_estimate/constraints", group["constraints"], ("chain",), state_dims)
        _check_bits(source, "map_estimate/constraints", group["constraints"])
        _check_dims(source, "map_estimate/lp", group["lp"], ("chain",), ())
        _check_dims(source, "map_estimate/penalty", group["penalty"], ("chain",), penalty_dims)
        _check_real(source, "map_estimate/lp", group["lp"])
        _check_real(source, "map_estimate/penalty", group["penalty"], at_most=0.0)
        has_lp = True
    if not has_lp:
        _fail(source, "sample_stats/lp", "missing, and there is no map_estimate group (the MAP estimate needs one)")
    if "constant_data" in tree.children and "true_constraints" in tree["constant_data"].data_vars:
        truth = tree["constant_data"]["true_constraints"]
        _check_dims(source, "constant_data/true_constraints", truth, (), state_dims)
        expected = tuple(sizes[dim] for dim in state_dims)
        if truth.shape != expected:
            _fail(source, "constant_data/true_constraints", f"shape {truth.shape}, but the posterior's is {expected}")
        _check_bits(source, "constant_data/true_constraints", truth)
    _check_attributes(source, tree.attrs, sizes)
