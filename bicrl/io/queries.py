"""The files of ``bicrl active``: ``queries.csv`` (the expert's answers, read back by ``--replay``) and ``rounds.csv``.

``rounds.csv``
    One row per round (0 = the initial data): the queried state, the number of pairs, TPR,
    FPR and FNR of the MAP and of the top-m states by posterior mean, the summed posterior
    variance, the MAP and mean penalty, the best query's information (NaN where not
    scored), the round's convergence verdict (``converged`` 1 or 0, worst R-hat, smallest
    bulk and tail ESS), the round's wall time.
``queries.csv``
    The expert's answers, one pair per row with its query round (``round,row,col,action``
    for gridworlds, ``round,state,action`` otherwise).

States are written as ``row,col`` for gridworlds (``-1,-1`` for no state) and ``state``
otherwise (:func:`state_columns`).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import NamedTuple

import numpy as np

from bicrl.io.atomic_writes import atomic_write, text_writer
from bicrl.io.bounded_reads import read_utf8_text

__all__ = [
    "QueryRecord",
    "queries_text",
    "read_queries",
    "rounds_text",
    "state_columns",
    "write_queries",
    "write_rounds",
]

# rounds.csv's name of a RoundMetrics field where it differs (the unit in the name).
_ROUND_COLUMN_NAMES = {"wall_time": "wall_time_s"}
_COUNT_COLUMNS = ("n_pairs", "converged")  # written as integers (converged: 1 or 0)


class QueryRecord(NamedTuple):
    """The expert's answers, one entry per queried state-action pair: the rows of ``queries.csv``.

    It lives with its file format so that reading the file back needs nothing from
    :mod:`bicrl.active`; :mod:`bicrl.active` imports it from here.

    Attributes
    ----------
    round : ndarray, shape (n,), int
        Query round (1 = the first query).
    state : ndarray, shape (n,), int
        The queried state.
    action : ndarray, shape (n,), int
        The expert's action there.
    """

    round: np.ndarray
    state: np.ndarray
    action: np.ndarray


def _csv_text(rows) -> str:
    buffer = io.StringIO(newline="")
    csv.writer(buffer, lineterminator="\n").writerows(rows)
    return buffer.getvalue()


def state_columns(states, environment) -> tuple[list[str], list[list[int]]]:
    """``row,col`` for gridworlds (``-1,-1`` for no state), ``state`` otherwise: the header names and the cells."""
    states = np.asarray(states, dtype=np.int64)
    if environment.grid_shape is None:
        return ["state"], [[int(state)] for state in states]
    cols = environment.grid_shape[1]
    cells = [list(divmod(int(state), cols)) if state >= 0 else [-1, -1] for state in states]
    return ["row", "col"], cells


def write_rounds(path, metrics, environment) -> Path:
    """Write ``rounds.csv`` (:func:`rounds_text`) atomically."""
    return atomic_write(Path(path), text_writer(rounds_text(metrics, environment)))


def rounds_text(metrics, environment) -> str:
    """``rounds.csv``: one row per round of :class:`~bicrl.active.RoundMetrics`, a column per field.

    The columns follow the fields of ``metrics`` (``queried_state`` as ``queried_row,queried_col``
    or ``queried_state``, ``wall_time`` as ``wall_time_s``, ``converged`` as 1 or 0), so that a
    new field needs no edit here.
    """
    names, cells = state_columns(metrics.queried_state, environment)
    fields = [name for name in metrics._fields if name not in ("round", "queried_state")]
    header = ["round", *(f"queried_{name}" for name in names), *(_ROUND_COLUMN_NAMES.get(f, f) for f in fields)]
    rows = [header]
    for index, round_ in enumerate(metrics.round):
        numbers = [
            int(getattr(metrics, field)[index])
            if field in _COUNT_COLUMNS
            else repr(float(getattr(metrics, field)[index]))
            for field in fields
        ]
        rows.append([int(round_), *cells[index], *numbers])
    return _csv_text(rows)


def write_queries(path, queries, environment) -> Path:
    """Write ``queries.csv`` (:func:`queries_text`) atomically."""
    return atomic_write(Path(path), text_writer(queries_text(queries, environment)))


def queries_text(queries, environment) -> str:
    """``queries.csv``: ``round,row,col,action`` (gridworlds) or ``round,state,action``."""
    names, cells = state_columns(queries.state, environment)
    rows = [["round", *names, "action"]]
    for round_, cell, action in zip(queries.round, cells, queries.action, strict=True):
        rows.append([int(round_), *cell, int(action)])
    return _csv_text(rows)


def read_queries(path, environment):
    """Read ``queries.csv`` back as a :class:`QueryRecord`.

    Raises
    ------
    ValueError
        ``"<path>: line <n>: <what is wrong>"`` on a wrong header, a non-integer cell, an id
        out of range or rounds out of order.
    """
    path = Path(path)
    lines = [line for line in csv.reader(io.StringIO(read_utf8_text(path), newline=""))]
    grid = environment.grid_shape is not None
    header = ["round", "row", "col", "action"] if grid else ["round", "state", "action"]
    if not lines or [cell.strip() for cell in lines[0]] != header:
        raise ValueError(f"{path}: line 1: the header must be {','.join(header)}")
    mdp = environment.mdp
    rounds, states, actions = [], [], []
    for number, fields in enumerate(lines[1:], start=2):
        if not fields or all(not field.strip() for field in fields):
            continue
        if len(fields) != len(header):
            raise ValueError(f"{path}: line {number}: expected {len(header)} cells, got {len(fields)}")
        try:
            values = [int(field) for field in fields]
        except ValueError:
            raise ValueError(f"{path}: line {number}: every cell must be an integer") from None
        if grid:
            rows, cols = environment.grid_shape
            if not (0 <= values[1] < rows and 0 <= values[2] < cols):
                raise ValueError(f"{path}: line {number}: cell [{values[1]}, {values[2]}] is off the grid")
            state = values[1] * cols + values[2]
        else:
            state = values[1]
            if not 0 <= state < mdp.n_states:
                raise ValueError(f"{path}: line {number}: state {state} out of range [0, {mdp.n_states})")
        if not 0 <= values[-1] < mdp.n_actions:
            raise ValueError(f"{path}: line {number}: action {values[-1]} out of range [0, {mdp.n_actions})")
        if values[0] < 1 or (rounds and values[0] < rounds[-1]):
            raise ValueError(f"{path}: line {number}: rounds must be >= 1 and in increasing order")
        rounds.append(values[0])
        states.append(state)
        actions.append(values[-1])
    return QueryRecord(np.asarray(rounds, np.int64), np.asarray(states, np.int64), np.asarray(actions, np.int64))
