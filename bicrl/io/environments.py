"""ENV.json: the ``gridworld``, ``tabular``, ``pointmass`` and ``gymnasium`` environments (format in :mod:`bicrl.io`).

:data:`ENVIRONMENT_FORMATS` maps each ``"type"`` to its keys and builder; a new type is one
entry there. Unknown or duplicate keys, missing keys, wrong types, NaN or inf, and
out-of-range values raise ValueError naming the file and the key.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from bicrl.io.atomic_writes import atomic_write, text_writer
from bicrl.io.bounded_reads import load_npy, read_utf8_text
from bicrl.io.environment_features import FEATURE_KEYS, FeatureSpec, spec_features
from bicrl.io.environment_state_actions import spec_true_grid_actions, spec_true_state_actions
from bicrl.io.gymnasium_environments import GYMNASIUM_KEYS, build_gymnasium
from bicrl.io.values import (
    SpecError,
    has_non_number,
    is_finite,
    is_number,
    spec_cells,
    spec_gamma,
    spec_integer,
    spec_number,
    spec_numbers,
    spec_state_ids,
    spec_true_penalty,
)
from bicrl.limits import MAX_STATES, ROW_SUM_TOLERANCE
from bicrl.samplers.source_signatures import keyword_defaults

if TYPE_CHECKING:
    from bicrl.model.environment import Environment

# The builders (bicrl.model's gridworld, mdp_from_dense, pointmass) make JAX arrays: they are
# imported where an environment is built, after its keys are checked, so that a bad ENV.json is
# refused before JAX is imported (about a second).

__all__ = [
    "ENVIRONMENT_FORMATS",
    "EnvironmentFormat",
    "environment_files",
    "environment_from_spec",
    "load_environment_spec",
    "read_environment",
    "write_environment_spec",
]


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


def _build_gridworld(spec: dict, source: str, folder: Path) -> Environment:
    rows = spec_integer(spec, "rows", minimum=1)
    cols = spec_integer(spec, "cols", minimum=1)
    if rows * cols > MAX_STATES:
        raise SpecError("rows", f"a {rows} x {cols} grid has too many states (at most {MAX_STATES})")
    arguments = {
        "goal": spec_cells(spec, "goal", rows, cols, non_empty=True),
        "start": spec_cells(spec, "start", rows, cols, non_empty=True),
    }
    if "slip" in spec:
        arguments["slip"] = spec_number(spec, "slip")
        if not 0.0 <= arguments["slip"] <= 1.0:
            raise SpecError("slip", f"must lie in [0, 1], got {arguments['slip']}")
    if "gamma" in spec:
        arguments["gamma"] = spec_gamma(spec)
    for key in ("living_reward", "goal_reward"):
        if key in spec:
            arguments[key] = spec_number(spec, key)
    feature_spec = spec_features(spec, rows * cols)
    true_state_actions = None
    if "true_constraints" in spec and feature_spec.constraint_on == "state":
        arguments["true_constraints"] = spec_cells(spec, "true_constraints", rows, cols, non_empty=False)
    elif "true_constraints" in spec and feature_spec.constraint_on == "state_action":
        true_state_actions = spec_true_grid_actions(spec, rows, cols)
    arguments["true_penalty"] = spec_true_penalty(spec)
    from bicrl.model.gridworld import gridworld

    environment = _with_features(gridworld(rows, cols, **arguments), feature_spec)
    return _with_state_actions(environment, feature_spec, true_state_actions)


def _with_state_actions(environment: Environment, feature_spec: FeatureSpec, true_state_actions) -> Environment:
    """``environment`` with ``constraint_on: "state_action"`` and its true pairs (unchanged otherwise)."""
    if feature_spec.constraint_on != "state_action":
        return environment
    # No state is "truly constrained" here: the truth is the pairs, judged as such.
    return environment._replace(
        true_constraints=None, constraint_on="state_action", true_state_actions=true_state_actions
    )


def _with_features(environment: Environment, feature_spec: FeatureSpec) -> Environment:
    """``environment`` with the feature keys' fields (unchanged without ``features``)."""
    if feature_spec.features is None:
        return environment
    true_constraints = environment.true_constraints
    if feature_spec.true_features is not None:
        # A state is truly constrained when any of its truly constrained features is present.
        true_constraints = np.any(feature_spec.features[:, feature_spec.true_features] == 1, axis=1)
    return environment._replace(
        true_constraints=true_constraints,
        features=feature_spec.features,
        feature_names=feature_spec.feature_names,
        constraint_on=feature_spec.constraint_on,
        true_features=feature_spec.true_features,
    )


def _transitions_path(value: str, folder: Path) -> Path:
    """Where a ``transitions`` path points: relative paths are resolved against the JSON file's folder."""
    return Path(value) if Path(value).is_absolute() else folder / value


def _transitions(spec: dict, folder: Path) -> np.ndarray:
    value = spec["transitions"]
    if isinstance(value, str):
        array_path = _transitions_path(value, folder)
        if array_path.suffix != ".npy":
            raise SpecError("transitions", f"a path must name a .npy file, got {value!r:.200}")
        try:
            # A regular file whose header's shape fits the file (a FIFO would block, a forged header exhaust memory).
            array = load_npy(array_path)
        except ValueError as error:
            raise SpecError("transitions", f"cannot read {error}") from error
        if not np.issubdtype(array.dtype, np.number) or np.issubdtype(array.dtype, np.complexfloating):
            raise SpecError("transitions", f"{array_path} holds {array.dtype} values, not real numbers")
    elif isinstance(value, list):
        if has_non_number(value, depth=3):
            raise SpecError("transitions", "must be a nested list of numbers of shape (S, A, S)")
        try:
            array = np.asarray(value, dtype=np.float64)
        except ValueError as error:  # ragged lists
            raise SpecError("transitions", "must be a nested list of shape (S, A, S)") from error
        except OverflowError as error:  # an integer beyond float64
            raise SpecError("transitions", "must be finite (no NaN or inf)") from error
    else:
        raise SpecError("transitions", f"must be a nested list (S, A, S) or a .npy path, got {value!r:.80}")
    array = np.asarray(array, dtype=np.float64)
    if array.ndim != 3 or array.shape[0] != array.shape[2] or 0 in array.shape:
        raise SpecError("transitions", f"must have shape (S, A, S), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise SpecError("transitions", "must be finite (no NaN or inf)")
    if np.any((array < 0) | (array > 1)):
        raise SpecError("transitions", "probabilities must lie in [0, 1]")
    return array


def _build_tabular(spec: dict, source: str, folder: Path) -> Environment:
    transitions = _transitions(spec, folder)
    n_states = transitions.shape[0]
    rewards = spec["rewards"]
    if not isinstance(rewards, list) or not all(is_number(x) for x in rewards):
        raise SpecError("rewards", f"must be a list of numbers, got {rewards!r:.80}")
    if len(rewards) != n_states:
        raise SpecError("rewards", f"must have {n_states} entries (one per state), got {len(rewards)}")
    if not all(is_finite(x) for x in rewards):
        raise SpecError("rewards", "must be finite (no NaN or inf)")
    terminal = spec_state_ids(spec, "terminal", n_states, non_empty=False)
    start = spec_state_ids(spec, "start", n_states, non_empty=True)
    gamma = spec_gamma(spec)
    terminal_mask = np.zeros(n_states, dtype=bool)
    terminal_mask[terminal] = True
    row_sums = transitions.sum(axis=-1)
    bad_rows = (np.abs(row_sums - 1.0) > ROW_SUM_TOLERANCE) & ~terminal_mask[:, None]
    if np.any(bad_rows):
        state, action = np.argwhere(bad_rows)[0]
        raise SpecError(
            "transitions", f"row (state {state}, action {action}) sums to {row_sums[state, action]:.6g}, not 1"
        )
    feature_spec = spec_features(spec, n_states)
    true_constraints = true_state_actions = None
    if "true_constraints" in spec and feature_spec.constraint_on == "state_action":
        true_state_actions = spec_true_state_actions(spec, n_states, transitions.shape[1])
    elif "true_constraints" in spec and feature_spec.constraint_on == "state":
        true_constraints = np.zeros(n_states, dtype=bool)
        true_constraints[spec_state_ids(spec, "true_constraints", n_states, non_empty=False)] = True
    from bicrl.model.environment import Environment
    from bicrl.model.mdp import mdp_from_dense

    mdp = mdp_from_dense(transitions, np.asarray(rewards, dtype=np.float64), terminal_mask, gamma)
    environment = Environment(
        mdp=mdp,
        start_states=start,
        grid_shape=None,
        true_constraints=true_constraints,
        true_penalty=spec_true_penalty(spec),
    )
    return _with_state_actions(_with_features(environment, feature_spec), feature_spec, true_state_actions)


# The JSON keys of a point mass are pointmass()'s parameters, so the two cannot drift apart (read
# from its source: importing bicrl.model.pointmass imports JAX).
_POINTMASS_KEYS = tuple(keyword_defaults("bicrl.model.pointmass:pointmass"))


def _build_pointmass(spec: dict, source: str, folder: Path) -> Environment:
    arguments = {}
    for key in ("n_grid", "n_headings"):
        if key in spec:
            arguments[key] = spec_integer(spec, key, minimum=2 if key == "n_grid" else 1)
    if arguments.get("n_grid", 2) ** 2 > MAX_STATES:
        raise SpecError("n_grid", f"a {arguments['n_grid']} x {arguments['n_grid']} grid has too many states")
    if "speeds" in spec:
        arguments["speeds"] = spec_numbers(spec, "speeds", length=None)
    for key in ("start", "goal_center", "constraint_center"):
        if key in spec:
            arguments[key] = spec_numbers(spec, key, length=2)
    for key in ("goal_radius", "constraint_radius", "goal_reward", "living_reward"):
        if key in spec:
            arguments[key] = spec_number(spec, key)
    if "gamma" in spec:
        arguments["gamma"] = spec_gamma(spec)
    if "true_penalty" in spec:
        arguments["true_penalty"] = None if spec["true_penalty"] is None else spec_true_penalty(spec)
    if "bounds" in spec:
        arguments["bounds"] = _spec_bounds(spec)
    from bicrl.model.pointmass import pointmass

    try:
        return pointmass(**arguments)
    except ValueError as error:
        # pointmass() names its argument first ("goal_radius must ..."): give it the "<key>: ..." form.
        message = str(error)
        key = next((name for name in sorted(_POINTMASS_KEYS, key=len, reverse=True) if message.startswith(name)), None)
        if key is None:
            raise
        raise SpecError(key, message.removeprefix(key).lstrip(" :")) from error


def _spec_bounds(spec: dict) -> tuple[tuple[float, float], tuple[float, float]]:
    """``bounds`` of a point mass: ``[[x_min, y_min], [x_max, y_max]]``, each min below its max."""
    value = spec["bounds"]
    if not isinstance(value, list) or len(value) != 2:
        raise SpecError("bounds", f"must be [[x_min, y_min], [x_max, y_max]], got {value!r:.80}")
    lower, upper = (spec_numbers({"bounds": corner}, "bounds", length=2) for corner in value)
    if not (lower[0] < upper[0] and lower[1] < upper[1]):
        raise SpecError("bounds", f"must have x_min < x_max and y_min < y_max, got {value!r:.80}")
    return lower, upper


ENVIRONMENT_FORMATS: dict[str, EnvironmentFormat] = {
    "gridworld": EnvironmentFormat(
        required=("rows", "cols", "goal", "start"),
        optional=("slip", "gamma", "living_reward", "goal_reward", "true_constraints", "true_penalty", *FEATURE_KEYS),
        build=_build_gridworld,
    ),
    "tabular": EnvironmentFormat(
        required=("transitions", "rewards", "terminal", "start", "gamma"),
        optional=("true_constraints", "true_penalty", *FEATURE_KEYS),
        build=_build_tabular,
    ),
    "pointmass": EnvironmentFormat(required=(), optional=_POINTMASS_KEYS, build=_build_pointmass),
    # Gymnasium is imported only when a "gymnasium" file is built (an optional extra).
    "gymnasium": EnvironmentFormat(**GYMNASIUM_KEYS, build=build_gymnasium),
}
"""The ``"type"`` values of ENV.json and how to build each (add new types here)."""


def _reject_duplicate_keys(pairs):
    spec = {}
    for key, value in pairs:
        if key in spec:
            raise SpecError(key, "duplicate key")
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
    except SpecError as error:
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
        # SpecError already names the key; a builder's own check names its argument.
        raise ValueError(f"{source}: {error}") from error


def read_environment(path, *, demonstrations=None) -> Environment:
    """Read and validate ENV.json (see the module docstring for the format).

    Parameters
    ----------
    path : str or Path
    demonstrations : str or Path, optional
        A DEMOS.csv to check, as far as the spec alone allows, before the environment is built
        (building it imports JAX): :func:`bicrl.io.demonstrations.check_demonstrations_file`.

    Raises
    ------
    ValueError
        ``"<path>: <key>: <what is wrong>"``, or DEMOS.csv's ``"<file>: line <n>: ..."``.
    """
    path = Path(path)
    spec = load_environment_spec(path)
    if demonstrations is not None:
        from bicrl.io.demonstrations import check_demonstrations_file

        check_demonstrations_file(demonstrations, spec)
    return environment_from_spec(spec, source=str(path), folder=path.parent)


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
    return atomic_write(path, text_writer(json.dumps(spec, indent=2, allow_nan=False) + "\n"))
