"""DEMOS.csv: state-action pairs, read with errors that name the file and the line (format in :mod:`bicrl.io`)."""

from __future__ import annotations

import csv
import io
import re
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from bicrl.demonstrator_checks import shared_trajectory
from bicrl.grid_conventions import ACTION_NAMES
from bicrl.io.atomic_writes import atomic_write, text_writer
from bicrl.io.bounded_reads import read_utf8_text
from bicrl.io.values import MAX_INT32

if TYPE_CHECKING:
    from bicrl.model.demonstrations import Demonstrations
    from bicrl.model.environment import Environment

# bicrl.model.demonstrations makes JAX arrays: imported by the functions that need it, so that
# importing bicrl.io (every command does) does not import JAX.

__all__ = [
    "PairShape",
    "check_demonstrations_file",
    "demonstrations_text",
    "pair_shape_of_spec",
    "read_demonstrations",
    "write_demonstrations",
]

_INTEGER_CELL = re.compile(r"[+-]?[0-9]+")
# The optional column naming each pair's demonstrator (any non-empty text; one beta each).
DEMONSTRATOR_COLUMN = "demonstrator"


def _parse_header(fields: list[str], source: str, grid_shape) -> tuple[list[str], bool]:
    names = [field.strip() for field in fields]
    duplicated = sorted({name for name in names if names.count(name) > 1})
    if duplicated:
        raise ValueError(f"{source}: line 1: column {duplicated[0]!r} appears twice")
    columns = set(names) - {"trajectory", DEMONSTRATOR_COLUMN}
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
            f"{source}: line 1: header must be 'state,action' or 'row,col,action' (optionally with 'trajectory' "
            f"and '{DEMONSTRATOR_COLUMN}'), "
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


class PairShape(NamedTuple):
    """What DEMOS.csv's ids are checked against.

    Attributes
    ----------
    n_states, n_actions : int or None
        The ids' upper bounds; None where not yet known (checked once the environment is built).
    grid_shape : (int, int) or None
        ``(rows, cols)`` of a grid (``row,col`` columns allowed; ``(None, None)``: a grid of a
        size not yet known), else None.
    """

    n_states: int | None
    n_actions: int | None
    grid_shape: tuple | None


class _ParsedPairs(NamedTuple):
    columns: dict
    demonstrator_names: list
    grid_form: bool


def pair_shape_of_spec(spec: dict) -> PairShape:
    """The pairs' bounds that an ENV.json object gives without building its environment (no JAX).

    A gridworld's ``rows`` and ``cols`` give every bound; a tabular MDP allows no ``row,col``
    columns; other types, and keys their builder will refuse, give no bound yet
    (``grid_shape`` ``(None, None)``: ``row,col`` columns allowed, checked once built).
    """
    kind = spec.get("type")
    if kind == "tabular":
        return PairShape(None, None, None)
    rows, cols = spec.get("rows"), spec.get("cols")
    sizes = all(isinstance(value, int) and not isinstance(value, bool) and value >= 1 for value in (rows, cols))
    if kind == "gridworld" and sizes:
        return PairShape(rows * cols, len(ACTION_NAMES), (rows, cols))
    return PairShape(None, None, (None, None))


def check_demonstrations_file(path, spec: dict) -> None:
    """Refuse a bad DEMOS.csv before JAX is imported, as far as ENV.json's spec alone allows.

    Every check of :func:`read_demonstrations` is made, except the id ranges that only the
    built environment knows (none is left for a gridworld). The file is read and closed;
    :func:`read_demonstrations` reads it again and checks everything.

    Raises
    ------
    ValueError
        As :func:`read_demonstrations`.
    """
    _parse_pairs(Path(path), pair_shape_of_spec(spec), allow_no_pairs=False)


def read_demonstrations(path, environment: Environment, *, allow_no_pairs: bool = False) -> Demonstrations | None:
    """Read DEMOS.csv as :class:`~bicrl.model.demonstrations.Demonstrations` for ``environment``.

    Parameters
    ----------
    path : str or Path
        A CSV file with a header ``state,action`` or (gridworlds only) ``row,col,action``,
        optionally with a ``trajectory`` column (default: all pairs in trajectory 0) and a
        ``demonstrator`` column (a non-empty name on every row; the names, in order of first
        appearance, become ``demonstrator_names``; each trajectory id one demonstrator's;
        without a trajectory column each demonstrator's pairs are one trajectory). Blank
        lines are ignored.
    environment : Environment
        The environment the pairs belong to (ids are checked against it).
    allow_no_pairs : bool
        Return None for a file that holds no pair yet (empty, blank or a header alone)
        instead of refusing it: a file of answers that a person is about to write
        (:mod:`bicrl.active.answer_file`).

    Raises
    ------
    ValueError
        ``"<path>: line <n>: <what is wrong>"`` on an unreadable or empty file, non-UTF-8
        bytes, a wrong header, a wrong number of cells, a non-integer cell, an id out
        of range, an empty demonstrator name or a trajectory id of two demonstrators.
    """
    path = Path(path)
    mdp = environment.mdp
    grid_shape = environment.grid_shape
    parsed = _parse_pairs(path, PairShape(mdp.n_states, mdp.n_actions, grid_shape), allow_no_pairs)
    if parsed is None:
        return None
    columns = parsed.columns
    if parsed.grid_form:
        state = np.asarray(columns["row"]) * grid_shape[1] + np.asarray(columns["col"])
    else:
        state = np.asarray(columns["state"])
    from bicrl.model.demonstrations import make_demonstrations

    try:
        return make_demonstrations(
            state,
            np.asarray(columns["action"]),
            np.asarray(columns["trajectory"]) if "trajectory" in columns else None,
            n_states=mdp.n_states,
            n_actions=mdp.n_actions,
            **(
                {
                    "demonstrator": np.asarray(columns[DEMONSTRATOR_COLUMN]),
                    "demonstrator_names": parsed.demonstrator_names,
                }
                if DEMONSTRATOR_COLUMN in columns
                else {}
            ),
        )
    except ValueError as error:  # every check above should have caught it first
        raise ValueError(f"{path}: {error}") from error


def _parse_pairs(path: Path, shape: PairShape, allow_no_pairs: bool) -> _ParsedPairs | None:
    """DEMOS.csv's columns, every cell checked against ``shape`` (None bounds: only >= 0); None for no pairs."""
    source = str(path)
    text = read_utf8_text(path)
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    names = None
    grid_form = False
    columns: dict[str, list[int]] = {}
    demonstrator_ids: dict[str, int] = {}
    lines: list[int] = []  # each pair's line, for the checks across rows
    bounds = {"state": shape.n_states, "action": shape.n_actions, "trajectory": MAX_INT32 + 1}
    if shape.grid_shape is not None:
        bounds["row"], bounds["col"] = shape.grid_shape
    try:
        for fields in reader:
            line = reader.line_num
            if not fields or all(not field.strip() for field in fields):
                continue  # blank line
            if names is None:
                if line != 1:
                    raise ValueError(f"{source}: line {line}: the header must be on line 1")
                names, grid_form = _parse_header(fields, source, shape.grid_shape)
                columns = {name: [] for name in names}
                continue
            if len(fields) != len(names):
                raise ValueError(
                    f"{source}: line {line}: expected {len(names)} cells ({','.join(names)}), got {len(fields)}"
                )
            cells = dict(zip(names, fields, strict=True))
            if DEMONSTRATOR_COLUMN in cells:
                demonstrator = cells.pop(DEMONSTRATOR_COLUMN).strip()
                if not demonstrator:
                    raise ValueError(
                        f"{source}: line {line}: {DEMONSTRATOR_COLUMN} is empty (with a {DEMONSTRATOR_COLUMN} "
                        "column every row needs a name)"
                    )
                columns[DEMONSTRATOR_COLUMN].append(demonstrator_ids.setdefault(demonstrator, len(demonstrator_ids)))
            values = {name: _cell_integer(field, name, source, line) for name, field in cells.items()}
            for name in values:
                bound = bounds[name]
                if values[name] < 0 or (bound is not None and values[name] >= bound):
                    raise ValueError(
                        f"{source}: line {line}: {name} {values[name]} out of range [0, {bound})"
                        if bound is not None
                        else f"{source}: line {line}: {name} {values[name]} is negative"
                    )
                columns[name].append(values[name])
            lines.append(line)
    except csv.Error as error:
        raise ValueError(f"{source}: line {reader.line_num}: malformed CSV: {error}") from error
    if DEMONSTRATOR_COLUMN in columns and "trajectory" in columns:
        shared = shared_trajectory(columns["trajectory"], columns[DEMONSTRATOR_COLUMN])
        if shared is not None:
            first, second = shared
            names = list(demonstrator_ids)
            raise ValueError(
                f"{source}: line {lines[second]}: trajectory {columns['trajectory'][second]} belongs to demonstrator "
                f"{names[columns[DEMONSTRATOR_COLUMN][first]]!r} (line {lines[first]}), not "
                f"{names[columns[DEMONSTRATOR_COLUMN][second]]!r}: give each demonstrator's trajectories ids "
                "of their own"
            )
    if allow_no_pairs and (names is None or not columns["action"]):
        return None
    if names is None:
        raise ValueError(f"{source}: line 1: the file is empty (expected a header such as 'state,action')")
    if not columns["action"]:
        raise ValueError(f"{source}: line 2: no state-action pairs after the header")
    return _ParsedPairs(columns, list(demonstrator_ids), grid_form)


def demonstrations_text(demonstrations: Demonstrations, environment: Environment) -> str:
    """DEMOS.csv as text: ``row,col,action,trajectory`` for gridworlds, else ``state,action,trajectory``,
    and a last column ``demonstrator`` (the names) for demonstrations with demonstrators.

    Raises
    ------
    ValueError
        If the demonstrations do not fit ``environment``.
    """
    from bicrl.model.demonstrations import validate_demonstrations

    demonstrations = validate_demonstrations(demonstrations, environment.mdp)
    state = np.asarray(demonstrations.state)
    action = np.asarray(demonstrations.action)
    trajectory = np.asarray(demonstrations.trajectory)
    buffer = io.StringIO(newline="")
    writer = csv.writer(buffer, lineterminator="\n")
    if environment.grid_shape is not None:
        row, col = np.divmod(state, environment.grid_shape[1])
        header, columns = ["row", "col", "action", "trajectory"], [row, col, action, trajectory]
    else:
        header, columns = ["state", "action", "trajectory"], [state, action, trajectory]
    columns = [column.tolist() for column in columns]
    if demonstrations.demonstrator_names is not None:
        header.append(DEMONSTRATOR_COLUMN)
        names = demonstrations.demonstrator_names
        columns.append([names[index] for index in np.asarray(demonstrations.demonstrator).tolist()])
    writer.writerow(header)
    writer.writerows(zip(*columns, strict=True))
    return buffer.getvalue()


def write_demonstrations(path, demonstrations: Demonstrations, environment: Environment) -> Path:
    """Write DEMOS.csv (:func:`demonstrations_text`) atomically.

    Raises
    ------
    ValueError
        If the demonstrations do not fit ``environment`` (checked before writing).
    """
    return atomic_write(path, text_writer(demonstrations_text(demonstrations, environment)))
