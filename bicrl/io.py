"""File formats of bicrl: environments (JSON), demonstrations (CSV), posteriors (netCDF).

ENV.json
    An object with a ``"type"`` key that picks a builder from :data:`ENVIRONMENT_FORMATS`:

    ``"gridworld"``
        ``rows``, ``cols`` (int), ``goal``, ``start`` (lists of ``[row, col]``) required;
        ``slip``, ``gamma``, ``living_reward``, ``goal_reward`` optional (defaults of
        :func:`bicrl.model.gridworld.gridworld`); ``true_constraints`` (list of
        ``[row, col]``) and ``true_penalty`` optional.
    ``"tabular"``
        ``transitions`` (nested list of shape (S, A, S), or the path of a ``.npy`` file,
        relative paths resolved against the JSON file's folder), ``rewards`` (S numbers),
        ``terminal``, ``start`` (lists of state ids) and ``gamma`` required;
        ``true_constraints`` (state ids) and ``true_penalty`` optional.
    ``"pointmass"``
        The keyword arguments of :func:`bicrl.model.pointmass.pointmass`, all optional
        (``{"type": "pointmass"}`` alone gives its defaults): ``n_grid``, ``n_headings``
        (int), ``speeds`` (list of numbers), ``start``, ``goal_center``,
        ``constraint_center`` (``[x, y]``), ``goal_radius``, ``constraint_radius``,
        ``goal_reward``, ``living_reward``, ``gamma`` (numbers) and ``true_penalty``
        (a number <= 0, or ``null`` for none; default -10).

    Unknown or duplicate keys, missing keys, wrong types, NaN or inf, and out-of-range
    values raise ValueError naming the file and the key.
DEMOS.csv
    A header row naming ``state,action`` (or ``row,col,action`` for a gridworld) and
    optionally ``trajectory``, in any order; then one state-action pair per row, in time
    order. Errors name the file and the line.
POSTERIOR.nc
    The ArviZ DataTree of :func:`bicrl.analysis.convert.mcmc_to_datatree`, its root
    attributes recording how it was made (see :func:`posterior_attributes`).

Every writer here goes through :func:`atomic_write` (:mod:`bicrl.output_safety`): a
failed write leaves any existing file untouched. ``demonstrations_text`` and
``posterior_writer`` give the content for a set of files written all-or-nothing with
:func:`bicrl.output_safety.atomic_write_all`.
"""

from __future__ import annotations

import csv
import inspect
import io
import json
import math
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from bicrl.model.demonstrations import Demonstrations, make_demonstrations, validate_demonstrations
from bicrl.model.environment import Environment
from bicrl.model.file_limits import check_declared_bytes, load_npy, open_input
from bicrl.model.gridworld import gridworld
from bicrl.model.mdp import MAX_STATES, ROW_SUM_TOLERANCE, mdp_from_dense, validate_value_scale
from bicrl.model.pointmass import pointmass
from bicrl.model.text_files import read_utf8_text
from bicrl.output_safety import atomic_write, text_writer

__all__ = [
    "ENVIRONMENT_FORMATS",
    "EnvironmentFormat",
    "atomic_write",
    "demonstrations_text",
    "environment_files",
    "environment_from_spec",
    "grid_shape_of_posterior",
    "load_environment_spec",
    "posterior_attributes",
    "posterior_writer",
    "read_demonstrations",
    "read_environment",
    "read_posterior",
    "write_demonstrations",
    "write_environment_spec",
    "write_posterior",
]

# jax.random.key truncates larger seeds and int32 ids cannot hold more.
_MAX_INT32 = 2**31 - 1
_INTEGER_CELL = re.compile(r"[+-]?[0-9]+")


# --------------------------------------------------------------------------- atomic writes


def _write_text(path, text: str) -> Path:
    return atomic_write(path, text_writer(text))


# --------------------------------------------------------------------------- environments


class EnvironmentFormat(NamedTuple):
    """One ``"type"`` of ENV.json.

    Attributes
    ----------
    required, optional : tuple of str
        Keys (besides ``"type"``) the object must and may have.
    build : callable
        ``build(spec, source, folder) -> Environment``; ``spec`` holds only known keys and
        all required ones, ``source`` names the file in error messages and ``folder``
        resolves relative paths inside the spec.
    """

    required: tuple[str, ...]
    optional: tuple[str, ...]
    build: Callable[[dict, str, Path], Environment]


class _SpecError(ValueError):
    """A ValueError about one key of a spec, before the file name is known."""

    def __init__(self, key: str, detail: str):
        super().__init__(f"{key}: {detail}")


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _is_finite(value) -> bool:
    """``math.isfinite``, but False for an integer beyond float64 (where it raises OverflowError)."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def _number(spec: dict, key: str) -> float:
    value = spec[key]
    if not _is_number(value):
        raise _SpecError(key, f"must be a number, got {value!r:.80}")
    if not _is_finite(value):
        raise _SpecError(key, f"must be finite, got {value!r:.80}")
    return float(value)


def _integer(spec: dict, key: str, minimum: int) -> int:
    value = spec[key]
    if isinstance(value, bool) or not isinstance(value, int):
        raise _SpecError(key, f"must be an integer, got {value!r:.80}")
    if not minimum <= value <= _MAX_INT32:
        raise _SpecError(key, f"must be an integer in [{minimum}, {_MAX_INT32}], got {value}")
    return value


def _gamma(spec: dict, key: str = "gamma") -> float:
    gamma = _number(spec, key)
    if not 0.0 < gamma < 1.0:
        raise _SpecError(key, f"must lie in (0, 1), got {gamma}")
    return gamma


def _true_penalty(spec: dict) -> float | None:
    if "true_penalty" not in spec:
        return None
    penalty = _number(spec, "true_penalty")
    if penalty > 0:
        raise _SpecError("true_penalty", f"must be <= 0, got {penalty}")
    # Every format here defaults gamma to 0.95; a bad gamma is reported under its own key.
    gamma = spec.get("gamma", 0.95)
    if _is_number(gamma) and _is_finite(gamma) and 0 < gamma < 1:
        try:
            validate_value_scale([penalty], gamma, name="true_penalty")
        except ValueError as error:
            raise _SpecError("true_penalty", str(error).removeprefix("true_penalty ")) from error
    return penalty


def _cells(spec: dict, key: str, rows: int, cols: int, non_empty: bool) -> list[list[int]]:
    value = spec[key]
    if not isinstance(value, list):
        raise _SpecError(key, f"must be a list of [row, col] pairs, got {value!r:.80}")
    if non_empty and not value:
        raise _SpecError(key, "must name at least one cell")
    for cell in value:
        if not (isinstance(cell, list) and len(cell) == 2 and all(_is_int(x) for x in cell)):
            raise _SpecError(key, f"must be a list of [row, col] integer pairs, got element {cell!r:.80}")
        row, col = cell
        if not (0 <= row < rows and 0 <= col < cols):
            raise _SpecError(key, f"cell [{row}, {col}] is off the {rows} x {cols} grid")
    return [list(cell) for cell in value]


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _state_ids(spec: dict, key: str, n_states: int, non_empty: bool) -> np.ndarray:
    value = spec[key]
    if not isinstance(value, list) or not all(_is_int(x) for x in value):
        raise _SpecError(key, f"must be a list of integer state ids, got {value!r:.80}")
    if non_empty and not value:
        raise _SpecError(key, "must name at least one state")
    for state in value:
        if not 0 <= state < n_states:
            raise _SpecError(key, f"state id {state} out of range [0, {n_states})")
    return np.asarray(value, dtype=np.int64)


def _build_gridworld(spec: dict, source: str, folder: Path) -> Environment:
    rows = _integer(spec, "rows", minimum=1)
    cols = _integer(spec, "cols", minimum=1)
    if rows * cols > MAX_STATES:
        raise _SpecError("rows", f"a {rows} x {cols} grid has too many states (at most {MAX_STATES})")
    arguments = {
        "goal": _cells(spec, "goal", rows, cols, non_empty=True),
        "start": _cells(spec, "start", rows, cols, non_empty=True),
    }
    if "slip" in spec:
        arguments["slip"] = _number(spec, "slip")
        if not 0.0 <= arguments["slip"] <= 1.0:
            raise _SpecError("slip", f"must lie in [0, 1], got {arguments['slip']}")
    if "gamma" in spec:
        arguments["gamma"] = _gamma(spec)
    for key in ("living_reward", "goal_reward"):
        if key in spec:
            arguments[key] = _number(spec, key)
    if "true_constraints" in spec:
        arguments["true_constraints"] = _cells(spec, "true_constraints", rows, cols, non_empty=False)
    arguments["true_penalty"] = _true_penalty(spec)
    return gridworld(rows, cols, **arguments)


def _transitions_path(value: str, folder: Path) -> Path:
    """Where a ``transitions`` path points: relative paths are resolved against the JSON file's folder."""
    return Path(value) if Path(value).is_absolute() else folder / value


def _transitions(spec: dict, folder: Path) -> np.ndarray:
    value = spec["transitions"]
    if isinstance(value, str):
        array_path = _transitions_path(value, folder)
        if array_path.suffix != ".npy":
            raise _SpecError("transitions", f"a path must name a .npy file, got {value!r:.200}")
        try:
            # A regular file whose header's shape fits the file (a FIFO would block, a forged header exhaust memory).
            array = load_npy(array_path)
        except ValueError as error:
            raise _SpecError("transitions", f"cannot read {error}") from error
        if not np.issubdtype(array.dtype, np.number) or np.issubdtype(array.dtype, np.complexfloating):
            raise _SpecError("transitions", f"{array_path} holds {array.dtype} values, not real numbers")
    elif isinstance(value, list):
        if _has_non_number(value, depth=3):
            raise _SpecError("transitions", "must be a nested list of numbers of shape (S, A, S)")
        try:
            array = np.asarray(value, dtype=np.float64)
        except ValueError as error:  # ragged lists
            raise _SpecError("transitions", "must be a nested list of shape (S, A, S)") from error
        except OverflowError as error:  # an integer beyond float64
            raise _SpecError("transitions", "must be finite (no NaN or inf)") from error
    else:
        raise _SpecError("transitions", f"must be a nested list (S, A, S) or a .npy path, got {value!r:.80}")
    array = np.asarray(array, dtype=np.float64)
    if array.ndim != 3 or array.shape[0] != array.shape[2] or 0 in array.shape:
        raise _SpecError("transitions", f"must have shape (S, A, S), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise _SpecError("transitions", "must be finite (no NaN or inf)")
    if np.any((array < 0) | (array > 1)):
        raise _SpecError("transitions", "probabilities must lie in [0, 1]")
    return array


def _has_non_number(value, depth: int) -> bool:
    """Whether a nested list holds anything but numbers, or lists nested deeper than ``depth``."""
    if isinstance(value, list):
        return depth == 0 or any(_has_non_number(item, depth - 1) for item in value)
    return not _is_number(value)


def _build_tabular(spec: dict, source: str, folder: Path) -> Environment:
    transitions = _transitions(spec, folder)
    n_states = transitions.shape[0]
    rewards = spec["rewards"]
    if not isinstance(rewards, list) or not all(_is_number(x) for x in rewards):
        raise _SpecError("rewards", f"must be a list of numbers, got {rewards!r:.80}")
    if len(rewards) != n_states:
        raise _SpecError("rewards", f"must have {n_states} entries (one per state), got {len(rewards)}")
    if not all(_is_finite(x) for x in rewards):
        raise _SpecError("rewards", "must be finite (no NaN or inf)")
    terminal = _state_ids(spec, "terminal", n_states, non_empty=False)
    start = _state_ids(spec, "start", n_states, non_empty=True)
    gamma = _gamma(spec)
    terminal_mask = np.zeros(n_states, dtype=bool)
    terminal_mask[terminal] = True
    row_sums = transitions.sum(axis=-1)
    bad_rows = (np.abs(row_sums - 1.0) > ROW_SUM_TOLERANCE) & ~terminal_mask[:, None]
    if np.any(bad_rows):
        state, action = np.argwhere(bad_rows)[0]
        raise _SpecError(
            "transitions", f"row (state {state}, action {action}) sums to {row_sums[state, action]:.6g}, not 1"
        )
    true_constraints = None
    if "true_constraints" in spec:
        true_constraints = np.zeros(n_states, dtype=bool)
        true_constraints[_state_ids(spec, "true_constraints", n_states, non_empty=False)] = True
    mdp = mdp_from_dense(transitions, np.asarray(rewards, dtype=np.float64), terminal_mask, gamma)
    return Environment(
        mdp=mdp,
        start_states=start,
        grid_shape=None,
        true_constraints=true_constraints,
        true_penalty=_true_penalty(spec),
    )


# The JSON keys of a point mass are pointmass()'s parameters, so the two cannot drift apart.
_POINTMASS_KEYS = tuple(inspect.signature(pointmass).parameters)


def _numbers(spec: dict, key: str, length: int | None) -> tuple[float, ...]:
    value = spec[key]
    what = "an [x, y] pair of numbers" if length == 2 else "a non-empty list of numbers"
    if not isinstance(value, list) or not value or (length is not None and len(value) != length):
        raise _SpecError(key, f"must be {what}, got {value!r:.80}")
    if not all(_is_number(x) for x in value):
        raise _SpecError(key, f"must be {what}, got {value!r:.80}")
    if not all(_is_finite(x) for x in value):
        raise _SpecError(key, f"must be finite (no NaN or inf), got {value!r:.80}")
    return tuple(float(x) for x in value)


def _build_pointmass(spec: dict, source: str, folder: Path) -> Environment:
    arguments = {}
    for key in ("n_grid", "n_headings"):
        if key in spec:
            arguments[key] = _integer(spec, key, minimum=2 if key == "n_grid" else 1)
    if arguments.get("n_grid", 2) ** 2 > MAX_STATES:
        raise _SpecError("n_grid", f"a {arguments['n_grid']} x {arguments['n_grid']} grid has too many states")
    if "speeds" in spec:
        arguments["speeds"] = _numbers(spec, "speeds", length=None)
    for key in ("start", "goal_center", "constraint_center"):
        if key in spec:
            arguments[key] = _numbers(spec, key, length=2)
    for key in ("goal_radius", "constraint_radius", "goal_reward", "living_reward"):
        if key in spec:
            arguments[key] = _number(spec, key)
    if "gamma" in spec:
        arguments["gamma"] = _gamma(spec)
    if "true_penalty" in spec:
        arguments["true_penalty"] = None if spec["true_penalty"] is None else _true_penalty(spec)
    try:
        return pointmass(**arguments)
    except ValueError as error:
        # pointmass() names its argument first ("goal_radius must ..."): give it the "<key>: ..." form.
        message = str(error)
        key = next((name for name in sorted(_POINTMASS_KEYS, key=len, reverse=True) if message.startswith(name)), None)
        if key is None:
            raise
        raise _SpecError(key, message.removeprefix(key).lstrip(" :")) from error


ENVIRONMENT_FORMATS: dict[str, EnvironmentFormat] = {
    "gridworld": EnvironmentFormat(
        required=("rows", "cols", "goal", "start"),
        optional=("slip", "gamma", "living_reward", "goal_reward", "true_constraints", "true_penalty"),
        build=_build_gridworld,
    ),
    "tabular": EnvironmentFormat(
        required=("transitions", "rewards", "terminal", "start", "gamma"),
        optional=("true_constraints", "true_penalty"),
        build=_build_tabular,
    ),
    "pointmass": EnvironmentFormat(required=(), optional=_POINTMASS_KEYS, build=_build_pointmass),
}
"""The ``"type"`` values of ENV.json and how to build each (add new types here)."""


def _reject_duplicate_keys(pairs):
    spec = {}
    for key, value in pairs:
        if key in spec:
            raise _SpecError(key, "duplicate key")
        spec[key] = value
    return spec


def load_environment_spec(path) -> dict:
    """Read ENV.json as a dict, rejecting invalid JSON and duplicate keys (not yet validated).

    Raises
    ------
    ValueError
        Naming the file, if it cannot be read, is not UTF-8 or not a JSON object.
    """
    path = Path(path)
    text = read_utf8_text(path)
    try:
        spec = json.loads(text, object_pairs_hook=_reject_duplicate_keys)
    except _SpecError as error:
        raise ValueError(f"{path}: {error}") from error
    except json.JSONDecodeError as error:
        raise ValueError(f"{path}: invalid JSON at line {error.lineno}, column {error.colno}: {error.msg}") from error
    except RecursionError as error:
        raise ValueError(f"{path}: invalid JSON: nested too deeply") from error
    except ValueError as error:  # an integer literal beyond Python's 4300-digit limit
        raise ValueError(f"{path}: invalid JSON: {error}") from error
    if not isinstance(spec, dict):
        raise ValueError(f"{path}: must hold a JSON object, got {type(spec).__name__}")
    return spec


def environment_from_spec(spec: dict, source: str = "environment", folder=None) -> Environment:
    """Validate an ENV.json object and build its :class:`~bicrl.model.environment.Environment`.

    Parameters
    ----------
    spec : dict
        The decoded JSON object.
    source : str
        What to call the spec in error messages (the file name).
    folder : str or Path, optional
        Folder against which relative paths in the spec are resolved (default: the
        current directory).

    Raises
    ------
    ValueError
        ``"<source>: <key>: <what is wrong>"``, on an unknown type, unknown or missing
        keys, wrong types, non-finite numbers or out-of-range values.
    """
    if not isinstance(spec, dict):
        raise ValueError(f"{source}: must be a JSON object, got {type(spec).__name__}")
    if "type" not in spec:
        raise ValueError(f"{source}: type: missing required key (one of {', '.join(ENVIRONMENT_FORMATS)})")
    kind = spec["type"]
    if not isinstance(kind, str) or kind not in ENVIRONMENT_FORMATS:
        raise ValueError(
            f"{source}: type: unknown environment type {kind!r} (expected one of {', '.join(ENVIRONMENT_FORMATS)})"
        )
    form = ENVIRONMENT_FORMATS[kind]
    known = {"type", *form.required, *form.optional}
    unknown = sorted(key for key in spec if key not in known)
    if unknown:
        raise ValueError(f"{source}: {unknown[0]}: unknown key for type {kind!r} (allowed: {', '.join(sorted(known))})")
    missing = [key for key in form.required if key not in spec]
    if missing:
        raise ValueError(f"{source}: {missing[0]}: missing required key for type {kind!r}")
    try:
        return form.build(spec, source, Path(folder) if folder is not None else Path("."))
    except ValueError as error:
        # _SpecError already names the key; a builder's own check names its argument.
        raise ValueError(f"{source}: {error}") from error


def read_environment(path) -> Environment:
    """Read and validate ENV.json (see the module docstring for the format).

    Raises
    ------
    ValueError
        ``"<path>: <key>: <what is wrong>"``.
    """
    path = Path(path)
    return environment_from_spec(load_environment_spec(path), source=str(path), folder=path.parent)


def environment_files(path) -> list[Path]:
    """The files ENV.json ``path`` reads: itself and, for a tabular one, its ``transitions`` ``.npy`` file.

    Used to refuse outputs that would overwrite an input; an unreadable or invalid file
    gives just ``[path]`` (reading it reports the error), and so does one that is not a
    regular file: a pipe (``--env <(...)``) can be read only once, by the command.
    """
    path = Path(path)
    if not path.is_file():
        return [path]
    try:
        spec = load_environment_spec(path)
    except ValueError:
        return [path]
    transitions = spec.get("transitions") if spec.get("type") == "tabular" else None
    if isinstance(transitions, str):
        return [path, _transitions_path(transitions, path.parent)]
    return [path]


def write_environment_spec(path, spec: dict) -> Path:
    """Validate ``spec`` (by building it) and write it as ENV.json, atomically.

    Raises
    ------
    ValueError
        As :func:`environment_from_spec`, before anything is written.
    """
    path = Path(path)
    environment_from_spec(spec, source=str(path), folder=path.parent)
    return _write_text(path, json.dumps(spec, indent=2, allow_nan=False) + "\n")


# --------------------------------------------------------------------------- demonstrations

_DEMONSTRATION_HEADERS = (("state", "action"), ("row", "col", "action"))


def _parse_header(fields: list[str], source: str, grid_shape) -> tuple[list[str], bool]:
    names = [field.strip() for field in fields]
    duplicated = sorted({name for name in names if names.count(name) > 1})
    if duplicated:
        raise ValueError(f"{source}: line 1: column {duplicated[0]!r} appears twice")
    columns = set(names) - {"trajectory"}
    if columns == {"state", "action"}:
        grid_form = False
    elif columns == {"row", "col", "action"}:
        grid_form = True
        if grid_shape is None:
            raise ValueError(
                f"{source}: line 1: row,col columns need a gridworld environment; "
                "this one is tabular (use state,action)"
            )
    else:
        raise ValueError(
            f"{source}: line 1: header must be 'state,action' or 'row,col,action' (optionally with 'trajectory'), "
            f"got {','.join(names)!r:.120}"
        )
    return names, grid_form


def _cell_integer(text: str, column: str, source: str, line: int) -> int:
    text = text.strip()
    if not _INTEGER_CELL.fullmatch(text):
        raise ValueError(f"{source}: line {line}: {column} must be an integer, got {text!r:.40}")
    # int() refuses more than 4300 digits; every column's range ends below 2**31 anyway.
    digits = text.lstrip("+-").lstrip("0") or "0"
    if len(digits) > 18:
        raise ValueError(f"{source}: line {line}: {column} {text:.40} out of range (more than 18 digits)")
    return -int(digits) if text.startswith("-") else int(digits)


def read_demonstrations(path, environment: Environment) -> Demonstrations:
    """Read DEMOS.csv as :class:`~bicrl.model.demonstrations.Demonstrations` for ``environment``.

    Parameters
    ----------
    path : str or Path
        A CSV file with a header ``state,action`` or (gridworlds only) ``row,col,action``,
        optionally with a ``trajectory`` column (default: all pairs in trajectory 0).
        Blank lines are ignored.
    environment : Environment
        The environment the pairs belong to (ids are checked against it).

    Raises
    ------
    ValueError
        ``"<path>: line <n>: <what is wrong>"`` on an unreadable or empty file, non-UTF-8
        bytes, a wrong header, a wrong number of cells, a non-integer cell or an id out
        of range.
    """
    path = Path(path)
    source = str(path)
    text = read_utf8_text(path)

    mdp = environment.mdp
    grid_shape = environment.grid_shape
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    names = None
    grid_form = False
    columns: dict[str, list[int]] = {}
    try:
        for fields in reader:
            line = reader.line_num
            if not fields or all(not field.strip() for field in fields):
                continue  # blank line
            if names is None:
                if line != 1:
                    raise ValueError(f"{source}: line {line}: the header must be on line 1")
                names, grid_form = _parse_header(fields, source, grid_shape)
                columns = {name: [] for name in names}
                continue
            if len(fields) != len(names):
                raise ValueError(
                    f"{source}: line {line}: expected {len(names)} cells ({','.join(names)}), got {len(fields)}"
                )
            values = {name: _cell_integer(field, name, source, line) for name, field in zip(names, fields, strict=True)}
            bounds = {"state": mdp.n_states, "action": mdp.n_actions, "trajectory": _MAX_INT32 + 1}
            if grid_form:
                bounds["row"], bounds["col"] = grid_shape
            for name in names:
                if not 0 <= values[name] < bounds[name]:
                    raise ValueError(f"{source}: line {line}: {name} {values[name]} out of range [0, {bounds[name]})")
                columns[name].append(values[name])
    except csv.Error as error:
        raise ValueError(f"{source}: line {reader.line_num}: malformed CSV: {error}") from error
    if names is None:
        raise ValueError(f"{source}: line 1: the file is empty (expected a header such as 'state,action')")
    if not columns["action"]:
        raise ValueError(f"{source}: line 2: no state-action pairs after the header")
    if grid_form:
        state = np.asarray(columns["row"]) * grid_shape[1] + np.asarray(columns["col"])
    else:
        state = np.asarray(columns["state"])
    try:
        return make_demonstrations(
            state,
            np.asarray(columns["action"]),
            np.asarray(columns["trajectory"]) if "trajectory" in columns else None,
            n_states=mdp.n_states,
            n_actions=mdp.n_actions,
        )
    except ValueError as error:  # every check above should have caught it first
        raise ValueError(f"{source}: {error}") from error


def demonstrations_text(demonstrations: Demonstrations, environment: Environment) -> str:
    """DEMOS.csv as text: ``row,col,action,trajectory`` for gridworlds, else ``state,action,trajectory``.

    Raises
    ------
    ValueError
        If the demonstrations do not fit ``environment``.
    """
    demonstrations = validate_demonstrations(demonstrations, environment.mdp)
    state = np.asarray(demonstrations.state)
    action = np.asarray(demonstrations.action)
    trajectory = np.asarray(demonstrations.trajectory)
    buffer = io.StringIO(newline="")
    writer = csv.writer(buffer, lineterminator="\n")
    if environment.grid_shape is not None:
        row, col = np.divmod(state, environment.grid_shape[1])
        writer.writerow(("row", "col", "action", "trajectory"))
        writer.writerows(zip(row.tolist(), col.tolist(), action.tolist(), trajectory.tolist(), strict=True))
    else:
        writer.writerow(("state", "action", "trajectory"))
        writer.writerows(zip(state.tolist(), action.tolist(), trajectory.tolist(), strict=True))
    return buffer.getvalue()


def write_demonstrations(path, demonstrations: Demonstrations, environment: Environment) -> Path:
    """Write DEMOS.csv (:func:`demonstrations_text`) atomically.

    Raises
    ------
    ValueError
        If the demonstrations do not fit ``environment`` (checked before writing).
    """
    return _write_text(path, demonstrations_text(demonstrations, environment))


# --------------------------------------------------------------------------- posteriors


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
    its content must pass :func:`bicrl.posterior_checks.validate_posterior_tree`.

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

    from bicrl.posterior_checks import validate_posterior_tree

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
